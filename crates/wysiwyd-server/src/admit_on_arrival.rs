//! The frame limits for a unary gRPC call at its headers, before its body
//! is read.
//!
//! tonic calls a unary handler only once the whole request is in and
//! decoded, so a frame checked against the limits there has already cost
//! its 2 MB transfer, the copy and the decode, and under overload it shares
//! the connection with every other body in transit while it arrives. At
//! twice the saturation rate most calls are refused; read first, each of
//! them slowed the frames that were let in (their bodies arrived later,
//! their deadlines ran out in `receive`). This layer, between the auth
//! interceptor and the Densifier service, takes the frame's slots
//! ([`Shared::admit`]) as the call's headers arrive and answers a refusal
//! at once (a trailers-only gRPC status, so hyper resets the stream and the
//! client stops sending the body); an admitted call carries its slots to
//! the handler in a [`Ticket`]. Before the slots, a call whose
//! `grpc-timeout` a frame like its connection's last one could not meet is
//! refused here too ([`crate::refuse_unread`]). HTTP admits in its handler, which runs
//! before the body is read (`http::densify`); streams keep the check per
//! frame in [`Shared::densify`]: a stream's call carries many frames.

use crate::grpc::{grpc_timeout, Arrived};
use crate::process::{Admitted, Shared, GRPC_UNARY};
use crate::request_context::RequestContext;
use crate::status;
use futures::future::{Either, Ready};
use std::convert::Infallible;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Instant;
use tonic::body::Body;
use tonic::codegen::http;
use tonic::server::NamedService;
use tower::Service;

/// The unary method whose calls are admitted here.
const UNARY_PATH: &str = "/wysiwyd.v1.Densifier/Densify";

/// An admitted call's slots, on its way to the handler (a request
/// extension must be `Clone`, so the slots sit behind a lock and are taken
/// once).
#[derive(Clone)]
pub struct Ticket(Arc<Mutex<Option<Admitted>>>);

impl Ticket {
    /// The slots, once; `None` if they were taken already.
    pub fn take(&self) -> Option<Admitted> {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).take()
    }
}

/// See the module documentation.
#[derive(Clone)]
pub struct AdmitOnArrival<S> {
    inner: S,
    shared: Arc<Shared>,
}

impl<S> AdmitOnArrival<S> {
    pub fn new(inner: S, shared: Arc<Shared>) -> Self {
        AdmitOnArrival { inner, shared }
    }
}

impl<S: NamedService> NamedService for AdmitOnArrival<S> {
    const NAME: &'static str = S::NAME;
}

impl<S> Service<http::Request<Body>> for AdmitOnArrival<S>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>, Error = Infallible>,
{
    type Response = http::Response<Body>;
    type Error = Infallible;
    type Future = Either<Ready<Result<http::Response<Body>, Infallible>>, S::Future>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: http::Request<Body>) -> Self::Future {
        if req.uri().path() != UNARY_PATH {
            return Either::Right(self.inner.call(req));
        }
        // tonic's own reading of the peer (TCP, or TCP under TLS).
        let peer = tonic::Request::from_parts(Default::default(), req.extensions().clone(), ()).remote_addr();
        let arrived = req.extensions().get::<Arrived>().map_or_else(Instant::now, |a| a.0);
        if let Some(e) = self.shared.refuse_unread(peer, arrived, grpc_timeout(req.headers())) {
            return Either::Left(refusal(&req, &e));
        }
        match self.shared.admit(GRPC_UNARY, peer) {
            Ok(admitted) => {
                req.extensions_mut().insert(Ticket(Arc::new(Mutex::new(Some(admitted)))));
                Either::Right(self.inner.call(req))
            }
            Err(e) => Either::Left(refusal(&req, &e)),
        }
    }
}

/// A trailers-only gRPC status for a call refused at its headers, with the
/// request's context echoed.
fn refusal<B>(
    req: &http::Request<B>,
    e: &wysiwyd_core::error::Error,
) -> Ready<Result<http::Response<Body>, Infallible>> {
    let metadata = tonic::metadata::MetadataMap::from_headers(req.headers().clone());
    let mut refusal = status::to_status(e);
    RequestContext::from_metadata(&metadata).echo(refusal.metadata_mut());
    futures::future::ready(Ok(refusal.into_http()))
}

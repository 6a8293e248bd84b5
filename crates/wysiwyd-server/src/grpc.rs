//! The `wysiwyd.v1.Densifier` gRPC service.
//!
//! `DensifyStream` pipelines: up to `--max-frames-per-stream` frames of
//! one stream are processed at once (each in its own task, so CPU stages of
//! different frames run on different cores), and results leave in arrival
//! order. Past that many the stream stops reading, so a fast client is
//! slowed to the service's pace instead of queueing without bound (the
//! stream's frames also count against its connection's and the global
//! frame limit, see [`crate::limits`]: over those a frame is refused
//! in-band, RESOURCE_EXHAUSTED). A bad
//! frame becomes an in-band `FrameError` and the stream carries on. When
//! the client goes away the response stream is dropped, which aborts the
//! frames still in flight (their model work is withdrawn with them).

use super::admit_on_arrival::Ticket;
use super::process::{Shared, GRPC_STREAM, GRPC_UNARY};
use super::request_context::RequestContext;
use super::status;
use crate::proto::densifier_server::Densifier;
use crate::proto::densify_stream_response::Outcome;
use crate::proto::{DensifyRequest, DensifyResponse, DensifyStreamResponse};
use futures::stream::{FuturesOrdered, Stream, StreamExt};
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};

pub struct DensifierService {
    shared: Arc<Shared>,
    /// Cancelled when the server starts draining: open streams stop reading
    /// new frames, finish the ones in flight and end with UNAVAILABLE.
    draining: CancellationToken,
}

impl DensifierService {
    pub fn new(shared: Arc<Shared>, draining: CancellationToken) -> Self {
        DensifierService { shared, draining }
    }
}

/// When a call's headers reached the server, before its body was read and
/// decoded (a request extension set by [`stamp_arrival`], a layer under
/// every gRPC service): a unary frame's clock starts here, so its
/// `deadline_ms`, its `total_us` and the frame limit's view of lateness
/// include the time the 2 MB body took to arrive and decode, and any wait
/// for a runtime thread, which under load is where frames wait first.
#[derive(Clone, Copy, Debug)]
pub struct Arrived(pub Instant);

/// Stamps [`Arrived`] on a call as it comes in (`tower::util::MapRequestLayer`).
pub fn stamp_arrival<B>(mut req: tonic::codegen::http::Request<B>) -> tonic::codegen::http::Request<B> {
    req.extensions_mut().insert(Arrived(Instant::now()));
    req
}

pub type ResponseStream = Pin<Box<dyn Stream<Item = Result<DensifyStreamResponse, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Densifier for DensifierService {
    async fn densify(&self, request: Request<DensifyRequest>) -> Result<Response<DensifyResponse>, Status> {
        let received = request.extensions().get::<Arrived>().map_or_else(Instant::now, |a| a.0);
        let timeout = grpc_timeout(request.metadata().as_ref());
        let ctx = RequestContext::from_metadata(request.metadata());
        let peer = request.remote_addr();
        let ticket = request.extensions().get::<Ticket>().cloned();
        let mut req = request.into_inner();
        fold_timeout(&mut req, timeout);
        // Admitted at its headers (`admit_on_arrival`); a service built
        // without that layer checks the limits here.
        let outcome = match ticket.and_then(|t| t.take()) {
            Some(admitted) => self.shared.densify_admitted(admitted, GRPC_UNARY, &ctx, received, || Ok(req)).await,
            None => self.shared.densify(GRPC_UNARY, peer, &ctx, received, || Ok(req)).await,
        };
        match outcome {
            Ok(resp) => {
                let mut resp = Response::new(resp);
                ctx.echo(resp.metadata_mut());
                Ok(resp)
            }
            Err(e) => {
                let mut status = status::to_status(&e);
                ctx.echo(status.metadata_mut());
                Err(status)
            }
        }
    }

    type DensifyStreamStream = ResponseStream;

    async fn densify_stream(
        &self,
        request: Request<Streaming<DensifyRequest>>,
    ) -> Result<Response<Self::DensifyStreamStream>, Status> {
        let ctx = Arc::new(RequestContext::from_metadata(request.metadata()));
        let peer = request.remote_addr();
        let inbound = request.into_inner();
        let frames = frame_stream(self.shared.clone(), ctx.clone(), peer, inbound, self.draining.clone());
        let mut resp = Response::new(Box::pin(frames) as Self::DensifyStreamStream);
        ctx.echo(resp.metadata_mut());
        Ok(resp)
    }
}

/// The client's `grpc-timeout` header (gRPC over HTTP/2: 1-8 digits and a
/// unit, H M S m u n). `None` when absent or malformed: tonic itself
/// refuses nothing for a bad header, so neither do we. Read from the raw
/// headers, so `admit_on_arrival` can use it before tonic has made them
/// metadata.
pub fn grpc_timeout(headers: &tonic::codegen::http::HeaderMap) -> Option<Duration> {
    let v = headers.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = v.split_at(v.len().checked_sub(1)?);
    if digits.is_empty() || digits.len() > 8 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// A client deadline set on the call (`grpc-timeout`) is the frame's
/// deadline too, when it is sooner than `options.deadline_ms`: a frame
/// whose caller has already given up is refused with DEADLINE_EXCEEDED
/// before model work rather than computed for nobody.
fn fold_timeout(req: &mut DensifyRequest, timeout: Option<Duration>) {
    let Some(t) = timeout else { return };
    // Whole milliseconds, rounded up so a 0.5 ms timeout stays a deadline.
    let ms = u32::try_from(t.as_micros().div_ceil(1000)).unwrap_or(u32::MAX).max(1);
    let options = req.options.get_or_insert_with(Default::default);
    if options.deadline_ms == 0 || ms < options.deadline_ms {
        options.deadline_ms = ms;
    }
}

/// One frame's task; dropping it aborts the task (client gone).
struct FrameTask {
    frame_id: String,
    handle: JoinHandle<DensifyStreamResponse>,
}

impl Future for FrameTask {
    type Output = DensifyStreamResponse;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        let this = &mut *self;
        match Pin::new(&mut this.handle).poll(cx) {
            Poll::Pending => Poll::Pending,
            Poll::Ready(Ok(resp)) => Poll::Ready(resp),
            Poll::Ready(Err(e)) => {
                let err = wysiwyd_core::error::Error::internal(format!("the frame's task failed: {e}"));
                Poll::Ready(DensifyStreamResponse {
                    frame_id: std::mem::take(&mut this.frame_id),
                    outcome: Some(Outcome::Error(status::frame_error(&err))),
                })
            }
        }
    }
}

impl Drop for FrameTask {
    fn drop(&mut self) {
        self.handle.abort();
    }
}

fn spawn_frame(
    shared: Arc<Shared>,
    ctx: Arc<RequestContext>,
    peer: Option<SocketAddr>,
    req: DensifyRequest,
) -> FrameTask {
    let received = Instant::now();
    let frame_id = req.frame_id.clone();
    let id = frame_id.clone();
    let handle = tokio::spawn(async move {
        let outcome = match shared.densify(GRPC_STREAM, peer, &ctx, received, || Ok(req)).await {
            Ok(resp) => Outcome::Result(resp),
            Err(e) => Outcome::Error(status::frame_error(&e)),
        };
        DensifyStreamResponse { frame_id: id, outcome: Some(outcome) }
    });
    FrameTask { frame_id, handle }
}

struct StreamState<S> {
    shared: Arc<Shared>,
    /// The call's request id and trace context, shared by its frames.
    ctx: Arc<RequestContext>,
    /// The client connection's address (its frames' per-connection limit).
    peer: Option<SocketAddr>,
    /// Frames of this stream processed at once (at least 1).
    max_in_flight: usize,
    inbound: S,
    pending: FuturesOrdered<FrameTask>,
    inbound_done: bool,
    /// The status that ends the stream once every pending frame is out
    /// (a broken inbound stream, or draining); `None` ends it with OK.
    trailer: Option<Status>,
    draining: CancellationToken,
}

/// The response stream of `DensifyStream` over any inbound stream of
/// requests (tonic's `Streaming` in service, a plain stream in tests).
pub fn frame_stream<S>(
    shared: Arc<Shared>,
    ctx: Arc<RequestContext>,
    peer: Option<SocketAddr>,
    inbound: S,
    draining: CancellationToken,
) -> impl Stream<Item = Result<DensifyStreamResponse, Status>> + Send + 'static
where
    S: Stream<Item = Result<DensifyRequest, Status>> + Unpin + Send + 'static,
{
    let max_in_flight = shared.frame_limits().per_stream.max(1);
    let state = StreamState {
        shared,
        ctx,
        peer,
        max_in_flight,
        inbound,
        pending: FuturesOrdered::new(),
        inbound_done: false,
        trailer: None,
        draining,
    };
    futures::stream::unfold(Some(state), |state| async move {
        let mut st = state?;
        loop {
            let can_read = !st.inbound_done && st.pending.len() < st.max_in_flight;
            if st.inbound_done && st.pending.is_empty() {
                return st.trailer.take().map(|s| (Err(s), None));
            }
            tokio::select! {
                biased;
                Some(resp) = st.pending.next(), if !st.pending.is_empty() => return Some((Ok(resp), Some(st))),
                _ = st.draining.cancelled(), if can_read => {
                    st.inbound_done = true;
                    st.trailer = Some(status::to_status(
                        &wysiwyd_core::error::Error::unavailable(
                            "the server is draining: frames sent after the ones answered were not read; \
                             reconnect and send them again",
                        )
                        .with_reason("DRAINING"),
                    ));
                }
                msg = st.inbound.next(), if can_read => match msg {
                    Some(Ok(req)) => st.pending.push_back(spawn_frame(st.shared.clone(), st.ctx.clone(), st.peer, req)),
                    Some(Err(status)) => {
                        st.inbound_done = true;
                        st.trailer = Some(status);
                    }
                    None => st.inbound_done = true,
                },
                // Unreachable by the checks above; ends the stream rather than panicking.
                else => return None,
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::metadata::MetadataMap;

    fn header(v: &str) -> Option<Duration> {
        let mut m = MetadataMap::new();
        m.insert("grpc-timeout", v.parse().unwrap());
        grpc_timeout(m.as_ref())
    }

    #[test]
    fn parses_grpc_timeout_units() {
        assert_eq!(header("250m"), Some(Duration::from_millis(250)));
        assert_eq!(header("2S"), Some(Duration::from_secs(2)));
        assert_eq!(header("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(header("1500u"), Some(Duration::from_micros(1500)));
        assert_eq!(header("7n"), Some(Duration::from_nanos(7)));
        for bad in ["", "m", "12", "123456789m", "-5m", "5x", "5 m"] {
            assert_eq!(header(bad), None, "{bad:?}");
        }
        assert_eq!(grpc_timeout(MetadataMap::new().as_ref()), None);
    }

    #[test]
    fn the_sooner_deadline_wins() {
        let with = |deadline_ms| DensifyRequest {
            options: Some(crate::proto::Options { deadline_ms, ..Default::default() }),
            ..Default::default()
        };
        let ms = |r: &DensifyRequest| r.options.as_ref().map(|o| o.deadline_ms);
        let mut r = with(0);
        fold_timeout(&mut r, Some(Duration::from_millis(80)));
        assert_eq!(ms(&r), Some(80));
        let mut r = with(50);
        fold_timeout(&mut r, Some(Duration::from_millis(80)));
        assert_eq!(ms(&r), Some(50));
        let mut r = with(500);
        fold_timeout(&mut r, Some(Duration::from_micros(1500)));
        assert_eq!(ms(&r), Some(2));
        let mut r = DensifyRequest::default();
        fold_timeout(&mut r, Some(Duration::from_nanos(1)));
        assert_eq!(ms(&r), Some(1));
        let mut r = with(30);
        fold_timeout(&mut r, None);
        assert_eq!(ms(&r), Some(30));
    }
}

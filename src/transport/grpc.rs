//! The `wysiwyd.v1.Densifier` gRPC service.
//!
//! `DensifyStream` pipelines: up to [`MAX_IN_FLIGHT_PER_STREAM`] frames of
//! one stream are processed at once (each in its own task, so CPU stages of
//! different frames run on different cores), and results leave in arrival
//! order. Past that many the stream stops reading, so a fast client is
//! slowed to the service's pace instead of queueing without bound. A bad
//! frame becomes an in-band `FrameError` and the stream carries on. When
//! the client goes away the response stream is dropped, which aborts the
//! frames still in flight (their model work is withdrawn with them).

use super::process::Shared;
use super::status;
use crate::proto::densifier_server::Densifier;
use crate::proto::densify_stream_response::Outcome;
use crate::proto::{DensifyRequest, DensifyResponse, DensifyStreamResponse};
use futures::stream::{FuturesOrdered, Stream, StreamExt};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};

/// Frames of one stream processed concurrently.
pub const MAX_IN_FLIGHT_PER_STREAM: usize = 4;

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

pub type ResponseStream = Pin<Box<dyn Stream<Item = Result<DensifyStreamResponse, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Densifier for DensifierService {
    async fn densify(&self, request: Request<DensifyRequest>) -> Result<Response<DensifyResponse>, Status> {
        let received = Instant::now();
        let req = request.into_inner();
        self.shared.densify("grpc", received, || Ok(req)).await.map(Response::new).map_err(|e| status::to_status(&e))
    }

    type DensifyStreamStream = ResponseStream;

    async fn densify_stream(
        &self,
        request: Request<Streaming<DensifyRequest>>,
    ) -> Result<Response<Self::DensifyStreamStream>, Status> {
        let inbound = request.into_inner();
        Ok(Response::new(Box::pin(frame_stream(self.shared.clone(), inbound, self.draining.clone()))))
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
                let err = crate::error::Error::internal(format!("the frame's task failed: {e}"));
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

fn spawn_frame(shared: Arc<Shared>, req: DensifyRequest) -> FrameTask {
    let received = Instant::now();
    let frame_id = req.frame_id.clone();
    let id = frame_id.clone();
    let handle = tokio::spawn(async move {
        let outcome = match shared.densify("grpc", received, || Ok(req)).await {
            Ok(resp) => Outcome::Result(resp),
            Err(e) => Outcome::Error(status::frame_error(&e)),
        };
        DensifyStreamResponse { frame_id: id, outcome: Some(outcome) }
    });
    FrameTask { frame_id, handle }
}

struct StreamState<S> {
    shared: Arc<Shared>,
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
    inbound: S,
    draining: CancellationToken,
) -> impl Stream<Item = Result<DensifyStreamResponse, Status>> + Send + 'static
where
    S: Stream<Item = Result<DensifyRequest, Status>> + Unpin + Send + 'static,
{
    let state =
        StreamState { shared, inbound, pending: FuturesOrdered::new(), inbound_done: false, trailer: None, draining };
    futures::stream::unfold(Some(state), |state| async move {
        let mut st = state?;
        loop {
            let can_read = !st.inbound_done && st.pending.len() < MAX_IN_FLIGHT_PER_STREAM;
            if st.inbound_done && st.pending.is_empty() {
                return st.trailer.take().map(|s| (Err(s), None));
            }
            tokio::select! {
                biased;
                Some(resp) = st.pending.next(), if !st.pending.is_empty() => return Some((Ok(resp), Some(st))),
                _ = st.draining.cancelled(), if can_read => {
                    st.inbound_done = true;
                    st.trailer = Some(Status::unavailable(
                        "the server is draining: frames sent after the ones answered were not read; \
                         reconnect and send them again",
                    ));
                }
                msg = st.inbound.next(), if can_read => match msg {
                    Some(Ok(req)) => st.pending.push_back(spawn_frame(st.shared.clone(), req)),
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

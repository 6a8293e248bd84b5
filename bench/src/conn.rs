//! One load worker's connection: gRPC unary, a gRPC bidirectional stream,
//! or HTTP with a JSON or protobuf body; each send gives an [`Outcome`].
//! Refusals keep their status code (RESOURCE_EXHAUSTED, DEADLINE_EXCEEDED,
//! ...), so the report counts them instead of hiding them.

use crate::target::{Endpoint, Transport};
use prost::Message as _;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_stream::wrappers::ReceiverStream;
use wysiwyd::client::{Credentials, GrpcClient};
use wysiwyd_core::core::DEGRADED_PREFIX;
use wysiwyd_proto::{self as proto, densify_stream_response::Outcome as StreamOutcome};

/// What one request came to.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Served: instances in the response, the server's stage timings, the
    /// instances degraded under load and the virtual points (the density
    /// the frame got).
    Ok { instances: u32, timings: proto::StageTimings, degraded: u32, virtual_points: u64 },
    /// Refused or failed, with its status code name (gRPC spelling, e.g.
    /// `RESOURCE_EXHAUSTED`; `CONNECTION` when no answer came at all).
    Err(String),
}

/// One finished request.
#[derive(Clone, Debug)]
pub struct Sample {
    /// When the answer arrived.
    pub done: Instant,
    /// From sending (open loop: from the scheduled arrival) to the answer.
    pub latency: Duration,
    pub outcome: Outcome,
}

/// The frames to send, in every wire form a transport may need, encoded
/// once up front so the load loop spends no time on it.
pub struct Payloads {
    pub requests: Vec<proto::DensifyRequest>,
    pub protobuf: Vec<bytes::Bytes>,
    pub json: Vec<bytes::Bytes>,
    /// Each unary gRPC call's deadline (`grpc-timeout`), if set.
    pub call_timeout: Option<Duration>,
}

impl Payloads {
    pub fn new(requests: Vec<proto::DensifyRequest>, call_timeout: Option<Duration>) -> Arc<Payloads> {
        let protobuf = requests.iter().map(|r| bytes::Bytes::from(r.encode_to_vec())).collect();
        let json = requests.iter().map(|r| bytes::Bytes::from(wysiwyd_server::json::request_to_json(r))).collect();
        Arc::new(Payloads { requests, protobuf, json, call_timeout })
    }

    pub fn len(&self) -> usize {
        self.requests.len()
    }

    pub fn is_empty(&self) -> bool {
        self.requests.is_empty()
    }
}

/// How a failed call is counted: its code in the gRPC spelling, except a
/// call whose own deadline (`grpc-timeout`) ran out before an answer came,
/// which tonic reports as CANCELLED "Timeout expired" and is counted as
/// [`CLIENT_DEADLINE`]: nobody cancelled it. The client's timer starts
/// before the server's, so it is nearly always this client's own; the
/// server's tonic layer would give the same status if its timer won.
pub fn status_name(s: &tonic::Status) -> String {
    if s.code() == tonic::Code::Cancelled && s.message() == tonic::TimeoutExpired(()).to_string() {
        return CLIENT_DEADLINE.to_string();
    }
    code_name(s.code())
}

/// A call given up at its deadline by this client (see [`status_name`]).
pub const CLIENT_DEADLINE: &str = "DEADLINE_EXCEEDED_AT_CLIENT";

/// `ResourceExhausted` -> `RESOURCE_EXHAUSTED`: the gRPC spelling of a code.
pub fn code_name(code: tonic::Code) -> String {
    let debug = format!("{code:?}");
    let mut out = String::new();
    for (i, c) in debug.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

/// A gRPC channel to the endpoint, retrying until `timeout` (a service
/// still loading its models refuses connections).
pub async fn grpc_client(
    endpoint: &Endpoint,
    timeout: Duration,
    credentials: &Credentials,
) -> anyhow::Result<GrpcClient> {
    wysiwyd::client::connect_grpc(&endpoint.url(), timeout, credentials).await
}

/// A sender for one worker.
pub enum Conn {
    Unary(GrpcClient),
    Stream(StreamConn),
    Http { client: reqwest::Client, url: String, json: bool },
}

/// A bidirectional stream used one frame at a time (a closed-loop worker):
/// opened on first use, reopened after the stream fails.
pub struct StreamConn {
    client: GrpcClient,
    open: Option<(mpsc::Sender<proto::DensifyRequest>, tonic::Streaming<proto::DensifyStreamResponse>)>,
}

impl Conn {
    /// `grpc` is the shared channel for gRPC endpoints, `http` the shared
    /// HTTP client pool.
    pub fn new(endpoint: &Endpoint, grpc: Option<&GrpcClient>, http: &reqwest::Client) -> Conn {
        match (endpoint.transport, grpc) {
            (Transport::GrpcUnary, Some(c)) => Conn::Unary(c.clone()),
            (Transport::GrpcStream, Some(c)) => Conn::Stream(StreamConn { client: c.clone(), open: None }),
            (transport, _) => {
                Conn::Http { client: http.clone(), url: endpoint.url(), json: transport == Transport::HttpJson }
            }
        }
    }

    /// Sends frame `index` and waits for its answer.
    pub async fn send(&mut self, payloads: &Payloads, index: usize) -> Outcome {
        let Some(request) = payloads.requests.get(index) else {
            return Outcome::Err("NO_FRAME".into());
        };
        match self {
            Conn::Unary(client) => match client.densify(call(request, payloads.call_timeout)).await {
                Ok(r) => ok(&r.into_inner()),
                Err(s) => Outcome::Err(status_name(&s)),
            },
            Conn::Stream(s) => s.send(request.clone()).await,
            Conn::Http { client, url, json } => {
                let (body, kind) = if *json {
                    (payloads.json.get(index), wysiwyd_server::http::JSON)
                } else {
                    (payloads.protobuf.get(index), wysiwyd_server::http::PROTOBUF)
                };
                let body = body.cloned().unwrap_or_default();
                http_send(client, url, body, kind, *json).await
            }
        }
    }
}

/// A unary call carrying `request`, with its deadline if one is set.
fn call(request: &proto::DensifyRequest, timeout: Option<Duration>) -> tonic::Request<proto::DensifyRequest> {
    let mut call = tonic::Request::new(request.clone());
    if let Some(t) = timeout {
        call.set_timeout(t);
    }
    call
}

fn ok(r: &proto::DensifyResponse) -> Outcome {
    let degraded = r.instances.iter().filter(|i| i.fallback_reason.starts_with(DEGRADED_PREFIX)).count() as u32;
    let virtual_points = r.instances.iter().map(|i| u64::from(i.virtual_count)).sum();
    Outcome::Ok {
        instances: r.instances.len() as u32,
        timings: r.timings.unwrap_or_default(),
        degraded,
        virtual_points,
    }
}

/// The in-band result of one stream frame.
pub fn stream_outcome(msg: proto::DensifyStreamResponse) -> Outcome {
    match msg.outcome {
        Some(StreamOutcome::Result(r)) => ok(&r),
        Some(StreamOutcome::Error(e)) => Outcome::Err(e.code),
        None => Outcome::Err("EMPTY_STREAM_MESSAGE".into()),
    }
}

impl StreamConn {
    async fn send(&mut self, request: proto::DensifyRequest) -> Outcome {
        if self.open.is_none() {
            let (tx, rx) = mpsc::channel(1);
            match self.client.densify_stream(ReceiverStream::new(rx)).await {
                Ok(r) => self.open = Some((tx, r.into_inner())),
                Err(s) => return Outcome::Err(status_name(&s)),
            }
        }
        let Some((tx, rx)) = self.open.as_mut() else { return Outcome::Err("CONNECTION".into()) };
        if tx.send(request).await.is_err() {
            self.open = None;
            return Outcome::Err("CONNECTION".into());
        }
        let outcome = match rx.message().await {
            Ok(Some(msg)) => return stream_outcome(msg),
            Ok(None) => Outcome::Err("STREAM_ENDED".into()),
            Err(s) => Outcome::Err(status_name(&s)),
        };
        // The stream is over: the next frame opens a new one.
        self.open = None;
        outcome
    }
}

async fn http_send(client: &reqwest::Client, url: &str, body: bytes::Bytes, kind: &str, json: bool) -> Outcome {
    let sent = client.post(url).header(reqwest::header::CONTENT_TYPE, kind).body(body).send().await;
    let resp = match sent {
        Ok(r) => r,
        Err(_) => return Outcome::Err("CONNECTION".into()),
    };
    let status = resp.status();
    let Ok(bytes) = resp.bytes().await else { return Outcome::Err("CONNECTION".into()) };
    if !status.is_success() {
        // The service's error body (Google's shape) names the gRPC code in
        // `error.status`; anything else (a proxy's page) is counted by its HTTP status.
        let code = serde_json::from_slice::<serde_json::Value>(&bytes)
            .ok()
            .and_then(|v| v["error"]["status"].as_str().map(str::to_string));
        return Outcome::Err(code.unwrap_or_else(|| format!("HTTP_{}", status.as_u16())));
    }
    if json {
        json_outcome(&bytes)
    } else {
        match proto::DensifyResponse::decode(bytes) {
            Ok(r) => ok(&r),
            Err(_) => Outcome::Err("BAD_RESPONSE".into()),
        }
    }
}

/// Reads the instance count, timings and virtual points of a JSON response body.
pub fn json_outcome(body: &[u8]) -> Outcome {
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(body) else {
        return Outcome::Err("BAD_RESPONSE".into());
    };
    // Canonical proto3 JSON: `timings` is a `StageTimings` message (uint64 as strings).
    let timings = serde_json::from_value::<proto::StageTimings>(v["timings"].clone()).unwrap_or_default();
    let list = v["instances"].as_array();
    let instances = list.map_or(0, |a| a.len() as u32);
    let is_degraded =
        |i: &serde_json::Value| i["fallbackReason"].as_str().is_some_and(|r| r.starts_with(DEGRADED_PREFIX));
    let degraded = list.map_or(0, |a| a.iter().filter(|i| is_degraded(i)).count() as u32);
    let virtual_points = list.map_or(0, |a| a.iter().filter_map(|i| i["virtualCount"].as_u64()).sum());
    Outcome::Ok { instances, timings, degraded, virtual_points }
}

/// The HTTP client pool every HTTP worker shares.
pub fn http_client() -> anyhow::Result<reqwest::Client> {
    reqwest::Client::builder()
        .tcp_nodelay(true)
        .pool_max_idle_per_host(1024)
        .build()
        .map_err(|e| anyhow::anyhow!("building the HTTP client: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_call_timed_out_in_the_client_is_not_counted_as_cancelled() {
        let timed_out = tonic::Status::from_error(Box::new(tonic::TimeoutExpired(())));
        assert_eq!(timed_out.code(), tonic::Code::Cancelled, "tonic's spelling, which this corrects");
        assert_eq!(status_name(&timed_out), CLIENT_DEADLINE);
        assert_eq!(status_name(&tonic::Status::cancelled("client went away")), "CANCELLED");
        assert_eq!(status_name(&tonic::Status::deadline_exceeded("after the split stage")), "DEADLINE_EXCEEDED");
    }

    #[test]
    fn code_names_in_grpc_spelling() {
        assert_eq!(code_name(tonic::Code::ResourceExhausted), "RESOURCE_EXHAUSTED");
        assert_eq!(code_name(tonic::Code::DeadlineExceeded), "DEADLINE_EXCEEDED");
        assert_eq!(code_name(tonic::Code::Unavailable), "UNAVAILABLE");
        assert_eq!(code_name(tonic::Code::Ok), "OK");
    }

    #[test]
    fn reads_a_json_response() {
        let body = br#"{"frameId": "a", "instances": [{"virtualCount": 7}, {}], "timings": {"totalUs": "9", "ifstComputeUs": "4"}}"#;
        let Outcome::Ok { instances, timings, virtual_points, .. } = json_outcome(body) else { panic!("not ok") };
        assert_eq!((instances, timings.total_us, timings.ifst_compute_us, virtual_points), (2, 9, 4, 7));
        assert_eq!(json_outcome(b"<html>"), Outcome::Err("BAD_RESPONSE".into()));
    }
}

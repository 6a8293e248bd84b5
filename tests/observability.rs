//! What operators see: `x-request-id` taken or generated and echoed on
//! both transports; the transport label telling unary and streaming gRPC
//! apart; the 58 ms bucket; `wysiwyd_build_info`; the in-flight gauge the
//! autoscaler reads; `/metrics` on a port of its own.

mod common;

use common::*;
use prost::Message as _;
use reqwest::StatusCode;
use std::net::SocketAddr;
use std::time::Duration;
use wysiwyd_server::{ServeConfig, Servers};

const ID: &str = "req-42.abc";

fn is_generated(id: &str) -> bool {
    id.len() == 32 && id.bytes().all(|b| b.is_ascii_hexdigit())
}

async fn post_proto(servers: &Servers, req: &wysiwyd_proto::DensifyRequest, id: Option<&str>) -> reqwest::Response {
    let mut r = reqwest::Client::new()
        .post(http_url(servers, "/v1/densify"))
        .header("content-type", "application/x-protobuf")
        .header("traceparent", "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01")
        .body(req.encode_to_vec());
    if let Some(id) = id {
        r = r.header("x-request-id", id);
    }
    r.send().await.unwrap()
}

fn header(resp: &reqwest::Response) -> String {
    resp.headers().get("x-request-id").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default()
}

fn with_id<T>(msg: T, id: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    r.metadata_mut().insert("x-request-id", id.parse().unwrap());
    r
}

fn meta(m: &tonic::metadata::MetadataMap) -> String {
    m.get("x-request-id").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default()
}

async fn scrape(url: String) -> String {
    let resp = reqwest::get(url).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    resp.text().await.unwrap()
}

/// The value of the first sample whose name-and-labels starts with `prefix` and contains every `needle`.
fn sample(text: &str, prefix: &str, needles: &[&str]) -> Option<f64> {
    text.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        let (k, v) = l.rsplit_once(' ')?;
        (k.starts_with(prefix) && needles.iter().all(|n| k.contains(n))).then(|| v.parse().ok())?
    })
}

#[tokio::test]
async fn request_ids_are_echoed_over_both_transports() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let frame = synthetic_frame("rid");
    let mut bad = frame.request.clone();
    bad.image_width = 0;

    // HTTP: the caller's id comes back on success and on error; absent, one is made.
    let resp = post_proto(&servers, &frame.request, Some(ID)).await;
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(header(&resp), ID);
    let resp = post_proto(&servers, &bad, Some(ID)).await;
    assert_eq!(resp.status(), StatusCode::BAD_REQUEST);
    assert_eq!(header(&resp), ID);
    let resp = post_proto(&servers, &bad, None).await;
    assert!(is_generated(&header(&resp)), "{:?}", header(&resp));
    let resp = post_proto(&servers, &bad, Some("has a space")).await;
    assert!(is_generated(&header(&resp)), "an unusable id is replaced: {:?}", header(&resp));
    let live = reqwest::get(http_url(&servers, "/health/live")).await.unwrap();
    assert!(is_generated(&header(&live)), "every route answers with an id");

    // gRPC unary: in the response metadata, and in the error's.
    let mut client = grpc_client(&servers).await;
    let resp = client.densify(with_id(frame.request.clone(), ID)).await.unwrap();
    assert_eq!(meta(resp.metadata()), ID);
    let e = client.densify(with_id(bad.clone(), ID)).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert_eq!(meta(e.metadata()), ID);
    let resp = client.densify(frame.request.clone()).await.unwrap();
    assert!(is_generated(&meta(resp.metadata())));

    // gRPC stream: once, in the response's initial metadata.
    let frames = vec![frame.request.clone(), bad];
    let resp = client.densify_stream(with_id(tokio_stream::iter(frames), ID)).await.unwrap();
    assert_eq!(meta(resp.metadata()), ID);
    let results: Vec<_> = futures::StreamExt::collect::<Vec<_>>(resp.into_inner()).await;
    assert_eq!(results.len(), 2);
}

#[tokio::test]
async fn metrics_tell_transports_apart_and_resolve_the_budget() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let frame = synthetic_frame("labels");
    let mut client = grpc_client(&servers).await;
    client.densify(frame.request.clone()).await.unwrap();
    let resp = client.densify_stream(tokio_stream::iter(vec![frame.request.clone()])).await.unwrap();
    assert_eq!(futures::StreamExt::collect::<Vec<_>>(resp.into_inner()).await.len(), 1);
    assert_eq!(post_proto(&servers, &frame.request, None).await.status(), StatusCode::OK);

    let text = scrape(http_url(&servers, "/metrics")).await;
    for transport in ["grpc_unary", "grpc_stream", "http"] {
        let label = format!("transport=\"{transport}\"");
        let n = sample(&text, "wysiwyd_requests_total{", &[&label, "outcome=\"ok\""]);
        assert!(n.is_some_and(|n| n >= 1.0), "{transport} in\n{text}");
        let le = sample(&text, "wysiwyd_frame_duration_seconds_bucket{", &[&label, "le=\"0.058\""]);
        assert!(le.is_some(), "58 ms bucket of {transport} in\n{text}");
    }
    assert!(!text.contains("transport=\"grpc\""), "the old label is gone:\n{text}");
    assert!(sample(&text, "wysiwyd_stage_duration_seconds_bucket{", &["stage=\"encode\"", "le=\"0.0001\""]).is_some());
    let contract = format!("contract=\"{}\"", wysiwyd_core::contract::CONTRACT);
    let version = format!("version=\"{}\"", env!("CARGO_PKG_VERSION"));
    assert_eq!(sample(&text, "wysiwyd_build_info{", &[&contract, &version, "git_sha="]), Some(1.0), "{text}");
    assert!(text.contains("# TYPE wysiwyd_in_flight_frames gauge"), "{text}");
    assert_eq!(servers.in_flight(), 0, "every frame answered");
}

/// The gauge rises while frames are being computed and the server's count
/// falls back to 0 once all are answered (the process-wide gauge is shared
/// with the other tests of this binary, so its exact value is not asserted).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_flight_frames_are_counted_while_they_run() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let frame = synthetic_frame("busy");
    let url = http_url(&servers, "/metrics");
    let mut client = grpc_client(&servers).await;
    let sends = futures::future::join_all((0..8).map(|_| {
        let mut c = client.clone();
        let req = frame.request.clone();
        async move { c.densify(req).await.map(|_| ()) }
    }));
    tokio::pin!(sends);
    let mut seen = 0.0f64;
    let results = loop {
        tokio::select! {
            r = &mut sends => break r,
            text = scrape(url.clone()) => {
                seen = seen.max(sample(&text, "wysiwyd_in_flight_frames", &[]).unwrap_or(0.0));
                seen = seen.max(servers.in_flight() as f64);
            }
        }
    };
    assert!(results.iter().all(Result::is_ok), "{results:?}");
    assert!(seen >= 1.0, "8 frames in flight and never one counted");
    assert_eq!(servers.in_flight(), 0);
    client.densify(frame.request).await.unwrap();
    assert_eq!(servers.in_flight(), 0);
}

#[tokio::test]
async fn metrics_on_their_own_port() {
    let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let cfg = ServeConfig { metrics_addr: Some(any), ..ServeConfig::for_core(&test_config(), any, any) };
    let servers = wysiwyd_server::bind(cfg).await.unwrap();
    let metrics = servers.metrics.expect("a bound metrics address");
    let text = scrape(format!("http://{metrics}/metrics")).await;
    assert!(text.contains("wysiwyd_build_info"), "{text}");
    let on_api = reqwest::get(http_url(&servers, "/metrics")).await.unwrap();
    assert_eq!(on_api.status(), StatusCode::NOT_FOUND, "/metrics moved off the API port");
    tokio::time::timeout(Duration::from_secs(10), servers.shutdown()).await.unwrap().unwrap();
}

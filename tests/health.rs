//! Readiness that tells the truth, seen from outside: a server that is
//! listening while its models load is live, not ready, and refuses frames
//! with UNAVAILABLE; it turns ready once the core is attached. And the
//! `wysiwyd health` probe's exit codes against a real server (loading,
//! serving, unknown service) and an unreachable port.

mod common;

use common::*;
use reqwest::StatusCode;
use serde_json::Value;
use std::net::SocketAddr;
use std::process::Command;
use std::time::{Duration, Instant};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;
use wysiwyd_server::{ServeConfig, Servers};

/// Both servers bound on free ports with no core yet: as `wysiwyd serve`
/// is while its models load.
async fn bind_loading() -> Servers {
    let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
    wysiwyd_server::bind(ServeConfig::for_core(&test_config(), any, any)).await.unwrap()
}

async fn get(servers: &Servers, path: &str) -> (StatusCode, Value) {
    let resp = reqwest::get(http_url(servers, path)).await.unwrap();
    (resp.status(), resp.json().await.unwrap_or(Value::Null))
}

async fn grpc_health(servers: &Servers) -> ServingStatus {
    let mut client = HealthClient::new(grpc_channel(servers).await);
    let resp = client.check(HealthCheckRequest { service: String::new() }).await.unwrap();
    ServingStatus::try_from(resp.into_inner().status).unwrap()
}

/// `wysiwyd health` (run off the async threads): exit code and its one line.
async fn probe(url: String, extra: &'static [&'static str]) -> (i32, String) {
    tokio::task::spawn_blocking(move || {
        let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd"))
            .args(["health", "--grpc", &url, "--timeout-ms", "3000"])
            .args(extra)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        assert_eq!(stdout.lines().count(), 1, "one line, got {stdout:?}");
        (out.status.code().unwrap_or(-1), stdout.trim().to_string())
    })
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loading_is_live_not_ready_and_refuses_frames_until_the_core_is_attached() {
    let servers = bind_loading().await;
    assert_eq!(get(&servers, "/health/live").await.0, StatusCode::OK);
    let (code, body) = get(&servers, "/health/ready").await;
    assert_eq!(code, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!((body["ready"].clone(), body["state"].clone()), (Value::Bool(false), "loading".into()), "{body}");
    assert_eq!(grpc_health(&servers).await, ServingStatus::NotServing);
    assert_eq!(get(&servers, "/v1/info").await.0, StatusCode::SERVICE_UNAVAILABLE);

    // A frame now is UNAVAILABLE on both transports, and says why.
    let frame = synthetic_frame("early");
    let mut client = grpc_client(&servers).await;
    let e = client.densify(frame.request.clone()).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unavailable);
    assert!(e.message().contains("still loading"), "{}", e.message());
    let resp = reqwest::Client::new()
        .post(http_url(&servers, "/v1/densify"))
        .header("content-type", "application/json")
        .body(serde_json::to_vec(&request_to_json(&frame.request)).unwrap())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert!(resp.text().await.unwrap().contains("still loading"));

    // The probe says NOT_SERVING (exit 1) while loading.
    let url = format!("http://{}", servers.grpc);
    assert_eq!(probe(url.clone(), &[]).await, (1, "NOT_SERVING".to_string()));

    // The core arrives: ready on both, and frames are served.
    servers.attach(start_core().await);
    let t = Instant::now();
    while get(&servers, "/health/ready").await.0 != StatusCode::OK {
        assert!(t.elapsed() < Duration::from_secs(10), "not ready 10 s after the core was attached");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    while grpc_health(&servers).await != ServingStatus::Serving {
        assert!(t.elapsed() < Duration::from_secs(10), "gRPC health not SERVING 10 s after the core was attached");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let resp = client.densify(frame.request.clone()).await.unwrap().into_inner();
    check_response(&frame, &resp);
    assert_eq!(probe(url.clone(), &[]).await, (0, "SERVING".to_string()));
    assert_eq!(probe(url.clone(), &["--service", "wysiwyd.v1.Densifier"]).await, (0, "SERVING".to_string()));
    let (code, line) = probe(url, &["--service", "nope.Nope"]).await;
    assert_eq!(code, 3, "{line}");
    assert!(line.starts_with("SERVICE_UNKNOWN"), "{line}");

    // Draining: not ready again, with the reason.
    let (grpc, http) = (servers.grpc, servers.http);
    servers.shutdown().await.unwrap();
    assert!(std::net::TcpStream::connect(http).is_err(), "HTTP still accepting after shutdown");
    assert_eq!(probe(format!("http://{grpc}"), &[]).await.0, 4, "a stopped server is unreachable");
}

#[tokio::test]
async fn draining_is_not_ready_with_its_reason() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    core.set_draining();
    let (code, body) = get(&servers, "/health/ready").await;
    assert_eq!(code, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(body["state"], "draining", "{body}");
    assert!(body["reason"].as_str().is_some_and(|r| !r.is_empty()), "{body}");
}

#[tokio::test]
async fn the_probe_reports_an_unreachable_port_and_a_bad_address() {
    // A port that was free a moment ago: nothing listens there.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (code, line) = probe(format!("http://127.0.0.1:{port}"), &[]).await;
    assert_eq!(code, 4, "{line}");
    assert!(line.starts_with("UNREACHABLE") && line.contains(&port.to_string()), "{line}");
    let (code, line) = probe("not a url".into(), &[]).await;
    assert_eq!(code, 4, "{line}");
    assert!(line.contains("bad address"), "{line}");
}

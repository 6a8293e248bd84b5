//! The HTTP server end to end: probes, metrics, info, densify in JSON and
//! protobuf, content types and the body limit.

mod common;

use common::*;
use prost::Message as _;
use reqwest::StatusCode;
use serde_json::Value;
use std::collections::HashMap;
use wysiwyd_proto as proto;

fn client() -> reqwest::Client {
    reqwest::Client::builder().build().unwrap()
}

async fn post_json(servers: &wysiwyd_server::Servers, body: &Value) -> reqwest::Response {
    client()
        .post(http_url(servers, "/v1/densify"))
        .header("content-type", "application/json")
        .body(serde_json::to_vec(body).unwrap())
        .send()
        .await
        .unwrap()
}

async fn post_proto(servers: &wysiwyd_server::Servers, req: &proto::DensifyRequest) -> reqwest::Response {
    client()
        .post(http_url(servers, "/v1/densify"))
        .header("content-type", "application/x-protobuf")
        .body(req.encode_to_vec())
        .send()
        .await
        .unwrap()
}

async fn error_of(resp: reqwest::Response) -> (StatusCode, Value) {
    let status = resp.status();
    assert_eq!(resp.headers()["content-type"], "application/json", "error bodies are JSON");
    (status, resp.json().await.unwrap())
}

#[tokio::test]
async fn liveness_and_readiness() {
    let (core, servers) = start_servers().await;
    let live = client().get(http_url(&servers, "/health/live")).send().await.unwrap();
    assert_eq!(live.status(), StatusCode::OK);
    core.set_draining();
    let ready = client().get(http_url(&servers, "/health/ready")).send().await.unwrap();
    assert_eq!(ready.status(), StatusCode::SERVICE_UNAVAILABLE);
    let v: Value = ready.json().await.unwrap();
    assert_eq!(v["ready"], false);
    // Liveness does not depend on readiness.
    let live = client().get(http_url(&servers, "/health/live")).send().await.unwrap();
    assert_eq!(live.status(), StatusCode::OK);
}

/// Waits on the core.
#[tokio::test]
async fn ready_once_the_core_is() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let ready = client().get(http_url(&servers, "/health/ready")).send().await.unwrap();
    assert_eq!(ready.status(), StatusCode::OK);
    core.set_draining();
    let ready = client().get(http_url(&servers, "/health/ready")).send().await.unwrap();
    assert_eq!(ready.status(), StatusCode::SERVICE_UNAVAILABLE);
}

#[tokio::test]
async fn info_reports_the_contract() {
    let (_core, servers) = start_servers().await;
    let resp = client().get(http_url(&servers, "/v1/info")).send().await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let v: Value = resp.json().await.unwrap();
    assert_eq!(v["contract"], wysiwyd_core::contract::CONTRACT);
    assert!(v["models"].is_array() && v["methods"].is_array(), "{v}");
    assert!(v["default_method"].is_string(), "{v}");
}

/// `# TYPE name kind` lines of a Prometheus text exposition.
fn metric_types(text: &str) -> HashMap<String, String> {
    text.lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .filter_map(|l| l.split_once(' ').map(|(n, t)| (n.to_string(), t.trim().to_string())))
        .collect()
}

/// Samples `name{labels} value` of a Prometheus text exposition.
fn samples(text: &str) -> Vec<(String, f64)> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .filter_map(|l| l.rsplit_once(' '))
        .map(|(k, v)| (k.to_string(), v.parse::<f64>().unwrap_or_else(|_| panic!("bad sample value in {k} {v}"))))
        .collect()
}

async fn scrape(servers: &wysiwyd_server::Servers) -> String {
    let resp = client().get(http_url(servers, "/metrics")).send().await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(resp.headers()["content-type"].to_str().unwrap().starts_with("text/plain"));
    resp.text().await.unwrap()
}

#[tokio::test]
async fn metrics_count_requests_by_outcome() {
    let (_core, servers) = start_servers().await;
    let mut bad = synthetic_frame("m").request;
    bad.image_width = 0;
    let resp = post_proto(&servers, &bad).await;
    assert_eq!(resp.status(), StatusCode::BAD_REQUEST);
    let text = scrape(&servers).await;
    let types = metric_types(&text);
    assert_eq!(types.get("wysiwyd_requests_total").map(String::as_str), Some("counter"), "{text}");
    let hit = samples(&text).into_iter().find(|(k, _)| {
        k.starts_with("wysiwyd_requests_total{")
            && k.contains("transport=\"http\"")
            && k.contains("outcome=\"INVALID_ARGUMENT\"")
    });
    assert!(hit.is_some_and(|(_, v)| v >= 1.0), "{text}");
}

/// Waits on the core.
#[tokio::test]
async fn metrics_have_stage_and_frame_histograms_after_a_frame() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let frame = synthetic_frame("metrics");
    let resp = post_proto(&servers, &frame.request).await;
    assert_eq!(resp.status(), StatusCode::OK);
    let text = scrape(&servers).await;
    let types = metric_types(&text);
    for (name, kind) in [
        ("wysiwyd_requests_total", "counter"),
        ("wysiwyd_instances_total", "counter"),
        ("wysiwyd_stage_duration_seconds", "histogram"),
        ("wysiwyd_frame_duration_seconds", "histogram"),
    ] {
        assert_eq!(types.get(name).map(String::as_str), Some(kind), "{name} in\n{text}");
    }
    let s = samples(&text);
    assert!(s
        .iter()
        .any(|(k, v)| k.starts_with("wysiwyd_frame_duration_seconds_count{") && k.contains("http") && *v >= 1.0));
    assert!(s
        .iter()
        .any(|(k, _)| k.starts_with("wysiwyd_stage_duration_seconds_bucket{") && k.contains("stage=\"decode\"")));
}

/// Waits on the core.
#[tokio::test]
async fn densify_json() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let frame = synthetic_frame("json-frame");
    let resp = post_json(&servers, &request_to_json(&frame.request)).await;
    assert_eq!(resp.status(), StatusCode::OK, "{:?}", resp.text().await);
    assert!(resp.headers()["content-type"].to_str().unwrap().starts_with("application/json"));
    let v: Value = resp.json().await.unwrap();
    for i in v["instances"].as_array().unwrap() {
        assert!(i["virtualCount"].is_u64(), "virtualCount (uint32) a number in {i}");
        assert!(i["id"].is_string(), "id (uint64) a string in {i}");
        assert!(i["method"].as_str().unwrap().starts_with("METHOD_"), "method by name in {i}");
    }
    check_response(&frame, &response_from_json(&v));
    // The proto field names are read too.
    let resp = post_json(&servers, &request_to_json_as(&frame.request, JsonNames::Proto)).await;
    assert_eq!(resp.status(), StatusCode::OK, "{:?}", resp.text().await);
    check_response(&frame, &response_from_json(&resp.json().await.unwrap()));
}

/// Waits on the core.
#[tokio::test]
async fn densify_protobuf() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let frame = synthetic_frame("proto-frame");
    let resp = post_proto(&servers, &frame.request).await;
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()["content-type"], "application/x-protobuf");
    let body = resp.bytes().await.unwrap();
    let decoded = proto::DensifyResponse::decode(body.as_ref()).unwrap();
    check_response(&frame, &decoded);
}

/// Waits on the core.
#[tokio::test]
async fn kitti_frame_over_json() {
    let Some(frame) = kitti_frame("000008") else { return };
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let resp = post_json(&servers, &request_to_json(&frame.request)).await;
    assert_eq!(resp.status(), StatusCode::OK, "{:?}", resp.text().await);
    let v: Value = resp.json().await.unwrap();
    check_response(&frame, &response_from_json(&v));
}

#[tokio::test]
async fn unsupported_content_type_is_415() {
    let (_core, servers) = start_servers().await;
    let resp = client().post(http_url(&servers, "/v1/densify")).body("hello").send().await.unwrap();
    let (status, v) = error_of(resp).await;
    assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert_eq!(v["error"]["code"], 415);
    assert_eq!(json_error_field(&v), "content-type");
    assert_eq!(json_error_reason(&v), "UNSUPPORTED_MEDIA_TYPE");
    let resp = client()
        .post(http_url(&servers, "/v1/densify"))
        .header("content-type", "text/csv")
        .body("1,2")
        .send()
        .await
        .unwrap();
    assert_eq!(error_of(resp).await.0, StatusCode::UNSUPPORTED_MEDIA_TYPE);
}

#[tokio::test]
async fn body_above_the_limit_is_413() {
    let (core, servers) = start_servers().await;
    let limit = wysiwyd_server::server::max_request_bytes(core.limits());
    let resp = client()
        .post(http_url(&servers, "/v1/densify"))
        .header("content-type", "application/x-protobuf")
        .body(vec![0u8; limit + 1])
        .send()
        .await;
    // The server may answer before reading the whole body and close the
    // connection; either the 413 arrives or the upload is cut short.
    match resp {
        Ok(r) => {
            let (status, v) = error_of(r).await;
            assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
            assert_eq!(json_error_field(&v), "body");
            assert_eq!(json_error_reason(&v), "BODY_TOO_LARGE");
        }
        Err(e) => println!("upload cut short by the server: {e}"),
    }
}

#[tokio::test]
async fn a_body_of_400k_points_fits_the_limit() {
    let (_core, servers) = start_servers().await;
    // 400k points as JSON base64 (the larger wire form) reach validation:
    // the answer is about the frame, not the body size.
    let mut r = synthetic_frame("big").request;
    r.points = vec![0u8; 400_000 * 16];
    r.calibration = None;
    let resp = post_json(&servers, &request_to_json(&r)).await;
    let (status, v) = error_of(resp).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(json_error_field(&v), "calibration", "{v}");
}

#[tokio::test]
async fn unknown_json_fields_are_refused_with_their_path() {
    let (_core, servers) = start_servers().await;
    let mut body = request_to_json(&synthetic_frame("typo").request);
    body["instances"][1]["mask"]["rle"]["countz"] = Value::from("x");
    let (status, v) = error_of(post_json(&servers, &body).await).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!((&v["error"]["code"], &v["error"]["status"]), (&Value::from(400), &Value::from("INVALID_ARGUMENT")));
    assert_eq!(json_error_field(&v), "instances[1].mask.rle.countz");
    assert_eq!(json_error_reason(&v), "MALFORMED_BODY");
    assert!(v["error"]["message"].as_str().unwrap().contains("unknown field"), "{v}");

    let mut body = request_to_json(&synthetic_frame("typo").request);
    body["option"] = Value::Null;
    let (_, v) = error_of(post_json(&servers, &body).await).await;
    assert_eq!(json_error_field(&v), "option");

    // A type error names the key as the client sent it.
    let mut body = request_to_json_as(&synthetic_frame("typo").request, JsonNames::Proto);
    body["image_width"] = Value::from("wide");
    let (_, v) = error_of(post_json(&servers, &body).await).await;
    assert_eq!(json_error_field(&v), "image_width");
    let mut body = request_to_json(&synthetic_frame("typo").request);
    body["frameId"] = Value::from(5);
    let (_, v) = error_of(post_json(&servers, &body).await).await;
    assert_eq!(json_error_field(&v), "frameId");

    let (_, v) = error_of(post_json(&servers, &Value::from("not an object")).await).await;
    assert_eq!(v["error"]["status"], "INVALID_ARGUMENT");
}

#[tokio::test]
async fn garbage_protobuf_is_400() {
    let (_core, servers) = start_servers().await;
    let resp = client()
        .post(http_url(&servers, "/v1/densify"))
        .header("content-type", "application/x-protobuf")
        .body(vec![0xff, 0xff, 0xff, 0x01, 0x02])
        .send()
        .await
        .unwrap();
    let (status, v) = error_of(resp).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(v["error"]["message"].as_str().unwrap().contains("not a valid wysiwyd.v1.DensifyRequest"), "{v}");
}

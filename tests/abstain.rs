//! Abstaining as a user meets it, on real servers: an instance whose mask
//! holds almost no lidar return comes back empty, flagged `abstained`, with
//! its low confidence and the reason, instead of virtual points guessed from
//! the background; the request's `min_confidence` moves the line (0 = never
//! abstain, then `nearest` serves it), on gRPC and HTTP alike; and the
//! abstentions are counted in /metrics.

mod common;

use common::*;
use serde_json::json;
use wysiwyd_core::geometry::kitti::points_to_bytes;
use wysiwyd_proto as proto;

/// The synthetic frame with the pedestrian (instance 2) left with two
/// lidar points in its mask; the car (instance 1) keeps all of its points.
fn starved_frame(id: &str) -> TestFrame {
    let mut f = synthetic_frame(id);
    let person = f.masks[1].1.clone();
    let mut inside = 0;
    let points: Vec<[f32; 4]> = unpack::<4>(&f.request.points)
        .into_iter()
        .filter(|p| {
            let cam = f.calib.lidar_to_camera([p[0], p[1], p[2]]);
            let hit = cam[2] > 0.0 && f.calib.camera_to_pixel(cam).is_some_and(|(u, v)| person.contains_uv(u, v));
            if hit {
                inside += 1;
            }
            !hit || inside <= 2
        })
        .collect();
    f.request.points = points_to_bytes(&points);
    f
}

fn with_min_confidence(mut f: TestFrame, min: Option<f32>) -> TestFrame {
    f.request.options.as_mut().unwrap().min_confidence = min;
    f
}

#[tokio::test]
async fn an_instance_without_lidar_evidence_is_abstained_on_not_guessed() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut grpc = grpc_client(&servers).await;

    // The server's default (0.5).
    let f = starved_frame("default");
    let resp = grpc.densify(f.request.clone()).await.unwrap().into_inner();
    check_response(&f, &resp);
    let (car, person) = (&resp.instances[0], &resp.instances[1]);
    assert_eq!(person.frustum_count, 2, "{person:?}");
    assert!(person.abstained && person.virtual_count == 0, "{person:?}");
    assert_eq!(person.method, proto::Method::Wysiwyd as i32, "abstaining is not a fallback to another method");
    assert!(person.confidence.is_some_and(|c| c < 0.5), "{:?}", person.confidence);
    assert!(
        person.fallback_reason.contains("abstained") && person.fallback_reason.contains("min_confidence 0.50"),
        "{}",
        person.fallback_reason
    );
    assert!(!car.abstained && car.virtual_count > 0 && car.confidence.is_some_and(|c| c > 0.5), "{car:?}");

    // 0: never abstain; IFST keeps too few of two points and `nearest` serves it.
    let f = with_min_confidence(starved_frame("zero"), Some(0.0));
    let resp = grpc.densify(f.request.clone()).await.unwrap().into_inner();
    check_response(&f, &resp);
    let person = &resp.instances[1];
    assert!(!person.abstained && person.virtual_count > 0, "{person:?}");
    assert_eq!(person.method, proto::Method::Nearest as i32);
    assert!(person.fallback_reason.contains("IFST kept"), "{}", person.fallback_reason);

    // 1: nothing is sure enough; MDCNet does not run at all.
    let f = with_min_confidence(synthetic_frame("one"), Some(1.0));
    let resp = grpc.densify(f.request.clone()).await.unwrap().into_inner();
    assert!(resp.instances.iter().all(|i| i.abstained && i.virtual_count == 0), "{:?}", resp.instances);
    assert_eq!(resp.timings.unwrap().mdcnet_compute_us, 0, "abstained instances skip the mesh and MDCNet");

    // A geometric method has no IFST: no confidence, never abstained.
    let mut f = with_min_confidence(starved_frame("nearest"), Some(1.0));
    f.request.options.as_mut().unwrap().method = proto::Method::Nearest as i32;
    let resp = grpc.densify(f.request.clone()).await.unwrap().into_inner();
    assert!(resp.instances.iter().all(|i| i.confidence.is_none() && !i.abstained), "{:?}", resp.instances);

    // HTTP JSON: the same fields, in proto3 JSON spelling.
    let mut body = request_to_json(&starved_frame("http").request);
    body["options"]["minConfidence"] = json!(0.5);
    let http = reqwest::Client::new();
    let v: serde_json::Value =
        http.post(http_url(&servers, "/v1/densify")).json(&body).send().await.unwrap().json().await.unwrap();
    let person = &v["instances"][1];
    assert_eq!(person["abstained"], json!(true), "{person}");
    assert!(person["confidence"].as_f64().is_some_and(|c| c < 0.5), "{person}");
    assert!(v["instances"][0]["confidence"].as_f64().is_some_and(|c| c > 0.5), "{v}");

    let metrics = http.get(http_url(&servers, "/metrics")).send().await.unwrap().text().await.unwrap();
    let abstained: f64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("wysiwyd_abstained_instances_total "))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no abstention counter in {metrics}"));
    // default 1, min 1.0 two, HTTP 1.
    assert!(abstained >= 4.0, "{abstained}");
}

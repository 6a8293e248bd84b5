//! The gRPC server end to end: health checking, reflection, unary and
//! streaming densify (order, in-band errors, pipelining), and the drain.

mod common;

use common::*;
use futures::StreamExt;
use std::time::{Duration, Instant};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
use tonic_reflection::pb::v1::ServerReflectionRequest;
use wysiwyd_proto as proto;
use wysiwyd_proto::densify_stream_response::Outcome;

const SERVICE: &str = "wysiwyd.v1.Densifier";

async fn health_of(client: &mut HealthClient<tonic::transport::Channel>, service: &str) -> ServingStatus {
    let r = client.check(HealthCheckRequest { service: service.into() }).await.unwrap().into_inner();
    ServingStatus::try_from(r.status).unwrap()
}

async fn wait_health(client: &mut HealthClient<tonic::transport::Channel>, want: ServingStatus) {
    let t = Instant::now();
    loop {
        let (a, b) = (health_of(client, "").await, health_of(client, SERVICE).await);
        if a == want && b == want {
            return;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "health stayed {a:?}/{b:?}, wanted {want:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits on the core: it must become ready for SERVING.
#[tokio::test]
async fn health_serves_when_ready_and_not_when_draining() {
    let (core, servers) = start_servers().await;
    let mut health = HealthClient::new(grpc_channel(&servers).await);
    wait_ready(&core).await;
    wait_health(&mut health, ServingStatus::Serving).await;
    core.set_draining();
    wait_health(&mut health, ServingStatus::NotServing).await;
}

#[tokio::test]
async fn health_is_not_serving_while_the_core_is_not_ready() {
    let (core, servers) = start_servers().await;
    core.set_draining();
    let mut health = HealthClient::new(grpc_channel(&servers).await);
    wait_health(&mut health, ServingStatus::NotServing).await;
    // An unknown service is NOT_FOUND, per the health checking protocol.
    let e = health.check(HealthCheckRequest { service: "nope.Nope".into() }).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
}

#[tokio::test]
async fn reflection_lists_the_services() {
    let (_core, servers) = start_servers().await;
    let mut client = ServerReflectionClient::new(grpc_channel(&servers).await);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut responses = client.server_reflection_info(futures::stream::iter([req])).await.unwrap().into_inner();
    let resp = responses.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = resp.message_response else {
        panic!("unexpected reflection answer {resp:?}");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for want in [SERVICE, "grpc.health.v1.Health", "grpc.reflection.v1.ServerReflection"] {
        assert!(names.iter().any(|n| n == want), "{want} missing from {names:?}");
    }
    // The Densifier's file descriptor is served too.
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::FileContainingSymbol(SERVICE.into())),
    };
    let mut responses = client.server_reflection_info(futures::stream::iter([req])).await.unwrap().into_inner();
    let resp = responses.next().await.unwrap().unwrap();
    assert!(
        matches!(resp.message_response, Some(MessageResponse::FileDescriptorResponse(f)) if !f.file_descriptor_proto.is_empty())
    );
}

/// Waits on the core.
#[tokio::test]
async fn unary_densify_returns_virtual_points_in_their_masks() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut client = grpc_client(&servers).await;
    let frame = synthetic_frame("synthetic-unary");
    let resp = client.densify(frame.request.clone()).await.unwrap().into_inner();
    check_response(&frame, &resp);
    assert!(resp.instances.iter().any(|i| i.virtual_count > 0), "no virtual points at all: {:?}", resp.instances);
}

/// Waits on the core: the baselines too must answer inside the masks.
#[tokio::test]
async fn unary_densify_with_each_method() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut client = grpc_client(&servers).await;
    for method in [proto::Method::Wysiwyd, proto::Method::Nearest, proto::Method::Ipbasic] {
        let mut frame = synthetic_frame(&format!("method-{}", method.as_str_name()));
        frame.request.options = Some(proto::Options { method: method as i32, ..Default::default() });
        let resp = client.densify(frame.request.clone()).await.unwrap().into_inner();
        check_response(&frame, &resp);
    }
}

/// Waits on the core: `pixel_stride` turns the vertex lattice into a depth
/// for every (k-th) mask pixel, for every method, still inside the masks.
#[tokio::test]
async fn pixel_stride_fills_the_masks() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut client = grpc_client(&servers).await;
    for method in [proto::Method::Wysiwyd, proto::Method::Nearest, proto::Method::Ipbasic] {
        let mut counts = Vec::new();
        for stride in [0, 2, 1] {
            let mut frame = synthetic_frame(&format!("stride-{stride}-{}", method.as_str_name()));
            // No edge trim: every mask pixel is asked for.
            frame.request.options = Some(proto::Options {
                method: method as i32,
                pixel_stride: stride,
                edge_trim_px: Some(0),
                ..Default::default()
            });
            let resp = client.densify(frame.request.clone()).await.unwrap().into_inner();
            check_response(&frame, &resp);
            counts.push(resp.instances.iter().map(|i| (i.virtual_count, i.id)).collect::<Vec<_>>());
            if stride == 1 {
                // Every mask pixel that has a lattice vertex within reach gets a point: nearly all of it.
                for inst in &resp.instances {
                    let mask = &frame.masks.iter().find(|(id, _)| *id == inst.id).unwrap().1;
                    let px = mask.pixel_count() as u32;
                    assert!(inst.virtual_count <= px, "{inst:?}: more points than the {px} mask pixels");
                    assert!(
                        inst.virtual_count * 10 >= px * 9,
                        "{method:?} {}: {} of {px} pixels",
                        inst.id,
                        inst.virtual_count
                    );
                }
            }
        }
        for ((&(lattice, id), &(half, _)), &(full, _)) in counts[0].iter().zip(&counts[1]).zip(&counts[2]) {
            assert!(lattice <= half && half < full, "{method:?} instance {id}: {lattice} {half} {full}");
        }
    }
}

#[tokio::test]
async fn edge_trim_drops_the_points_near_the_mask_edge_for_every_method() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut client = grpc_client(&servers).await;
    for method in [proto::Method::Wysiwyd, proto::Method::Nearest, proto::Method::Ipbasic] {
        let mut counts = Vec::new();
        for trim in [Some(0), None, Some(1), Some(3)] {
            let mut frame = synthetic_frame(&format!("trim-{trim:?}-{}", method.as_str_name()));
            frame.request.options = Some(proto::Options {
                method: method as i32,
                pixel_stride: 1,
                edge_trim_px: trim,
                ..Default::default()
            });
            let resp = client.densify(frame.request.clone()).await.unwrap().into_inner();
            check_response(&frame, &resp);
            let r = i64::from(trim.unwrap_or(1));
            for inst in &resp.instances {
                let mask = &frame.masks.iter().find(|(id, _)| *id == inst.id).unwrap().1;
                for p in unpack::<4>(&inst.virtual_points) {
                    let (u, v) = frame.calib.camera_to_pixel(frame.calib.lidar_to_camera([p[0], p[1], p[2]])).unwrap();
                    let (x, y) = (u.floor() as i64, v.floor() as i64);
                    // Within r - 1 of the pixel (a point projects back to within a pixel of its own), all is mask.
                    let inside = (-(r - 1)..r).all(|dx| (-(r - 1)..r).all(|dy| mask.contains(x + dx, y + dy)));
                    assert!(r == 0 || inside, "{method:?} trim {r}: {p:?} at ({u:.1}, {v:.1}) is at the edge");
                }
            }
            counts.push(resp.instances.iter().map(|i| (i.virtual_count, i.edge_trimmed_count)).collect::<Vec<_>>());
        }
        assert_eq!(counts[1], counts[2], "{method:?}: the server's default trim is 1 pixel");
        // The response says how many points the trim left out: untrimmed = served + trimmed.
        for trimmed in &counts[1..] {
            for (&(none, zero), &(served, cut)) in counts[0].iter().zip(trimmed) {
                assert_eq!((zero, served + cut), (0, none), "{method:?}");
            }
        }
        let counts: Vec<Vec<u32>> = counts.iter().map(|c| c.iter().map(|&(n, _)| n).collect()).collect();
        for (k, ((&none, &one), &three)) in counts[0].iter().zip(&counts[2]).zip(&counts[3]).enumerate() {
            assert!(none > one && one > three && three > 0, "{method:?} instance {k}: {none} {one} {three}");
        }
    }
}

fn bad_frame(id: &str) -> proto::DensifyRequest {
    let mut r = synthetic_frame(id).request;
    r.points.truncate(r.points.len() - 3);
    r
}

/// Frame ids of a stream's answers, with each one's error (if any).
async fn run_stream(
    client: &mut proto::densifier_client::DensifierClient<tonic::transport::Channel>,
    frames: Vec<proto::DensifyRequest>,
) -> Vec<proto::DensifyStreamResponse> {
    let mut out = client.densify_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    let mut got = Vec::new();
    while let Some(r) = out.next().await {
        got.push(r.unwrap());
    }
    got
}

#[tokio::test]
async fn stream_keeps_order_and_survives_a_bad_frame() {
    let (_core, servers) = start_servers().await;
    let mut client = grpc_client(&servers).await;
    let ids = ["s0", "s1", "s2", "bad", "s4", "s5", "s6", "s7", "s8", "s9"];
    let frames: Vec<_> =
        ids.iter().map(|id| if *id == "bad" { bad_frame(id) } else { synthetic_frame(id).request }).collect();
    let got = run_stream(&mut client, frames).await;
    let got_ids: Vec<&str> = got.iter().map(|r| r.frame_id.as_str()).collect();
    assert_eq!(got_ids, ids, "one answer per frame, in arrival order");
    for r in &got {
        match &r.outcome {
            Some(Outcome::Error(e)) if r.frame_id == "bad" => {
                assert_eq!(e.code, "INVALID_ARGUMENT");
                assert_eq!(e.field, "points");
                assert!(e.message.contains("multiple of 16"), "{}", e.message);
            }
            Some(Outcome::Error(e)) => {
                // Good frames are never refused for their content.
                assert_ne!(e.code, "INVALID_ARGUMENT", "frame {}: {e:?}", r.frame_id);
            }
            Some(Outcome::Result(res)) => assert_eq!(res.frame_id, r.frame_id),
            None => panic!("frame {} has no outcome", r.frame_id),
        }
    }
    // The connection is still good after the stream.
    let again = run_stream(&mut client, vec![bad_frame("after")]).await;
    assert_eq!(again.len(), 1);
}

/// Waits on the core.
#[tokio::test]
async fn stream_densifies_every_good_frame() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut client = grpc_client(&servers).await;
    let frames: Vec<TestFrame> = (0..8).map(|i| synthetic_frame(&format!("frame-{i}"))).collect();
    let mut requests: Vec<_> = frames.iter().map(|f| f.request.clone()).collect();
    requests.insert(3, bad_frame("bad"));
    let got = run_stream(&mut client, requests).await;
    assert_eq!(got.len(), 9);
    let mut good = frames.iter();
    for r in &got {
        match &r.outcome {
            Some(Outcome::Result(res)) => check_response(good.next().unwrap(), res),
            Some(Outcome::Error(e)) => assert_eq!((r.frame_id.as_str(), e.field.as_str()), ("bad", "points"), "{e:?}"),
            None => panic!("no outcome"),
        }
    }
}

/// Waits on the core (KITTI data optional: skips without it).
#[tokio::test]
async fn kitti_frames_densify_over_a_stream() {
    if !kitti_available() {
        return;
    }
    let frames: Vec<TestFrame> = KITTI_IDS.iter().filter_map(|id| kitti_frame(id)).collect();
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut client = grpc_client(&servers).await;
    let got = run_stream(&mut client, frames.iter().map(|f| f.request.clone()).collect()).await;
    assert_eq!(got.len(), frames.len());
    for (f, r) in frames.iter().zip(&got) {
        match &r.outcome {
            Some(Outcome::Result(res)) => {
                check_response(f, res);
                let n: u32 = res.instances.iter().map(|i| i.virtual_count).sum();
                let t = res.timings.unwrap_or_default();
                println!(
                    "KITTI {}: {} points, {} instances, {n} virtual points; decode {} us, encode {} us, total {} us",
                    f.request.frame_id,
                    f.request.points.len() / 16,
                    res.instances.len(),
                    t.decode_us,
                    t.encode_us,
                    t.total_us
                );
            }
            other => panic!("frame {}: {other:?}", r.frame_id),
        }
    }
}

#[tokio::test]
async fn dropping_a_stream_leaves_the_server_healthy() {
    let (_core, servers) = start_servers().await;
    let mut client = grpc_client(&servers).await;
    {
        let (tx, rx) = tokio::sync::mpsc::channel(8);
        for i in 0..4 {
            tx.send(synthetic_frame(&format!("dropped-{i}")).request).await.unwrap();
        }
        let out = client.densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap();
        drop(out);
        drop(tx);
    }
    let got = run_stream(&mut client, vec![bad_frame("next")]).await;
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].frame_id, "next");
}

#[tokio::test]
async fn shutdown_drains_open_streams_and_stops() {
    let (core, servers) = start_servers().await;
    let grpc = servers.grpc;
    let mut client = grpc_client(&servers).await;
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    tx.send(bad_frame("before-drain")).await.unwrap();
    let mut out = client.densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    let first = out.next().await.unwrap().unwrap();
    assert_eq!(first.frame_id, "before-drain");

    let t = Instant::now();
    servers.shutdown().await.unwrap();
    let took = t.elapsed();
    assert!(!core.is_ready(), "readiness must be false after the drain");
    assert!(took < core.config().drain_timeout + Duration::from_secs(1), "shutdown took {took:?}");
    // The open stream ended with UNAVAILABLE instead of hanging.
    let end = tokio::time::timeout(Duration::from_secs(2), out.next()).await.unwrap();
    match end {
        Some(Err(status)) => assert_eq!(status.code(), tonic::Code::Unavailable, "{status:?}"),
        other => panic!("expected UNAVAILABLE at the end of the stream, got {other:?}"),
    }
    drop(tx);
    // No new connections are accepted.
    assert!(tokio::net::TcpStream::connect(grpc).await.is_err(), "still accepting after shutdown");
}

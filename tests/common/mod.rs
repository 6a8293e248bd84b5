//! Shared helpers of the server tests: real servers on 127.0.0.1 port 0,
//! clients, a small synthetic frame, KITTI frames with box-derived masks,
//! the JSON form of a request, and result checks.
#![allow(dead_code)]

pub mod certs;

use base64::engine::general_purpose::STANDARD as B64;
use base64::Engine as _;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::geometry::kitti::{points_to_bytes, KittiFrame};
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::{encode_compressed, encode_counts, Mask};
use wysiwyd_core::Core;
use wysiwyd_proto as proto;
use wysiwyd_proto::densifier_client::DensifierClient;
use wysiwyd_server::Servers;

pub mod serve_process;

pub const KITTI_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti/training");
pub const KITTI_IDS: [&str; 3] = ["000000", "000001", "000008"];

/// KITTI frame 000001's calibration (the devkit's numbers).
pub use wysiwyd_core::geometry::{KITTI_P2 as P2, KITTI_R0_RECT as R0_RECT, KITTI_TR_VELO_TO_CAM as TR_VELO_TO_CAM};
pub const IMAGE_W: u32 = 1242;
pub const IMAGE_H: u32 = 375;

/// The configuration every server test runs with: the defaults, with a
/// short drain so shutdown tests finish quickly.
pub fn test_config() -> CoreConfig {
    CoreConfig { drain_timeout: Duration::from_secs(3), ..CoreConfig::default() }
}

pub async fn start_core() -> Arc<Core> {
    match Core::start(test_config()).await {
        Ok(c) => Arc::new(c),
        Err(e) => panic!("Core::start failed: {e}"),
    }
}

/// Both servers on free ports over a fresh core.
pub async fn start_servers() -> (Arc<Core>, Servers) {
    let core = start_core().await;
    let any = "127.0.0.1:0".parse().unwrap();
    let servers = wysiwyd_server::start(core.clone(), any, any).await.unwrap();
    (core, servers)
}

/// Waits until the core reports ready; the successful-densify tests need it.
pub async fn wait_ready(core: &Core) {
    let t = Instant::now();
    while !core.is_ready() {
        assert!(t.elapsed() < Duration::from_secs(10), "the core did not become ready within 10 s");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

pub async fn grpc_client(servers: &Servers) -> DensifierClient<Channel> {
    let channel = Channel::from_shared(format!("http://{}", servers.grpc)).unwrap().connect().await.unwrap();
    DensifierClient::new(channel)
        .max_decoding_message_size(wysiwyd_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(wysiwyd_proto::MAX_MESSAGE_BYTES)
}

pub async fn grpc_channel(servers: &Servers) -> Channel {
    Channel::from_shared(format!("http://{}", servers.grpc)).unwrap().connect().await.unwrap()
}

pub fn http_url(servers: &Servers, path: &str) -> String {
    format!("http://{}{}", servers.http, path)
}

pub fn kitti_calibration() -> Calibration {
    Calibration::kitti(&P2, &R0_RECT, &TR_VELO_TO_CAM).unwrap()
}

pub fn kitti_proto_calibration() -> proto::Calibration {
    proto::Calibration {
        kind: Some(proto::calibration::Kind::Kitti(proto::KittiCalibration {
            p2: P2.to_vec(),
            r0_rect: R0_RECT.to_vec(),
            tr_velo_to_cam: TR_VELO_TO_CAM.to_vec(),
        })),
    }
}

/// An axis-aligned box in the lidar frame, `[min, max]` per axis.
#[derive(Clone, Copy, Debug)]
pub struct LidarBox {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

/// Points on the faces of `b` that a sensor at the origin sees when the
/// box is straight ahead (its near face `x = min[0]` and its top), `step`
/// apart.
fn box_surface(b: LidarBox, step: f32, intensity: f32) -> Vec<[f32; 4]> {
    let mut pts = Vec::new();
    let n = |lo: f32, hi: f32| ((hi - lo) / step).round() as usize;
    for iy in 0..=n(b.min[1], b.max[1]) {
        for iz in 0..=n(b.min[2], b.max[2]) {
            pts.push([b.min[0], b.min[1] + iy as f32 * step, b.min[2] + iz as f32 * step, intensity]);
        }
    }
    for ix in 0..=n(b.min[0], b.max[0]) {
        for iy in 0..=n(b.min[1], b.max[1]) {
            pts.push([b.min[0] + ix as f32 * step, b.min[1] + iy as f32 * step, b.max[2], intensity]);
        }
    }
    pts
}

/// The rectangle covering the projection of `b`'s corners, as a mask.
fn box_mask(calib: &Calibration, b: LidarBox) -> Mask {
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for i in 0..8 {
        let c = [
            if i & 1 == 0 { b.min[0] } else { b.max[0] },
            if i & 2 == 0 { b.min[1] } else { b.max[1] },
            if i & 4 == 0 { b.min[2] } else { b.max[2] },
        ];
        let (u, v) = calib.camera_to_pixel(calib.lidar_to_camera(c)).unwrap();
        (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
    }
    let x0 = u0.floor().max(0.0) as u32;
    let y0 = v0.floor().max(0.0) as u32;
    let x1 = (u1.ceil() as u32).min(IMAGE_W);
    let y1 = (v1.ceil() as u32).min(IMAGE_H);
    let (w, h) = (x1 - x0, y1 - y0);
    Mask::from_crop(x0, y0, w, h, vec![true; (w * h) as usize]).unwrap()
}

/// A synthetic frame and what the checks need to judge its results.
pub struct TestFrame {
    pub request: proto::DensifyRequest,
    pub calib: Calibration,
    /// Instance id and its mask, as sent.
    pub masks: Vec<(u64, Mask)>,
}

/// A car-sized box 10 m ahead and a pedestrian-sized one to the left, on a
/// ground plane in front of a wall: about 8000 points. Instance 1 (the car)
/// has a compressed COCO RLE mask, instance 2 uncompressed counts.
pub fn synthetic_frame(frame_id: &str) -> TestFrame {
    let calib = kitti_calibration();
    let car = LidarBox { min: [10.0, -1.0, -1.6], max: [14.0, 1.0, -0.2] };
    let person = LidarBox { min: [8.0, 2.5, -1.7], max: [8.6, 3.1, 0.0] };
    let mut points = box_surface(car, 0.05, 0.4);
    points.extend(box_surface(person, 0.04, 0.2));
    // Ground: z = -1.73 (the sensor's height), 5..40 m ahead.
    for ix in 0..70 {
        for iy in 0..60 {
            points.push([5.0 + ix as f32 * 0.5, -15.0 + iy as f32 * 0.5, -1.73, 0.1]);
        }
    }
    // A wall 30 m ahead.
    for iy in 0..100 {
        for iz in 0..19 {
            points.push([30.0, -10.0 + iy as f32 * 0.2, -1.7 + iz as f32 * 0.2, 0.05]);
        }
    }
    let car_mask = box_mask(&calib, car);
    let person_mask = box_mask(&calib, person);
    let instances = vec![
        proto::Instance { id: 1, class_name: "Car".into(), score: 0.95, mask: Some(rle_compressed(&car_mask)) },
        proto::Instance { id: 2, class_name: "Pedestrian".into(), score: 0.8, mask: Some(rle_counts(&person_mask)) },
    ];
    let request = proto::DensifyRequest {
        frame_id: frame_id.into(),
        points: points_to_bytes(&points),
        calibration: Some(kitti_proto_calibration()),
        image_width: IMAGE_W,
        image_height: IMAGE_H,
        instances,
        options: Some(proto::Options {
            method: 0,
            deadline_ms: 0,
            return_merged: true,
            return_kept: true,
            pixel_stride: 0,
            allow_degrade: false,
            min_confidence: None,
            edge_trim_px: None,
        }),
    };
    TestFrame { request, calib, masks: vec![(1, car_mask), (2, person_mask)] }
}

pub fn rle_compressed(mask: &Mask) -> proto::Mask {
    proto::Mask {
        kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
            size: vec![IMAGE_H, IMAGE_W],
            counts_compressed: encode_compressed(mask, IMAGE_W, IMAGE_H),
            counts: vec![],
        })),
    }
}

pub fn rle_counts(mask: &Mask) -> proto::Mask {
    proto::Mask {
        kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
            size: vec![IMAGE_H, IMAGE_W],
            counts_compressed: String::new(),
            counts: encode_counts(mask, IMAGE_W, IMAGE_H),
        })),
    }
}

pub fn bitmap(x: u32, y: u32, w: u32, h: u32, data: Vec<u8>) -> proto::Mask {
    proto::Mask { kind: Some(proto::mask::Kind::Bitmap(proto::BitmapCrop { x, y, width: w, height: h, data })) }
}

/// Whether the KITTI frames are there; says so when they are not.
pub fn kitti_available() -> bool {
    let present = Path::new(KITTI_ROOT).join("velodyne").is_dir();
    if !present {
        println!("SKIP: KITTI data not found at {KITTI_ROOT}");
    }
    present
}

/// The KITTI folder, or `None` (after saying why) when it is absent.
pub fn kitti_dir() -> Option<PathBuf> {
    kitti_available().then(|| PathBuf::from(KITTI_ROOT))
}

/// A real KITTI frame with masks derived from its labelled boxes; `None`
/// (after saying why) when the data folder is absent.
pub fn kitti_frame(id: &str) -> Option<TestFrame> {
    if !kitti_available() {
        return None;
    }
    let root = Path::new(KITTI_ROOT);
    let frame = KittiFrame::load(root, id).unwrap();
    let instances = wysiwyd_core::sources::from_boxes::masks_from_boxes(
        &frame,
        wysiwyd_core::sources::from_boxes::DEFAULT_DILATE_PX,
    )
    .unwrap();
    let calib = frame.calib.to_calibration().unwrap();
    let (w, h) = (frame.image_width, frame.image_height);
    let masks: Vec<(u64, Mask)> = instances.iter().map(|i| (i.id, i.mask.clone())).collect();
    let request = proto::DensifyRequest {
        frame_id: id.into(),
        points: points_to_bytes(&frame.points),
        calibration: Some(proto::Calibration {
            kind: Some(proto::calibration::Kind::Kitti(proto::KittiCalibration {
                p2: frame.calib.p2.to_vec(),
                r0_rect: frame.calib.r0_rect.to_vec(),
                tr_velo_to_cam: frame.calib.tr_velo_to_cam.to_vec(),
            })),
        }),
        image_width: w,
        image_height: h,
        instances: instances
            .iter()
            .map(|i| proto::Instance {
                id: i.id,
                class_name: i.class_name.clone(),
                score: i.score,
                mask: Some(proto::Mask {
                    kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
                        size: vec![h, w],
                        counts_compressed: encode_compressed(&i.mask, w, h),
                        counts: vec![],
                    })),
                }),
            })
            .collect(),
        options: None,
    };
    Some(TestFrame { request, calib, masks })
}

/// Packed little-endian float32 rows.
pub fn unpack<const N: usize>(bytes: &[u8]) -> Vec<[f32; N]> {
    assert!(bytes.len().is_multiple_of(4 * N), "{} bytes is not a whole number of {N}-float rows", bytes.len());
    bytes
        .chunks_exact(4 * N)
        .map(|row| std::array::from_fn(|i| f32::from_le_bytes(row[4 * i..4 * i + 4].try_into().unwrap())))
        .collect()
}

/// Checks a successful response against its frame: ids echoed, timings
/// present and consistent, counts matching the bytes, and every virtual
/// point in front of the camera and projecting into its instance's mask
/// (one pixel of slack for rounding at the mask's edge).
pub fn check_response(frame: &TestFrame, resp: &proto::DensifyResponse) {
    assert_eq!(resp.frame_id, frame.request.frame_id);
    assert!(resp.contract.starts_with("wysiwyd-v1"), "contract {:?}", resp.contract);
    let t = resp.timings.expect("timings missing");
    assert!(t.total_us > 0, "total_us is 0: {t:?}");
    // The stages are disjoint parts of the frame's time, from its arrival
    // (receive) to the encoded answer: together at most the total.
    let stages = wysiwyd_server::proto_map::timings_from_proto(t);
    let sum: u64 = stages.stages().filter(|(s, _)| *s != wysiwyd_core::frame::Stage::Total).map(|(_, us)| us).sum();
    assert!(sum <= t.total_us, "stages sum to {sum} us, over the total: {t:?}");
    let ids: Vec<u64> = resp.instances.iter().map(|i| i.id).collect();
    let sent: Vec<u64> = frame.masks.iter().map(|(id, _)| *id).collect();
    assert_eq!(ids, sent, "instances come back in request order");
    let mut total_virtual = 0usize;
    for inst in &resp.instances {
        let mask = &frame.masks.iter().find(|(id, _)| *id == inst.id).unwrap().1;
        let pts = unpack::<4>(&inst.virtual_points);
        assert_eq!(pts.len(), inst.virtual_count as usize, "instance {} virtual_count", inst.id);
        total_virtual += pts.len();
        for p in &pts {
            let cam = frame.calib.lidar_to_camera([p[0], p[1], p[2]]);
            let (u, v) = frame
                .calib
                .camera_to_pixel(cam)
                .unwrap_or_else(|| panic!("instance {}: virtual point {p:?} is behind the camera", inst.id));
            let (x, y) = (u.floor() as i64, v.floor() as i64);
            let near = (-1..=1).any(|dx| (-1..=1).any(|dy| mask.contains(x + dx, y + dy)));
            assert!(near, "instance {}: virtual point {p:?} projects to ({u:.1}, {v:.1}), outside its mask", inst.id);
        }
        if !inst.kept_points.is_empty() {
            assert_eq!(unpack::<4>(&inst.kept_points).len(), inst.kept_count as usize);
        }
    }
    let opts = frame.request.options.unwrap_or_default();
    if opts.return_merged {
        let merged = unpack::<5>(&resp.merged_points);
        let n = frame.request.points.len() / 16;
        assert_eq!(merged.len(), n + total_virtual, "merged = real + virtual");
        assert_eq!(merged.iter().filter(|p| p[4] == 1.0).count(), total_virtual, "virtual flags");
    }
}

/// How a JSON client spells the keys of its body.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JsonNames {
    /// protobuf's canonical JSON names (`imageWidth`), as `json_format` writes by default.
    LowerCamel,
    /// the proto field names (`image_width`), `preserving_proto_field_name=True`.
    Proto,
}

fn method_name(m: i32) -> Value {
    match m {
        0 => Value::Null,
        1 => json!("METHOD_WYSIWYD"),
        2 => json!("METHOD_NEAREST"),
        3 => json!("METHOD_IPBASIC"),
        // An undefined number goes as a number, as protobuf's JSON writers send it.
        other => json!(other),
    }
}

/// proto3 JSON spells non-finite numbers as strings.
fn number(x: f64) -> Value {
    match x {
        x if x.is_nan() => json!("NaN"),
        x if x == f64::INFINITY => json!("Infinity"),
        x if x == f64::NEG_INFINITY => json!("-Infinity"),
        x => json!(x),
    }
}

fn numbers(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|&x| number(x)).collect())
}

/// Sets `key` (spelled per `names`) unless `value` is the proto3 default,
/// which canonical JSON writers omit.
fn put(obj: &mut Value, names: JsonNames, proto: &str, camel: &str, value: Value) {
    let default = match &value {
        Value::Null => true,
        Value::Bool(b) => !b,
        Value::Number(n) => n.as_f64() == Some(0.0),
        Value::String(s) => s.is_empty(),
        Value::Array(a) => a.is_empty(),
        Value::Object(_) => false,
    };
    if !default {
        obj[if names == JsonNames::Proto { proto } else { camel }] = value;
    }
}

/// The canonical proto3 JSON of a request, written independently of the
/// server's (generated) mapping: names per `names`, uint64 as strings,
/// bytes as base64, enums by name, defaults omitted.
pub fn request_to_json_as(r: &proto::DensifyRequest, names: JsonNames) -> Value {
    let mut body = json!({});
    put(&mut body, names, "frame_id", "frameId", json!(r.frame_id));
    put(&mut body, names, "points", "points", json!(B64.encode(&r.points)));
    put(&mut body, names, "image_width", "imageWidth", json!(r.image_width));
    put(&mut body, names, "image_height", "imageHeight", json!(r.image_height));
    if let Some(c) = &r.calibration {
        let mut cal = json!({});
        match &c.kind {
            Some(proto::calibration::Kind::Kitti(k)) => {
                let mut kitti = json!({});
                put(&mut kitti, names, "p2", "p2", numbers(&k.p2));
                put(&mut kitti, names, "r0_rect", "r0Rect", numbers(&k.r0_rect));
                put(&mut kitti, names, "tr_velo_to_cam", "trVeloToCam", numbers(&k.tr_velo_to_cam));
                cal["kitti"] = kitti;
            }
            Some(proto::calibration::Kind::Generic(g)) => {
                let mut generic = json!({});
                put(&mut generic, names, "k", "k", numbers(&g.k));
                put(&mut generic, names, "lidar_to_camera", "lidarToCamera", numbers(&g.lidar_to_camera));
                cal["generic"] = generic;
            }
            None => {}
        }
        body["calibration"] = cal;
    }
    let instances: Vec<Value> = r
        .instances
        .iter()
        .map(|i| {
            let mut v = json!({});
            // uint64 as a string; 0, the default, omitted.
            put(&mut v, names, "id", "id", if i.id == 0 { Value::Null } else { json!(i.id.to_string()) });
            put(&mut v, names, "class_name", "className", json!(i.class_name));
            put(&mut v, names, "score", "score", number(f64::from(i.score)));
            if let Some(m) = &i.mask {
                v["mask"] = match &m.kind {
                    Some(proto::mask::Kind::Rle(rle)) => {
                        let mut o = json!({});
                        put(&mut o, names, "size", "size", json!(rle.size));
                        put(&mut o, names, "counts_compressed", "countsCompressed", json!(rle.counts_compressed));
                        put(&mut o, names, "counts", "counts", json!(rle.counts));
                        json!({"rle": o})
                    }
                    Some(proto::mask::Kind::Polygons(p)) => {
                        let polys: Vec<Value> = p.polygons.iter().map(|p| json!({"xy": p.xy})).collect();
                        json!({"polygons": {"polygons": polys}})
                    }
                    Some(proto::mask::Kind::Bitmap(b)) => {
                        let mut o = json!({});
                        put(&mut o, names, "x", "x", json!(b.x));
                        put(&mut o, names, "y", "y", json!(b.y));
                        put(&mut o, names, "width", "width", json!(b.width));
                        put(&mut o, names, "height", "height", json!(b.height));
                        put(&mut o, names, "data", "data", json!(B64.encode(&b.data)));
                        json!({"bitmap": o})
                    }
                    None => json!({}),
                };
            }
            v
        })
        .collect();
    put(&mut body, names, "instances", "instances", Value::Array(instances));
    if let Some(o) = &r.options {
        let mut opts = json!({});
        put(&mut opts, names, "method", "method", method_name(o.method));
        put(&mut opts, names, "deadline_ms", "deadlineMs", json!(o.deadline_ms));
        put(&mut opts, names, "return_merged", "returnMerged", json!(o.return_merged));
        put(&mut opts, names, "return_kept", "returnKept", json!(o.return_kept));
        put(&mut opts, names, "pixel_stride", "pixelStride", json!(o.pixel_stride));
        put(&mut opts, names, "allow_degrade", "allowDegrade", json!(o.allow_degrade));
        if let Some(c) = o.min_confidence {
            // proto3 JSON spells a non-finite float as a string.
            let v = if c.is_finite() { json!(c) } else { json!(c.to_string()) };
            put(&mut opts, names, "min_confidence", "minConfidence", v);
        }
        if let Some(r) = o.edge_trim_px {
            put(&mut opts, names, "edge_trim_px", "edgeTrimPx", json!(r));
        }
        body["options"] = opts;
    }
    body
}

/// The canonical JSON of a request in lowerCamelCase.
pub fn request_to_json(r: &proto::DensifyRequest) -> Value {
    request_to_json_as(r, JsonNames::LowerCamel)
}

/// The proto response of a canonical JSON response (for `check_response`),
/// read with the generated mapping after checking the canonical spelling.
pub fn response_from_json(v: &Value) -> proto::DensifyResponse {
    assert!(v.get("frameId").is_some(), "lowerCamelCase keys: {}", &v.to_string()[..200.min(v.to_string().len())]);
    if let Some(t) = v["timings"]["totalUs"].as_str() {
        assert!(t.parse::<u64>().is_ok(), "uint64 as a string");
    } else {
        panic!("timings.totalUs missing or not a string");
    }
    serde_json::from_value(v.clone()).unwrap()
}

/// The JSON error body's field: the first `google.rpc.BadRequest` field
/// violation's (`""` without one).
pub fn json_error_field(v: &Value) -> String {
    v["error"]["details"]
        .as_array()
        .and_then(|d| d.iter().find(|x| x["@type"] == "type.googleapis.com/google.rpc.BadRequest"))
        .and_then(|b| b["fieldViolations"][0]["field"].as_str())
        .unwrap_or("")
        .to_string()
}

/// The JSON error body's `google.rpc.ErrorInfo` reason (`""` without one).
pub fn json_error_reason(v: &Value) -> String {
    v["error"]["details"]
        .as_array()
        .and_then(|d| d.iter().find(|x| x["@type"] == "type.googleapis.com/google.rpc.ErrorInfo"))
        .and_then(|b| b["reason"].as_str())
        .unwrap_or("")
        .to_string()
}

//! Every validation rule over every transport: gRPC unary (code, field in
//! the `wysiwyd-field` metadata and at the head of the message), gRPC
//! streaming (in-band `FrameError`), HTTP protobuf and HTTP JSON in both
//! spellings (400 and the error body's google.rpc.BadRequest field). Every
//! transport also carries the google.rpc details (BadRequest with the field,
//! ErrorInfo with a reason). These need no model: decoding refuses the frame
//! before the core sees it.

mod common;

use common::*;
use futures::StreamExt;
use prost::Message as _;
use tonic_types::StatusExt as _;
use wysiwyd_core::geometry::kitti::points_to_bytes;
use wysiwyd_proto as proto;
use wysiwyd_proto::densify_stream_response::Outcome;

struct Case {
    name: &'static str,
    request: proto::DensifyRequest,
    /// The field the proto transports name.
    field: &'static str,
    /// The JSON transport's spelling with lowerCamelCase keys, where it differs.
    camel_field: Option<&'static str>,
    /// ... and with proto field names, where it differs.
    proto_field: Option<&'static str>,
    /// Words the message must contain, so it tells the client what to fix.
    says: &'static str,
}

fn base() -> proto::DensifyRequest {
    synthetic_frame("bad").request
}

fn with(f: impl FnOnce(&mut proto::DensifyRequest)) -> proto::DensifyRequest {
    let mut r = base();
    f(&mut r);
    r
}

fn kitti_mut(r: &mut proto::DensifyRequest) -> &mut proto::KittiCalibration {
    match r.calibration.as_mut().and_then(|c| c.kind.as_mut()) {
        Some(proto::calibration::Kind::Kitti(k)) => k,
        _ => unreachable!(),
    }
}

fn rle_mut(r: &mut proto::DensifyRequest, i: usize) -> &mut proto::CocoRle {
    match r.instances[i].mask.as_mut().and_then(|m| m.kind.as_mut()) {
        Some(proto::mask::Kind::Rle(rle)) => rle,
        _ => unreachable!(),
    }
}

/// A full-width band of `rows` rows from row `y0`, as uncompressed COCO
/// counts (column-major: the runs alternate zeros and ones down each column).
fn band(y0: u32, rows: u32) -> proto::Mask {
    let mut counts = vec![y0];
    for x in 0..IMAGE_W {
        counts.push(rows);
        counts.push(if x + 1 == IMAGE_W { IMAGE_H - y0 - rows } else { IMAGE_H - rows });
    }
    proto::Mask {
        kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
            size: vec![IMAGE_H, IMAGE_W],
            counts_compressed: String::new(),
            counts,
        })),
    }
}

fn cases() -> Vec<Case> {
    let limits = wysiwyd_core::config::Limits::default();
    let case = |name, request, field, says| Case { name, request, field, camel_field: None, proto_field: None, says };
    let mut out = vec![
        case(
            "points not a multiple of 16",
            with(|r| r.points.truncate(r.points.len() - 5)),
            "points",
            "multiple of 16",
        ),
        case("zero points", with(|r| r.points.clear()), "points", "no points"),
        case(
            "NaN coordinate",
            with(|r| r.points[5 * 16 + 4..5 * 16 + 8].copy_from_slice(&f32::NAN.to_le_bytes())),
            "points[5]",
            "point 5",
        ),
        case(
            "infinite coordinate",
            with(|r| r.points[7 * 16 + 8..7 * 16 + 12].copy_from_slice(&f32::NEG_INFINITY.to_le_bytes())),
            "points[7]",
            "non-finite z",
        ),
        case(
            "too many points",
            with(|r| r.points = points_to_bytes(&vec![[10.0, 0.0, 0.0, 0.0]; limits.max_points + 1])),
            "points",
            "limits.max_points",
        ),
        case(
            "too many instances",
            with(|r| {
                r.instances = (0..limits.max_instances as u64 + 1)
                    .map(|id| proto::Instance {
                        id,
                        mask: Some(bitmap(10, 10, 2, 2, vec![1; 4])),
                        ..Default::default()
                    })
                    .collect()
            }),
            "instances",
            "limits.max_instances",
        ),
        case(
            "too many mask pixels",
            with(|r| r.instances[0].mask = Some(bitmap(0, 0, 1000, 201, vec![1; 201_000]))),
            "instances[0].mask",
            "limits.max_mask_pixels",
        ),
        case(
            "too many mask pixels in RLE counts",
            with(|r| {
                *rle_mut(r, 1) = proto::CocoRle {
                    size: vec![IMAGE_H, IMAGE_W],
                    counts_compressed: String::new(),
                    counts: vec![0, IMAGE_W * IMAGE_H],
                }
            }),
            "instances[1].mask",
            "limits.max_mask_pixels",
        ),
        case(
            "two pixels in a 4000x4000 box (a sparse RLE that would allocate 16 MB)",
            with(|r| {
                (r.image_width, r.image_height) = (4000, 4000);
                r.instances.truncate(1);
                r.instances[0].mask = Some(proto::Mask {
                    kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
                        size: vec![4000, 4000],
                        counts_compressed: String::new(),
                        counts: vec![0, 1, 4000 * 4000 - 2, 1],
                    })),
                });
            }),
            "instances[0].mask.rle.counts",
            "limits.max_mask_box_pixels",
        ),
        case("image width zero", with(|r| r.image_width = 0), "image_width", "got 0"),
        case("image height zero", with(|r| r.image_height = 0), "image_height", "got 0"),
        case(
            "image side above the limit",
            with(|r| r.image_width = limits.max_image_side + 1),
            "image_width",
            "limits.max_image_side",
        ),
        case("missing calibration", with(|r| r.calibration = None), "calibration", "missing"),
        case(
            "non-invertible calibration",
            with(|r| kitti_mut(r).p2 = vec![0.0; 12]),
            "calibration.kitti",
            "not invertible",
        ),
        case("non-finite calibration", with(|r| kitti_mut(r).p2[3] = f64::NAN), "calibration.kitti.p2[3]", ""),
        case(
            "calibration of the wrong length",
            with(|r| {
                kitti_mut(r).r0_rect.pop();
            }),
            "calibration.kitti.r0_rect",
            "expected 9",
        ),
        case(
            "mask outside the image",
            with(|r| r.instances[0].mask = Some(bitmap(IMAGE_W - 5, 0, 10, 2, vec![1; 20]))),
            "instances[0].mask.bitmap",
            "mask outside the image",
        ),
        case(
            "bitmap of the wrong length",
            with(|r| r.instances[0].mask = Some(bitmap(0, 0, 4, 4, vec![1; 15]))),
            "instances[0].mask.bitmap.data",
            "16 bytes",
        ),
        case(
            "RLE of the wrong size",
            with(|r| rle_mut(r, 0).size = vec![IMAGE_H + 1, IMAGE_W]),
            "instances[0].mask.rle.size",
            "wrong size",
        ),
        case(
            "malformed compressed RLE",
            with(|r| rle_mut(r, 0).counts_compressed = "}}}".into()),
            "instances[0].mask.rle.counts_compressed",
            "",
        ),
        case(
            "RLE counts that do not cover the image",
            with(|r| {
                rle_mut(r, 1).counts.push(1);
            }),
            "instances[1].mask.rle.counts",
            "runs sum to",
        ),
        case(
            "unknown method",
            with(|r| r.options = Some(proto::Options { method: 9, ..Default::default() })),
            "options.method",
            "unknown method",
        ),
        case(
            "min_confidence above 1",
            with(|r| r.options = Some(proto::Options { min_confidence: Some(1.5), ..Default::default() })),
            "options.min_confidence",
            "not in [0, 1]",
        ),
        case(
            "min_confidence NaN",
            with(|r| r.options = Some(proto::Options { min_confidence: Some(f32::NAN), ..Default::default() })),
            "options.min_confidence",
            "not in [0, 1]",
        ),
        case(
            "edge_trim_px above 16",
            with(|r| r.options = Some(proto::Options { edge_trim_px: Some(17), ..Default::default() })),
            "options.edge_trim_px",
            "over the maximum of 16",
        ),
        case(
            "duplicate instance id",
            with(|r| r.instances[1].id = r.instances[0].id),
            "instances[1].id",
            "duplicate instance id",
        ),
        case(
            "empty mask",
            with(|r| r.instances[1].mask = Some(bitmap(5, 5, 3, 3, vec![0; 9]))),
            "instances[1].mask",
            "empty mask",
        ),
        case("missing mask", with(|r| r.instances[0].mask = None), "instances[0].mask", "missing"),
        case(
            "polygon with two points",
            with(|r| {
                r.instances[0].mask = Some(proto::Mask {
                    kind: Some(proto::mask::Kind::Polygons(proto::Polygons {
                        polygons: vec![proto::Polygon { xy: vec![1.0, 1.0, 5.0, 5.0] }],
                    })),
                })
            }),
            "instances[0].mask.polygons[0].xy",
            "at least 3",
        ),
        case("non-finite score", with(|r| r.instances[0].score = f32::INFINITY), "instances[0].score", "finite"),
        // Hostile sizes within every per-field limit: refused on their
        // estimated work and response size, before anything is computed.
        case(
            "400,000 identical points under 64 masks",
            with(|r| {
                r.points = points_to_bytes(&vec![[10.0, 0.0, 0.0, 0.5]; limits.max_points]);
                r.instances = (0..64).map(|id| proto::Instance { id, ..r.instances[0].clone() }).collect();
            }),
            "instances",
            "limits.max_work",
        ),
        case(
            "64 full-width masks at pixel_stride 1 with the merged cloud",
            with(|r| {
                r.instances = (0..64)
                    .map(|id| proto::Instance { id, mask: Some(band(100, 160)), ..r.instances[0].clone() })
                    .collect();
                let o = r.options.get_or_insert_with(Default::default);
                (o.pixel_stride, o.return_merged) = (1, true);
            }),
            "options.return_merged",
            "limits.max_response_bytes",
        ),
    ];
    for c in &mut out {
        c.camel_field = match c.name {
            "image width zero" | "image side above the limit" => Some("imageWidth"),
            "image height zero" => Some("imageHeight"),
            "calibration of the wrong length" => Some("calibration.kitti.r0Rect"),
            "malformed compressed RLE" => Some("instances[0].mask.rle.countsCompressed"),
            "polygon with two points" => Some("instances[0].mask.polygons.polygons[0].xy"),
            "64 full-width masks at pixel_stride 1 with the merged cloud" => Some("options.returnMerged"),
            "min_confidence above 1" | "min_confidence NaN" => Some("options.minConfidence"),
            "edge_trim_px above 16" => Some("options.edgeTrimPx"),
            _ => None,
        };
        // JSON spells out the Polygons wrapper that decode's path leaves implicit.
        c.proto_field = (c.name == "polygon with two points").then_some("instances[0].mask.polygons.polygons[0].xy");
    }
    out
}

#[tokio::test]
async fn every_bad_input_is_refused_the_same_way_everywhere() {
    let (_core, servers) = start_servers().await;
    let mut grpc = grpc_client(&servers).await;
    let http = reqwest::Client::new();
    let url = http_url(&servers, "/v1/densify");
    let mut failures = Vec::new();
    let cases = cases();
    for c in &cases {
        // gRPC unary.
        match grpc.densify(c.request.clone()).await {
            Ok(_) => failures.push(format!("{}: gRPC accepted it", c.name)),
            Err(s) => {
                let field = s.metadata().get("wysiwyd-field").and_then(|v| v.to_str().ok()).unwrap_or("");
                if s.code() != tonic::Code::InvalidArgument || field != c.field {
                    failures.push(format!(
                        "{}: gRPC {:?} field {field:?}, want {:?}: {}",
                        c.name,
                        s.code(),
                        c.field,
                        s.message()
                    ));
                }
                let details = s.get_error_details();
                let violation = details.bad_request().and_then(|b| b.field_violations.first());
                let reason = details.error_info().map_or("", |i| i.reason.as_str());
                if violation.map(|v| v.field.as_str()) != Some(c.field) || reason.is_empty() {
                    failures.push(format!(
                        "{}: gRPC details {details:?}, want BadRequest {:?} and a reason",
                        c.name, c.field
                    ));
                }
                if !s.message().starts_with(&format!("{}: ", c.field)) || !s.message().contains(c.says) {
                    failures.push(format!(
                        "{}: gRPC message {:?} should start with the field and say {:?}",
                        c.name,
                        s.message(),
                        c.says
                    ));
                }
            }
        }
        // HTTP protobuf.
        let resp = http
            .post(&url)
            .header("content-type", "application/x-protobuf")
            .body(c.request.encode_to_vec())
            .send()
            .await
            .unwrap();
        let status = resp.status();
        let v: serde_json::Value = resp.json().await.unwrap();
        if !is_http_invalid(status.as_u16(), &v, c.field) {
            failures.push(format!("{}: HTTP protobuf {status} {v}, want 400 field {:?}", c.name, c.field));
        }
        // HTTP JSON, in both spellings.
        for (names, want) in [
            (JsonNames::LowerCamel, c.camel_field.unwrap_or(c.field)),
            (JsonNames::Proto, c.proto_field.unwrap_or(c.field)),
        ] {
            let resp = http
                .post(&url)
                .header("content-type", "application/json")
                .body(serde_json::to_vec(&request_to_json_as(&c.request, names)).unwrap())
                .send()
                .await
                .unwrap();
            let status = resp.status();
            let v: serde_json::Value = resp.json().await.unwrap();
            if !is_http_invalid(status.as_u16(), &v, want) {
                failures.push(format!("{}: HTTP JSON ({names:?}) {status} {v}, want 400 field {want:?}", c.name));
            }
        }
    }
    assert!(failures.is_empty(), "{} of {} cases failed:\n{}", failures.len(), cases.len(), failures.join("\n"));
}

#[tokio::test]
async fn every_bad_input_is_an_in_band_error_in_a_stream() {
    let (_core, servers) = start_servers().await;
    let mut grpc = grpc_client(&servers).await;
    let cases = cases();
    let frames: Vec<proto::DensifyRequest> = cases
        .iter()
        .enumerate()
        .map(|(i, c)| proto::DensifyRequest { frame_id: format!("case-{i}"), ..c.request.clone() })
        .collect();
    let mut out = grpc.densify_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    let mut n = 0;
    while let Some(r) = out.next().await {
        let r = r.unwrap();
        let c = &cases[n];
        assert_eq!(r.frame_id, format!("case-{n}"));
        match r.outcome {
            Some(Outcome::Error(e)) => {
                assert_eq!(
                    (e.code.as_str(), e.field.as_str()),
                    ("INVALID_ARGUMENT", c.field),
                    "{}: {}",
                    c.name,
                    e.message
                );
                // The same google.rpc.Status a unary call carries.
                let st = tonic_types::pb::Status::decode(e.status_details.as_slice()).unwrap();
                assert_eq!(st.code, tonic::Code::InvalidArgument as i32, "{}", c.name);
                assert_eq!(st.message, format!("{}: {}", e.field, e.message));
                let any = |t: &str| st.details.iter().find(|a| a.type_url.ends_with(t)).map(|a| a.value.clone());
                let br = tonic_types::pb::BadRequest::decode(any("google.rpc.BadRequest").unwrap().as_slice()).unwrap();
                assert_eq!(br.field_violations[0].field, c.field, "{}", c.name);
                let info = tonic_types::pb::ErrorInfo::decode(any("google.rpc.ErrorInfo").unwrap().as_slice()).unwrap();
                assert!(!info.reason.is_empty() && info.domain == "wysiwyd", "{}", c.name);
            }
            other => panic!("{}: {other:?}", c.name),
        }
        n += 1;
    }
    assert_eq!(n, cases.len(), "the stream carried on past every bad frame");
}

/// 400, status INVALID_ARGUMENT, the field in BadRequest and a reason in ErrorInfo.
fn is_http_invalid(status: u16, v: &serde_json::Value, field: &str) -> bool {
    status == 400
        && v["error"]["code"] == 400
        && v["error"]["status"] == "INVALID_ARGUMENT"
        && json_error_field(v) == field
        && !json_error_reason(v).is_empty()
}

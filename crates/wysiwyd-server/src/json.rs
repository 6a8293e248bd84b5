//! The HTTP-JSON mirror of `DensifyRequest` / `DensifyResponse`.
//!
//! JSON is converted into the proto message and then takes the shared
//! decode path, so JSON and protobuf clients meet exactly the same rules.
//! Only what JSON alone can get wrong is checked here: unknown fields
//! (refused with their path, so a typo is never silently ignored), base64,
//! a oneof given twice, and the RLE `counts` form.
//!
//! Shape (field names as in the proto):
//! ```json
//! {"frame_id": "000008",
//!  "points": "<base64 of packed little-endian float32 N x 4>",
//!  "calibration": {"kitti": {"p2": [12], "r0_rect": [9], "tr_velo_to_cam": [12]}}
//!              | {"generic": {"k": [9], "lidar_to_camera": [16]}},
//!  "image_width": 1242, "image_height": 375,
//!  "instances": [{"id": 0, "class_name": "Car", "score": 0.9,
//!                 "mask": {"rle": {"size": [h, w], "counts": "pycocotools string" | [runs]}}
//!                       | {"polygons": [[x0, y0, x1, y1, ...]]}
//!                       | {"bitmap": {"x": 0, "y": 0, "width": 2, "height": 2, "data_b64": "..."}}}],
//!  "options": {"method": "wysiwyd" | "nearest" | "ipbasic", "deadline_ms": 0,
//!              "return_merged": false, "return_kept": false, "pixel_stride": 0, "allow_degrade": false}}
//! ```

use crate::proto;
use crate::proto_map::{method_from_proto, method_to_proto, timings_from_proto};
use base64::engine::general_purpose::STANDARD as B64;
use base64::Engine as _;
use serde::{Deserialize, Serialize};
use wysiwyd_core::error::{Error, Result};
use wysiwyd_core::frame::Method;
use wysiwyd_core::frame::StageTimings;

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct JsonRequest {
    #[serde(default)]
    frame_id: String,
    #[serde(default)]
    points: String,
    #[serde(default)]
    calibration: Option<JsonCalibration>,
    #[serde(default)]
    image_width: u32,
    #[serde(default)]
    image_height: u32,
    #[serde(default)]
    instances: Vec<JsonInstance>,
    #[serde(default)]
    options: Option<JsonOptions>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonCalibration {
    #[serde(default)]
    kitti: Option<JsonKitti>,
    #[serde(default)]
    generic: Option<JsonGeneric>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonKitti {
    #[serde(default)]
    p2: Vec<f64>,
    #[serde(default)]
    r0_rect: Vec<f64>,
    #[serde(default)]
    tr_velo_to_cam: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonGeneric {
    #[serde(default)]
    k: Vec<f64>,
    #[serde(default)]
    lidar_to_camera: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonInstance {
    #[serde(default)]
    id: u64,
    #[serde(default)]
    class_name: String,
    #[serde(default)]
    score: f32,
    #[serde(default)]
    mask: Option<JsonMask>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonMask {
    #[serde(default)]
    rle: Option<JsonRle>,
    #[serde(default)]
    polygons: Option<Vec<Vec<f32>>>,
    #[serde(default)]
    bitmap: Option<JsonBitmap>,
}

/// Exactly a COCO RLE object; `counts` is checked by hand so a bad entry
/// gets its index and a plain message.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonRle {
    #[serde(default)]
    size: Vec<u32>,
    #[serde(default)]
    counts: serde_json::Value,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonBitmap {
    #[serde(default)]
    x: u32,
    #[serde(default)]
    y: u32,
    #[serde(default)]
    width: u32,
    #[serde(default)]
    height: u32,
    #[serde(default)]
    data_b64: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonOptions {
    #[serde(default)]
    method: Option<String>,
    #[serde(default)]
    deadline_ms: u32,
    #[serde(default)]
    return_merged: bool,
    #[serde(default)]
    return_kept: bool,
    #[serde(default)]
    pixel_stride: u32,
    #[serde(default)]
    allow_degrade: bool,
}

/// The JSON spelling of a method (lowercase, `frame::Method::name`).
pub fn method_name(m: i32) -> &'static str {
    match proto::Method::try_from(m) {
        Ok(proto::Method::Unspecified) | Err(_) => "unspecified",
        Ok(_) => method_from_proto(m).map_or("unspecified", Method::name),
    }
}

fn method_from_name(s: &str) -> Result<proto::Method> {
    Method::parse(s).map(method_to_proto).ok_or_else(|| {
        Error::invalid("options.method", format!("unknown method {s:?}; expected {} (lowercase)", Method::choices()))
    })
}

fn base64(field: &str, s: &str) -> Result<Vec<u8>> {
    B64.decode(s.as_bytes())
        .map_err(|e| Error::invalid(field, format!("not valid base64 (standard alphabet, with padding): {e}")))
}

/// Parses a JSON body into the proto request. Parse errors carry the JSON
/// path of the offending value (`instances[0].mask.rle.sizes` for an unknown
/// key).
pub fn request_from_json(body: &[u8]) -> Result<proto::DensifyRequest> {
    let de = &mut serde_json::Deserializer::from_slice(body);
    let req: JsonRequest = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        // serde_path_to_error writes the root as "." (or "?" when the
        // input ends before any value).
        let field = if path == "." || path == "?" { String::new() } else { path };
        Error::invalid(field, format!("invalid JSON body: {}", e.inner()))
    })?;
    convert_request(req)
}

fn convert_request(r: JsonRequest) -> Result<proto::DensifyRequest> {
    let calibration = r.calibration.map(convert_calibration).transpose()?;
    let instances = r
        .instances
        .into_iter()
        .enumerate()
        .map(|(i, inst)| convert_instance(inst).map_err(|e| e.at(format!("instances[{i}]"))))
        .collect::<Result<Vec<_>>>()?;
    let options = match r.options {
        None => None,
        Some(o) => Some(proto::Options {
            method: match o.method.as_deref() {
                None => proto::Method::Unspecified as i32,
                Some(s) => method_from_name(s)? as i32,
            },
            deadline_ms: o.deadline_ms,
            return_merged: o.return_merged,
            return_kept: o.return_kept,
            pixel_stride: o.pixel_stride,
            allow_degrade: o.allow_degrade,
        }),
    };
    Ok(proto::DensifyRequest {
        frame_id: r.frame_id,
        points: base64("points", &r.points)?,
        calibration,
        image_width: r.image_width,
        image_height: r.image_height,
        instances,
        options,
    })
}

fn convert_calibration(c: JsonCalibration) -> Result<proto::Calibration> {
    use proto::calibration::Kind;
    let kind = match (c.kitti, c.generic) {
        (Some(_), Some(_)) => return Err(Error::invalid("calibration", "give either kitti or generic, not both")),
        (Some(k), None) => Some(Kind::Kitti(proto::KittiCalibration {
            p2: k.p2,
            r0_rect: k.r0_rect,
            tr_velo_to_cam: k.tr_velo_to_cam,
        })),
        (None, Some(g)) => {
            Some(Kind::Generic(proto::GenericCalibration { k: g.k, lidar_to_camera: g.lidar_to_camera }))
        }
        (None, None) => None,
    };
    Ok(proto::Calibration { kind })
}

fn convert_instance(i: JsonInstance) -> Result<proto::Instance> {
    let mask = i.mask.map(|m| convert_mask(m).map_err(|e| e.at("mask"))).transpose()?;
    Ok(proto::Instance { id: i.id, class_name: i.class_name, score: i.score, mask })
}

fn convert_mask(m: JsonMask) -> Result<proto::Mask> {
    use proto::mask::Kind;
    let kind = match (m.rle, m.polygons, m.bitmap) {
        (Some(rle), None, None) => Some(Kind::Rle(convert_rle(rle).map_err(|e| e.at("rle"))?)),
        (None, Some(polys), None) => Some(Kind::Polygons(proto::Polygons {
            polygons: polys.into_iter().map(|xy| proto::Polygon { xy }).collect(),
        })),
        (None, None, Some(b)) => Some(Kind::Bitmap(proto::BitmapCrop {
            x: b.x,
            y: b.y,
            width: b.width,
            height: b.height,
            data: base64("bitmap.data_b64", &b.data_b64)?,
        })),
        (None, None, None) => None,
        _ => return Err(Error::invalid("", "give exactly one of rle, polygons or bitmap")),
    };
    Ok(proto::Mask { kind })
}

fn convert_rle(r: JsonRle) -> Result<proto::CocoRle> {
    let (counts_compressed, counts) = match r.counts {
        serde_json::Value::String(s) => (s, Vec::new()),
        serde_json::Value::Array(values) => {
            let runs = values
                .iter()
                .enumerate()
                .map(|(j, v)| {
                    v.as_u64().and_then(|n| u32::try_from(n).ok()).ok_or_else(|| {
                        Error::invalid(format!("counts[{j}]"), format!("{v} is not a run length (0 to 4294967295)"))
                    })
                })
                .collect::<Result<Vec<u32>>>()?;
            (String::new(), runs)
        }
        serde_json::Value::Null => (String::new(), Vec::new()),
        other => {
            return Err(Error::invalid(
                "counts",
                format!("expected the pycocotools string or an array of run lengths, got {other}"),
            ))
        }
    };
    Ok(proto::CocoRle { size: r.size, counts_compressed, counts })
}

/// Rewrites the proto field names of an error path into their JSON
/// spelling, so JSON clients are told about the keys they actually sent:
/// `rle.counts_compressed` is `rle.counts`, `bitmap.data` is
/// `bitmap.data_b64`, and a polygon is the array itself (`polygons[0]`, not
/// `polygons[0].xy`).
pub fn error_in_json_terms(mut err: Error) -> Error {
    let mut f = err.field.replace(".rle.counts_compressed", ".rle.counts");
    if f.ends_with(".bitmap.data") {
        f.push_str("_b64");
    }
    if f.contains(".polygons[") {
        f = f.replace("].xy", "]");
    }
    err.field = f;
    err
}

#[derive(Serialize)]
struct JsonResponse<'a> {
    frame_id: &'a str,
    instances: Vec<JsonInstanceResult<'a>>,
    /// Base64 of packed float32 N x 5; empty unless `return_merged`.
    merged_points: String,
    merged_count: usize,
    timings: Option<StageTimings>,
    contract: &'a str,
}

#[derive(Serialize)]
struct JsonInstanceResult<'a> {
    id: u64,
    class_name: &'a str,
    method: &'static str,
    fallback_reason: &'a str,
    virtual_points: String,
    virtual_count: u32,
    kept_points: String,
    kept_count: u32,
    frustum_count: u32,
}

/// The JSON mirror of a response: point arrays as base64 of the same
/// packed bytes, the method as its lowercase name.
pub fn response_to_json(r: &proto::DensifyResponse) -> Result<Vec<u8>> {
    let body = JsonResponse {
        frame_id: &r.frame_id,
        instances: r
            .instances
            .iter()
            .map(|i| JsonInstanceResult {
                id: i.id,
                class_name: &i.class_name,
                method: method_name(i.method),
                fallback_reason: &i.fallback_reason,
                virtual_points: B64.encode(&i.virtual_points),
                virtual_count: i.virtual_count,
                kept_points: B64.encode(&i.kept_points),
                kept_count: i.kept_count,
                frustum_count: i.frustum_count,
            })
            .collect(),
        merged_points: B64.encode(&r.merged_points),
        merged_count: r.merged_points.len() / 20,
        timings: r.timings.map(timings_from_proto),
        contract: &r.contract,
    };
    serde_json::to_vec(&body).map_err(|e| Error::internal(format!("encoding the JSON response: {e}")))
}

/// The JSON body of a request, as [`request_from_json`] reads it back (for
/// clients: `wysiwyd-bench --body json`). Non-finite calibration numbers
/// become `null`, which the server refuses at the same path.
pub fn request_to_json(r: &proto::DensifyRequest) -> Vec<u8> {
    use serde_json::{json, Value};
    let calibration = r.calibration.as_ref().and_then(|c| c.kind.as_ref()).map(|k| match k {
        proto::calibration::Kind::Kitti(k) => {
            json!({"kitti": {"p2": k.p2, "r0_rect": k.r0_rect, "tr_velo_to_cam": k.tr_velo_to_cam}})
        }
        proto::calibration::Kind::Generic(g) => json!({"generic": {"k": g.k, "lidar_to_camera": g.lidar_to_camera}}),
    });
    let instances: Vec<Value> = r
        .instances
        .iter()
        .map(|i| {
            let mask = i.mask.as_ref().and_then(|m| m.kind.as_ref()).map(|k| match k {
                proto::mask::Kind::Rle(rle) if rle.counts_compressed.is_empty() => {
                    json!({"rle": {"size": rle.size, "counts": rle.counts}})
                }
                proto::mask::Kind::Rle(rle) => json!({"rle": {"size": rle.size, "counts": rle.counts_compressed}}),
                proto::mask::Kind::Polygons(p) => {
                    json!({"polygons": p.polygons.iter().map(|p| p.xy.clone()).collect::<Vec<_>>()})
                }
                proto::mask::Kind::Bitmap(b) => json!({"bitmap": {
                    "x": b.x, "y": b.y, "width": b.width, "height": b.height, "data_b64": B64.encode(&b.data)}}),
            });
            let mut v = json!({"id": i.id, "class_name": i.class_name, "score": i.score});
            if let Some(m) = mask {
                v["mask"] = m;
            }
            v
        })
        .collect();
    let mut body = json!({
        "frame_id": r.frame_id,
        "points": B64.encode(&r.points),
        "image_width": r.image_width,
        "image_height": r.image_height,
        "instances": instances,
    });
    if let Some(c) = calibration {
        body["calibration"] = c;
    }
    if let Some(o) = &r.options {
        let mut opts = json!({"deadline_ms": o.deadline_ms, "return_merged": o.return_merged, "return_kept": o.return_kept, "pixel_stride": o.pixel_stride, "allow_degrade": o.allow_degrade});
        if o.method != proto::Method::Unspecified as i32 {
            opts["method"] = json!(method_name(o.method));
        }
        body["options"] = opts;
    }
    body.to_string().into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<proto::DensifyRequest> {
        request_from_json(s.as_bytes())
    }

    #[test]
    fn converts_every_mask_form() {
        let pts = B64.encode([0u8; 16]);
        let body = format!(
            r#"{{"frame_id": "a", "points": "{pts}", "image_width": 4, "image_height": 3,
                "calibration": {{"generic": {{"k": [1,0,0,0,1,0,0,0,1], "lidar_to_camera": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]}}}},
                "instances": [
                  {{"id": 1, "mask": {{"rle": {{"size": [3, 4], "counts": "03"}}}}}},
                  {{"id": 2, "mask": {{"rle": {{"size": [3, 4], "counts": [1, 2, 9]}}}}}},
                  {{"id": 3, "mask": {{"polygons": [[0, 0, 2, 0, 2, 2]]}}}},
                  {{"id": 4, "class_name": "Car", "score": 0.5,
                    "mask": {{"bitmap": {{"x": 1, "y": 1, "width": 1, "height": 1, "data_b64": "AQ=="}}}}}}],
                "options": {{"method": "ipbasic", "deadline_ms": 20, "return_kept": true}}}}"#
        );
        let r = parse(&body).unwrap();
        assert_eq!(r.points.len(), 16);
        assert_eq!(r.instances.len(), 4);
        let kinds: Vec<_> = r.instances.iter().map(|i| i.mask.clone().and_then(|m| m.kind)).collect();
        assert!(
            matches!(&kinds[0], Some(proto::mask::Kind::Rle(c)) if c.counts_compressed == "03" && c.counts.is_empty())
        );
        assert!(matches!(&kinds[1], Some(proto::mask::Kind::Rle(c)) if c.counts == vec![1, 2, 9]));
        assert!(matches!(&kinds[2], Some(proto::mask::Kind::Polygons(p)) if p.polygons[0].xy.len() == 6));
        assert!(matches!(&kinds[3], Some(proto::mask::Kind::Bitmap(b)) if b.data == vec![1]));
        let o = r.options.unwrap();
        assert_eq!((o.method, o.deadline_ms, o.return_kept), (proto::Method::Ipbasic as i32, 20, true));
    }

    #[test]
    fn unknown_fields_are_refused_with_their_path() {
        let e = parse(r#"{"frame_id": "a", "pionts": ""}"#).unwrap_err();
        assert_eq!(e.field, "pionts");
        assert!(e.message.contains("unknown field `pionts`"), "{}", e.message);
        let e = parse(r#"{"instances": [{"id": 1}, {"id": 2, "mask": {"rle": {"sizes": [1, 1]}}}]}"#).unwrap_err();
        assert_eq!(e.field, "instances[1].mask.rle.sizes");
        let e = parse(r#"{"image_width": -3}"#).unwrap_err();
        assert_eq!(e.field, "image_width");
        let e = parse("{").unwrap_err();
        assert_eq!(e.field, "");
    }

    #[test]
    fn json_only_mistakes() {
        assert_eq!(parse(r#"{"points": "not base64!"}"#).unwrap_err().field, "points");
        assert_eq!(parse(r#"{"options": {"method": "Nearest"}}"#).unwrap_err().field, "options.method");
        let e = parse(r#"{"instances": [{"mask": {"rle": {"size": [1, 1], "counts": [1, -2]}}}]}"#).unwrap_err();
        assert_eq!(e.field, "instances[0].mask.rle.counts[1]");
        let e = parse(r#"{"instances": [{"mask": {"rle": {"size": [1, 1], "counts": 4}}}]}"#).unwrap_err();
        assert_eq!(e.field, "instances[0].mask.rle.counts");
        let e = parse(r#"{"instances": [{"mask": {"polygons": [[1,1,2,2,3,1]], "rle": {}}}]}"#).unwrap_err();
        assert_eq!(e.field, "instances[0].mask");
        let e = parse(r#"{"calibration": {"kitti": {}, "generic": {}}}"#).unwrap_err();
        assert_eq!(e.field, "calibration");
        let e = parse(r#"{"instances": [{"mask": {"bitmap": {"data_b64": "%%"}}}]}"#).unwrap_err();
        assert_eq!(e.field, "instances[0].mask.bitmap.data_b64");
    }

    #[test]
    fn error_paths_in_json_terms() {
        let f = |p: &str| error_in_json_terms(Error::invalid(p, "x")).field;
        assert_eq!(f("instances[0].mask.rle.counts_compressed"), "instances[0].mask.rle.counts");
        assert_eq!(f("instances[1].mask.bitmap.data"), "instances[1].mask.bitmap.data_b64");
        assert_eq!(f("instances[1].mask.bitmap.data_b64"), "instances[1].mask.bitmap.data_b64");
        assert_eq!(f("instances[2].mask.polygons[1].xy[3]"), "instances[2].mask.polygons[1][3]");
        assert_eq!(f("instances[2].mask.polygons[1].xy"), "instances[2].mask.polygons[1]");
        assert_eq!(f("points[3]"), "points[3]");
    }

    #[test]
    fn request_to_json_reads_back_the_same_request() {
        let r = proto::DensifyRequest {
            frame_id: "f".into(),
            points: vec![7; 32],
            calibration: Some(proto::Calibration {
                kind: Some(proto::calibration::Kind::Generic(proto::GenericCalibration {
                    k: vec![1.0, 0.0, 2.0, 0.0, 1.0, 3.0, 0.0, 0.0, 1.0],
                    lidar_to_camera: (0..16).map(f64::from).collect(),
                })),
            }),
            image_width: 4,
            image_height: 3,
            instances: vec![
                proto::Instance {
                    id: 1,
                    class_name: "Car".into(),
                    score: 0.5,
                    mask: Some(proto::Mask {
                        kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
                            size: vec![3, 4],
                            counts_compressed: "03".into(),
                            counts: vec![],
                        })),
                    }),
                },
                proto::Instance {
                    id: 2,
                    mask: Some(proto::Mask {
                        kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
                            size: vec![3, 4],
                            counts_compressed: String::new(),
                            counts: vec![1, 2, 9],
                        })),
                    }),
                    ..Default::default()
                },
                proto::Instance {
                    id: 3,
                    mask: Some(proto::Mask {
                        kind: Some(proto::mask::Kind::Polygons(proto::Polygons {
                            polygons: vec![proto::Polygon { xy: vec![0.0, 0.0, 2.0, 0.0, 2.0, 2.0] }],
                        })),
                    }),
                    ..Default::default()
                },
                proto::Instance {
                    id: 4,
                    mask: Some(proto::Mask {
                        kind: Some(proto::mask::Kind::Bitmap(proto::BitmapCrop {
                            x: 1,
                            y: 1,
                            width: 1,
                            height: 1,
                            data: vec![1],
                        })),
                    }),
                    ..Default::default()
                },
            ],
            options: Some(proto::Options {
                method: proto::Method::Ipbasic as i32,
                deadline_ms: 20,
                return_merged: true,
                return_kept: false,
                pixel_stride: 2,
                allow_degrade: true,
            }),
        };
        assert_eq!(request_from_json(&request_to_json(&r)).unwrap(), r);
    }

    #[test]
    fn response_mirrors_the_proto() {
        let r = proto::DensifyResponse {
            frame_id: "x".into(),
            instances: vec![proto::InstanceResult {
                id: 5,
                method: proto::Method::Nearest as i32,
                virtual_points: vec![0; 32],
                virtual_count: 2,
                ..Default::default()
            }],
            merged_points: vec![0; 40],
            timings: Some(proto::StageTimings { total_us: 99, ..Default::default() }),
            contract: "wysiwyd-v1".into(),
        };
        let v: serde_json::Value = serde_json::from_slice(&response_to_json(&r).unwrap()).unwrap();
        assert_eq!(v["frame_id"], "x");
        assert_eq!(v["instances"][0]["method"], "nearest");
        assert_eq!(v["instances"][0]["virtual_count"], 2);
        assert_eq!(B64.decode(v["instances"][0]["virtual_points"].as_str().unwrap()).unwrap().len(), 32);
        assert_eq!(v["merged_count"], 2);
        assert_eq!(v["timings"]["total_us"], 99);
        assert_eq!(v["contract"], "wysiwyd-v1");
    }
}

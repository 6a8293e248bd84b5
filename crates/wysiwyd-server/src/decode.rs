//! `proto::DensifyRequest` -> core [`Frame`]: the one validation path of
//! every transport (gRPC, HTTP-protobuf, and HTTP-JSON after its
//! conversion to the proto message).
//!
//! Each rejection is an INVALID_ARGUMENT naming the dotted path of the
//! offending field as it appears in the request (`instances[2].mask.rle.counts`)
//! and saying what to change. Cheap checks (sizes, counts, limits) run
//! before anything is allocated in proportion to the input, so an oversized
//! request is refused before it costs memory.

use crate::proto;
use crate::proto_map::{method_from_proto, method_to_proto};
use std::collections::HashMap;
use std::time::{Duration, Instant};
use wysiwyd_core::config::{Limits, MAX_EDGE_TRIM_PX};
use wysiwyd_core::error::{Error, Result};
use wysiwyd_core::frame::{Frame, Instance, Method, Options, Point};
use wysiwyd_core::geometry::{kitti, Calibration};
use wysiwyd_core::masks::{self, Mask, RleCounts};
use wysiwyd_core::pipeline::budget;

/// Bytes per packed lidar point: four little-endian float32.
pub const POINT_BYTES: usize = 16;

/// Validates `req` against `limits` and builds the core's frame; the
/// response is estimated for lattices of at most `lattice_cap` vertices
/// (the server's `Caps::mdc_vertices`). `received` anchors the request's
/// deadline (`options.deadline_ms`).
pub fn decode_request(
    req: proto::DensifyRequest,
    limits: &Limits,
    lattice_cap: usize,
    received: Instant,
) -> Result<Frame> {
    let proto::DensifyRequest { frame_id, points, calibration, image_width, image_height, instances, options } = req;
    check_image_side("image_width", image_width, limits)?;
    check_image_side("image_height", image_height, limits)?;
    let calib = decode_calibration(calibration)?;
    let options = decode_options(options, received, limits)?;
    // Work budget on the counts alone, before the points and masks are decoded.
    budget::check_work(points.len() / POINT_BYTES, instances.len(), limits.max_work)?;
    let points = decode_points(&points, limits)?;
    let instances = decode_instances(instances, image_width, image_height, limits)?;
    let frame = Frame { frame_id, points, calib, image_width, image_height, instances, options };
    budget::check_request(&frame, limits.max_response_bytes, lattice_cap)?;
    Ok(frame)
}

fn check_image_side(field: &str, side: u32, limits: &Limits) -> Result<()> {
    if side == 0 {
        return Err(Error::invalid(field, "must be the camera image's size in pixels, got 0"));
    }
    if side > limits.max_image_side {
        return Err(Error::invalid(
            field,
            format!("{side} px is above the limit of {} px (limits.max_image_side)", limits.max_image_side),
        ));
    }
    Ok(())
}

/// Packed little-endian `x, y, z, intensity` float32 to points; every value
/// must be finite (a NaN would poison projection, KDE and the models alike).
pub fn decode_points(bytes: &[u8], limits: &Limits) -> Result<Vec<Point>> {
    if !bytes.len().is_multiple_of(POINT_BYTES) {
        return Err(Error::invalid(
            "points",
            format!(
                "{} bytes is not a multiple of {POINT_BYTES}: points are packed little-endian float32 \
                 x, y, z, intensity (a KITTI velodyne .bin)",
                bytes.len()
            ),
        ));
    }
    let n = bytes.len() / POINT_BYTES;
    if n == 0 {
        return Err(Error::invalid("points", "no points: a frame needs at least one lidar point"));
    }
    if n > limits.max_points {
        return Err(Error::invalid(
            "points",
            format!("{n} points is above the limit of {} (limits.max_points)", limits.max_points),
        ));
    }
    let points = kitti::points_from_bytes(bytes)
        .ok_or_else(|| Error::internal("points length checked above but the decoder refused it"))?;
    for (i, p) in points.iter().enumerate() {
        if let Some(c) = p.iter().position(|v| !v.is_finite()) {
            let name = ["x", "y", "z", "intensity"].get(c).copied().unwrap_or("value");
            let value = p.get(c).copied().unwrap_or(f32::NAN);
            return Err(Error::invalid(
                format!("points[{i}]"),
                format!("point {i} has a non-finite {name} ({value}); every value must be a finite number"),
            ));
        }
    }
    Ok(points)
}

/// KITTI or generic calibration; the matrices' own checks (length,
/// finiteness, invertibility) live in [`Calibration`] and name their field.
pub fn decode_calibration(calibration: Option<proto::Calibration>) -> Result<Calibration> {
    use proto::calibration::Kind;
    match calibration.and_then(|c| c.kind) {
        Some(Kind::Kitti(k)) => Calibration::kitti(&k.p2, &k.r0_rect, &k.tr_velo_to_cam),
        Some(Kind::Generic(g)) => Calibration::generic(&g.k, &g.lidar_to_camera),
        None => Err(Error::invalid(
            "calibration",
            "missing: give calibration.kitti (p2, r0_rect, tr_velo_to_cam) or calibration.generic (k, lidar_to_camera)",
        )),
    }
}

/// `0 (unspecified = wysiwyd), 1 (wysiwyd), 2 (nearest) or 3 (ipbasic)`.
fn method_numbers() -> String {
    let mut all = vec![format!("0 (unspecified = {})", Method::default().name())];
    all.extend(Method::ALL.iter().map(|&m| format!("{} ({})", method_to_proto(m) as i32, m.name())));
    let last = all.pop().unwrap_or_default();
    format!("{} or {last}", all.join(", "))
}

/// Method, deadline (relative to `received`; `limits.default_deadline` when
/// the request sets none) and the optional outputs.
pub fn decode_options(options: Option<proto::Options>, received: Instant, limits: &Limits) -> Result<Options> {
    let o = options.unwrap_or_default();
    let method = match method_from_proto(o.method) {
        Some(m) => m,
        None => {
            return Err(Error::invalid(
                "options.method",
                format!("unknown method {}; expected {}", o.method, method_numbers()),
            ))
        }
    };
    let min_confidence = match o.min_confidence {
        Some(c) if !(0.0..=1.0).contains(&c) => {
            return Err(Error::invalid("options.min_confidence", format!("{c} is not in [0, 1]")))
        }
        c => c,
    };
    let edge_trim_px = match o.edge_trim_px {
        Some(r) if r > MAX_EDGE_TRIM_PX => {
            return Err(Error::invalid(
                "options.edge_trim_px",
                format!("{r} is over the maximum of {MAX_EDGE_TRIM_PX}"),
            ))
        }
        r => r,
    };
    let after = (o.deadline_ms > 0).then(|| Duration::from_millis(u64::from(o.deadline_ms)));
    let deadline = after.or(limits.default_deadline).map(|d| received + d);
    Ok(Options {
        method,
        deadline,
        return_merged: o.return_merged,
        return_kept: o.return_kept,
        pixel_stride: o.pixel_stride,
        allow_degrade: o.allow_degrade,
        min_confidence,
        edge_trim_px,
    })
}

fn decode_instances(
    instances: Vec<proto::Instance>,
    image_w: u32,
    image_h: u32,
    limits: &Limits,
) -> Result<Vec<Instance>> {
    if instances.len() > limits.max_instances {
        return Err(Error::invalid(
            "instances",
            format!(
                "{} instances is above the limit of {} (limits.max_instances)",
                instances.len(),
                limits.max_instances
            ),
        ));
    }
    let mut seen: HashMap<u64, usize> = HashMap::with_capacity(instances.len());
    let mut out = Vec::with_capacity(instances.len());
    for (i, inst) in instances.into_iter().enumerate() {
        let path = format!("instances[{i}]");
        if let Some(first) = seen.insert(inst.id, i) {
            return Err(Error::invalid(
                format!("{path}.id"),
                format!(
                    "duplicate instance id {} (instances[{first}] has it too); ids must be unique in a frame",
                    inst.id
                ),
            ));
        }
        if !inst.score.is_finite() {
            return Err(Error::invalid(format!("{path}.score"), format!("{} is not a finite number", inst.score)));
        }
        let mask = decode_mask(inst.mask, image_w, image_h, limits)
            .map_err(|e| e.at(format!("{path}.mask")).with_reason("INVALID_MASK"))?;
        out.push(Instance { id: inst.id, class_name: inst.class_name, score: inst.score, mask });
    }
    Ok(out)
}

/// One instance's mask (field paths relative to the mask), decoded with
/// the `masks` decoders and held to the frame's image and limits.
pub fn decode_mask(mask: Option<proto::Mask>, image_w: u32, image_h: u32, limits: &Limits) -> Result<Mask> {
    use proto::mask::Kind;
    let decoded = match mask.and_then(|m| m.kind) {
        None => return Err(Error::invalid("", "missing: give mask.rle, mask.polygons or mask.bitmap")),
        Some(Kind::Rle(rle)) => {
            // The set pixels are the odd runs: refuse an oversized mask
            // before its crop is allocated.
            let ones: u64 = rle.counts.iter().skip(1).step_by(2).map(|&c| u64::from(c)).sum();
            check_mask_pixels(usize::try_from(ones).unwrap_or(usize::MAX), limits)?;
            decode_rle(&rle, image_w, image_h, limits).map_err(|e| e.at("rle"))?
        }
        Some(Kind::Polygons(p)) => {
            let polys: Vec<Vec<f32>> = p.polygons.into_iter().map(|p| p.xy).collect();
            masks::rasterize_polygons_within(&polys, image_w, image_h, limits.max_mask_box_pixels)?
        }
        Some(Kind::Bitmap(b)) => {
            masks::check_box_area(u64::from(b.width), u64::from(b.height), limits.max_mask_box_pixels)
                .map_err(|e| e.at("bitmap"))?;
            masks::decode_bitmap(b.x, b.y, b.width, b.height, &b.data, image_w, image_h).map_err(|e| e.at("bitmap"))?
        }
    };
    decoded.check_in_image(image_w, image_h)?;
    if decoded.is_empty() {
        return Err(Error::invalid("", "empty mask: no pixel is set, so there is nothing to densify"));
    }
    check_mask_pixels(decoded.pixel_count(), limits)?;
    Ok(decoded)
}

fn check_mask_pixels(pixels: usize, limits: &Limits) -> Result<()> {
    if pixels > limits.max_mask_pixels {
        return Err(Error::invalid(
            "",
            format!("{pixels} mask pixels is above the limit of {} (limits.max_mask_pixels)", limits.max_mask_pixels),
        ));
    }
    Ok(())
}

fn decode_rle(rle: &proto::CocoRle, image_w: u32, image_h: u32, limits: &Limits) -> Result<Mask> {
    let counts = match (rle.counts_compressed.is_empty(), rle.counts.is_empty()) {
        (false, false) => {
            return Err(Error::invalid("counts", "give either counts_compressed or counts, not both"));
        }
        (true, true) => {
            return Err(Error::invalid("counts", "no counts: give counts_compressed (pycocotools string) or counts"));
        }
        (false, true) => RleCounts::Compressed(&rle.counts_compressed),
        (true, false) => RleCounts::Uncompressed(&rle.counts),
    };
    masks::decode_rle_within(&rle.size, counts, image_w, image_h, limits.max_mask_box_pixels)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lattice cap the response estimates are made for.
    const LATTICE: usize = wysiwyd_core::contract::Caps::DEFAULT.mdc_vertices;

    fn limits() -> Limits {
        Limits {
            max_points: 10,
            max_instances: 2,
            max_mask_pixels: 6,
            max_image_side: 100,
            max_mask_box_pixels: 400,
            ..Limits::default()
        }
    }

    fn bytes(points: &[Point]) -> Vec<u8> {
        kitti::points_to_bytes(points)
    }

    fn generic() -> proto::Calibration {
        proto::Calibration {
            kind: Some(proto::calibration::Kind::Generic(proto::GenericCalibration {
                k: vec![50.0, 0.0, 10.0, 0.0, 50.0, 5.0, 0.0, 0.0, 1.0],
                lidar_to_camera: vec![0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            })),
        }
    }

    fn bitmap(x: u32, y: u32, w: u32, h: u32, data: Vec<u8>) -> Option<proto::Mask> {
        Some(proto::Mask {
            kind: Some(proto::mask::Kind::Bitmap(proto::BitmapCrop { x, y, width: w, height: h, data })),
        })
    }

    fn request() -> proto::DensifyRequest {
        proto::DensifyRequest {
            frame_id: "f".into(),
            points: bytes(&[[5.0, 0.0, 0.0, 0.5], [6.0, 1.0, 0.0, 0.1]]),
            calibration: Some(generic()),
            image_width: 20,
            image_height: 10,
            instances: vec![proto::Instance {
                id: 3,
                class_name: "Car".into(),
                score: 0.9,
                mask: bitmap(2, 1, 2, 2, vec![1, 1, 0, 1]),
            }],
            options: Some(proto::Options {
                method: 2,
                deadline_ms: 50,
                return_merged: true,
                return_kept: false,
                pixel_stride: 3,
                allow_degrade: false,
                min_confidence: None,
                edge_trim_px: None,
            }),
        }
    }

    fn field_of(req: proto::DensifyRequest) -> String {
        match decode_request(req, &limits(), LATTICE, Instant::now()) {
            Ok(_) => "accepted".into(),
            Err(e) => {
                assert_eq!(e.kind, wysiwyd_core::error::ErrorKind::InvalidArgument, "{e}");
                e.field
            }
        }
    }

    #[test]
    fn decodes_a_good_request() {
        let t = Instant::now();
        let f = decode_request(request(), &limits(), LATTICE, t).unwrap();
        assert_eq!(f.points, vec![[5.0, 0.0, 0.0, 0.5], [6.0, 1.0, 0.0, 0.1]]);
        assert_eq!((f.image_width, f.image_height), (20, 10));
        assert_eq!(f.instances.len(), 1);
        assert_eq!(f.instances[0].mask.pixel_count(), 3);
        assert_eq!(f.options.method, Method::Nearest);
        assert_eq!(f.options.deadline, Some(t + Duration::from_millis(50)));
        assert!(f.options.return_merged && !f.options.return_kept);
        assert_eq!(f.options.pixel_stride, 3);
        // Default options: server default method, no deadline.
        let mut r = request();
        r.options = None;
        let f = decode_request(r, &limits(), LATTICE, t).unwrap();
        assert_eq!((f.options.method, f.options.deadline), (Method::Wysiwyd, None));
    }

    #[test]
    fn point_errors_name_the_field_and_index() {
        let mut r = request();
        r.points.pop();
        assert_eq!(field_of(r), "points");
        let mut r = request();
        r.points.clear();
        assert_eq!(field_of(r), "points");
        let mut r = request();
        r.points = bytes(&[[0.0; 4]; 11]);
        assert_eq!(field_of(r), "points");
        let mut r = request();
        r.points = bytes(&[[1.0, 2.0, 3.0, 0.0], [1.0, f32::NAN, 0.0, 0.0]]);
        let e = decode_request(r, &limits(), LATTICE, Instant::now()).unwrap_err();
        assert_eq!(e.field, "points[1]");
        assert!(e.message.contains("point 1") && e.message.contains("non-finite y"), "{}", e.message);
        let mut r = request();
        r.points = bytes(&[[1.0, 2.0, f32::INFINITY, 0.0]]);
        assert_eq!(field_of(r), "points[0]");
    }

    #[test]
    fn image_and_calibration_errors() {
        let mut r = request();
        r.image_width = 0;
        assert_eq!(field_of(r), "image_width");
        let mut r = request();
        r.image_height = 101;
        assert_eq!(field_of(r), "image_height");
        let mut r = request();
        r.calibration = None;
        assert_eq!(field_of(r), "calibration");
        let mut r = request();
        r.calibration = Some(proto::Calibration { kind: None });
        assert_eq!(field_of(r), "calibration");
        let mut r = request();
        if let Some(proto::calibration::Kind::Generic(g)) = r.calibration.as_mut().and_then(|c| c.kind.as_mut()) {
            g.k = vec![0.0; 9];
        }
        assert_eq!(field_of(r), "calibration.generic");
        let mut r = request();
        if let Some(proto::calibration::Kind::Generic(g)) = r.calibration.as_mut().and_then(|c| c.kind.as_mut()) {
            g.lidar_to_camera[5] = f64::INFINITY;
        }
        assert_eq!(field_of(r), "calibration.generic.lidar_to_camera[5]");
    }

    #[test]
    fn instance_and_mask_errors() {
        let mut r = request();
        r.instances = vec![r.instances[0].clone(); 3];
        assert_eq!(field_of(r), "instances");
        let mut r = request();
        r.instances.push(r.instances[0].clone());
        let e = decode_request(r, &limits(), LATTICE, Instant::now()).unwrap_err();
        assert_eq!(e.field, "instances[1].id");
        assert!(e.message.contains("duplicate instance id 3"), "{}", e.message);
        let mut r = request();
        r.instances[0].mask = None;
        assert_eq!(field_of(r), "instances[0].mask");
        let mut r = request();
        r.instances[0].mask = bitmap(19, 0, 2, 2, vec![1; 4]);
        assert_eq!(field_of(r), "instances[0].mask.bitmap");
        let mut r = request();
        r.instances[0].mask = bitmap(0, 0, 2, 2, vec![1; 3]);
        assert_eq!(field_of(r), "instances[0].mask.bitmap.data");
        let mut r = request();
        r.instances[0].mask = bitmap(0, 0, 2, 2, vec![0; 4]);
        let e = decode_request(r, &limits(), LATTICE, Instant::now()).unwrap_err();
        assert_eq!(e.field, "instances[0].mask");
        assert!(e.message.contains("empty mask"), "{}", e.message);
        let mut r = request();
        r.instances[0].mask = bitmap(0, 0, 7, 1, vec![1; 7]);
        assert_eq!(field_of(r), "instances[0].mask");
        let mut r = request();
        r.instances[0].score = f32::NAN;
        assert_eq!(field_of(r), "instances[0].score");
    }

    fn rle(size: Vec<u32>, compressed: &str, counts: Vec<u32>) -> Option<proto::Mask> {
        Some(proto::Mask {
            kind: Some(proto::mask::Kind::Rle(proto::CocoRle { size, counts_compressed: compressed.into(), counts })),
        })
    }

    #[test]
    fn rle_errors() {
        // 20 columns x 10 rows = 200 pixels; 3 set pixels in column 0 rows 2..5.
        let mut r = request();
        r.instances[0].mask = rle(vec![10, 20], "", vec![2, 3, 195]);
        assert_eq!(field_of(r), "accepted");
        let mut r = request();
        r.instances[0].mask = rle(vec![10, 20], "", vec![2, 3, 194]);
        assert_eq!(field_of(r), "instances[0].mask.rle.counts");
        let mut r = request();
        r.instances[0].mask = rle(vec![20, 10], "", vec![2, 3, 195]);
        assert_eq!(field_of(r), "instances[0].mask.rle.size");
        let mut r = request();
        r.instances[0].mask = rle(vec![10, 20], "", vec![]);
        assert_eq!(field_of(r), "instances[0].mask.rle.counts");
        let mut r = request();
        r.instances[0].mask = rle(vec![10, 20], "52", vec![2, 3, 195]);
        assert_eq!(field_of(r), "instances[0].mask.rle.counts");
        let mut r = request();
        r.instances[0].mask = rle(vec![10, 20], "~~~", vec![]);
        assert_eq!(field_of(r), "instances[0].mask.rle.counts_compressed");
        // Too many pixels, refused from the counts alone.
        let mut r = request();
        r.instances[0].mask = rle(vec![10, 20], "", vec![0, 200]);
        assert_eq!(field_of(r), "instances[0].mask");
    }

    #[test]
    fn a_sparse_mask_with_a_huge_box_is_refused_before_allocation() {
        // Two pixels at opposite corners of a 100x100 image: 2 set pixels
        // (under max_mask_pixels 6) but a 100x100 box (over 400).
        let big = |mask| {
            let mut r = request();
            (r.image_width, r.image_height) = (100, 100);
            r.instances[0].mask = mask;
            decode_request(r, &limits(), LATTICE, Instant::now())
        };
        let corners = Mask::from_crop(0, 0, 100, 100, (0..10_000).map(|i| i == 0 || i == 9_999).collect()).unwrap();
        for (mask, field) in [
            (rle(vec![100, 100], "", vec![0, 1, 9_998, 1]), "instances[0].mask.rle.counts"),
            (
                rle(vec![100, 100], &masks::encode_compressed(&corners, 100, 100), vec![]),
                "instances[0].mask.rle.counts_compressed",
            ),
            (
                Some(proto::Mask {
                    kind: Some(proto::mask::Kind::Polygons(proto::Polygons {
                        polygons: vec![proto::Polygon { xy: vec![0.0, 0.0, 100.0, 99.0, 99.0, 100.0] }],
                    })),
                }),
                "instances[0].mask.polygons",
            ),
            (bitmap(0, 0, 100, 100, vec![0; 10_000]), "instances[0].mask.bitmap"),
        ] {
            let e = big(mask).unwrap_err();
            assert_eq!(e.field, field, "{e}");
            assert!(e.message.contains("100x100") && e.message.contains("max_mask_box_pixels"), "{e}");
        }
        // A 20x20 box is within the limit.
        let mut r = request();
        r.instances[0].mask = bitmap(0, 0, 20, 10, (0..200).map(|i| u8::from(i % 50 == 0)).collect());
        assert_eq!(field_of(r), "accepted");
    }

    #[test]
    fn polygon_errors_are_relative_to_the_mask() {
        let mut r = request();
        r.instances[0].mask = Some(proto::Mask {
            kind: Some(proto::mask::Kind::Polygons(proto::Polygons {
                polygons: vec![proto::Polygon { xy: vec![1.0, 1.0, 3.0] }],
            })),
        });
        assert_eq!(field_of(r), "instances[0].mask.polygons[0].xy");
        let mut r = request();
        r.instances[0].mask = Some(proto::Mask {
            kind: Some(proto::mask::Kind::Polygons(proto::Polygons {
                polygons: vec![proto::Polygon { xy: vec![1.0, 1.0, 3.0, 1.0, 3.0, 3.0] }],
            })),
        });
        assert_eq!(field_of(r), "accepted");
    }

    #[test]
    fn unknown_method_is_refused() {
        let mut r = request();
        r.options = Some(proto::Options { method: 9, ..Default::default() });
        let e = decode_request(r, &limits(), LATTICE, Instant::now()).unwrap_err();
        assert_eq!(e.field, "options.method");
        assert!(e.message.contains("unknown method 9"), "{}", e.message);
    }
}

//! The bodies of the fuzz targets (`fuzz/fuzz_targets/*.rs`, run with
//! `scripts/fuzz.sh`), kept here so that the stable replay test
//! (`tests/fuzz_replay.rs`) feeds the committed corpus and every past
//! finding through exactly the code the fuzzer ran.
//!
//! Each target takes the fuzzer's raw bytes, drives one decoder the way a
//! request (or a local file) reaches it, with the server's default
//! [`Limits`], and checks what the decoder promises: it never panics, it
//! refuses only with INVALID_ARGUMENT, and what it accepts holds to the
//! limits (masks inside the image, boxes and pixel counts under the caps)
//! and, where there is an inverse, round trips. A violated promise panics on
//! purpose: that is the finding the fuzzer reports. Nothing on a request
//! path calls this module.
//!
//! The mask targets decode their bytes as `arbitrary` structured cases: an
//! image size in range and runs that cover it reach the mask building far
//! more often than raw bytes would.

use crate::decode::{decode_mask, decode_points, decode_request};
use crate::json::{error_in_json_terms, request_from_json};
use crate::{proto, status};
use arbitrary::{Arbitrary, Unstructured};
use prost::Message as _;
use std::time::Instant;
use wysiwyd_core::config::Limits;
use wysiwyd_core::contract::Caps;
use wysiwyd_core::error::{Error, ErrorKind, Result};
use wysiwyd_core::frame::Frame;
use wysiwyd_core::geometry::kitti::{self, KittiCalib, Label};
use wysiwyd_core::masks::{self, Mask};
use wysiwyd_core::sources::coco;

mod seeds;
pub use seeds::{seeds, Seed};

/// One fuzz target: its name (the `fuzz/fuzz_targets/<name>.rs` binary and
/// the `fuzz/corpus/<name>/` folder) and its body.
pub struct Target {
    pub name: &'static str,
    pub run: fn(&[u8]),
}

/// Every target, in the order `scripts/fuzz.sh` runs them.
pub const TARGETS: &[Target] = &[
    Target { name: "proto_request", run: proto_request },
    Target { name: "json_request", run: json_request },
    Target { name: "rle", run: rle },
    Target { name: "polygon", run: polygon },
    Target { name: "bitmap", run: bitmap },
    Target { name: "kitti_calib", run: kitti_calib },
    Target { name: "kitti_label", run: kitti_label },
    Target { name: "kitti_points", run: kitti_points },
    Target { name: "coco_json", run: coco_json },
];

/// Protobuf body -> `DensifyRequest` -> validation, as gRPC and HTTP-protobuf
/// take it; a refusal is mapped to its gRPC status as the server would.
pub fn proto_request(data: &[u8]) {
    let Ok(req) = proto::DensifyRequest::decode(data) else { return };
    if let Some(err) = validated(req) {
        let _ = status::to_status(&err);
    }
}

/// JSON body -> `DensifyRequest` -> validation, as HTTP-JSON takes it; a
/// refusal is rewritten into the body's spelling and mapped to HTTP.
pub fn json_request(data: &[u8]) {
    let err = match request_from_json(data) {
        Ok(req) => validated(req),
        Err(e) => Some(e),
    };
    if let Some(err) = err {
        assert_refusal(&err);
        let _ = status::http_error(&error_in_json_terms(err, data));
    }
}

/// Decodes `req` with the default limits; checks an accepted frame against
/// them and returns a refusal.
fn validated(req: proto::DensifyRequest) -> Option<Error> {
    let limits = Limits::default();
    match decode_request(req, &limits, Caps::DEFAULT.mdc_vertices, Instant::now()) {
        Ok(frame) => {
            check_frame(&frame, &limits);
            None
        }
        Err(e) => {
            assert_refusal(&e);
            Some(e)
        }
    }
}

/// Input is refused as INVALID_ARGUMENT, never as a server fault.
fn assert_refusal(e: &Error) {
    assert_eq!(e.kind, ErrorKind::InvalidArgument, "{e}");
}

fn check_frame(frame: &Frame, limits: &Limits) {
    assert!(!frame.points.is_empty() && frame.points.len() <= limits.max_points);
    assert!(frame.points.iter().flatten().all(|v| v.is_finite()));
    assert!(frame.instances.len() <= limits.max_instances);
    for inst in &frame.instances {
        check_mask(&inst.mask, frame.image_width, frame.image_height, limits);
        assert!(!inst.mask.is_empty());
    }
}

/// A decoded mask: a tight crop (or the one empty mask) inside the image,
/// within the box and pixel caps.
fn check_mask(m: &Mask, image_w: u32, image_h: u32, limits: &Limits) {
    assert_eq!(m.bits.len(), m.width as usize * m.height as usize);
    assert!(m.check_in_image(image_w, image_h).is_ok(), "{m:?} outside {image_w}x{image_h}");
    assert!(u64::from(m.width) * u64::from(m.height) <= limits.max_mask_box_pixels);
    assert!(m.pixel_count() <= limits.max_mask_pixels);
    match m.bbox() {
        Some(b) => assert_eq!((b.x_min, b.y_min, b.width(), b.height()), (m.x0, m.y0, m.width, m.height)),
        None => assert_eq!(*m, Mask::empty()),
    }
}

/// An image size within `limits.max_image_side` (never 0).
#[derive(Debug, PartialEq, Arbitrary)]
struct ImageSize {
    width: u16,
    height: u16,
}

impl ImageSize {
    fn get(&self, limits: &Limits) -> (u32, u32) {
        let side = |v: u16| 1 + u32::from(v) % limits.max_image_side;
        (side(self.width), side(self.height))
    }
}

/// The runs of an RLE case.
#[derive(Debug, PartialEq, Arbitrary)]
enum Runs {
    /// As given: they rarely cover the image (the sum check).
    Raw(Vec<u32>),
    /// Short runs topped up (or cut) to cover the image exactly.
    Covering(Vec<u16>),
    /// A compressed string as given (the parser's checks).
    Text(String),
    /// The compressed string of covering runs, as pycocotools writes it.
    Encoded(Vec<u16>),
}

#[derive(Debug, PartialEq, Arbitrary)]
struct RleCase {
    image: ImageSize,
    /// `None`: the image's `[height, width]`; else this (the size check).
    size: Option<Vec<u32>>,
    runs: Runs,
}

/// `runs` cut or topped up with a last run so that they sum to `total`.
fn covering(runs: &[u16], total: u64) -> Vec<u32> {
    let mut out = Vec::with_capacity(runs.len() + 1);
    let mut left = total;
    for &r in runs {
        let r = u64::from(r).min(left);
        out.push(r as u32);
        left -= r;
    }
    while left > 0 {
        let r = left.min(u64::from(u32::MAX));
        out.push(r as u32);
        left -= r;
    }
    out
}

/// Runs as pycocotools' `encode` writes them: no empty run but the first.
fn canonical(runs: &[u32]) -> Vec<u32> {
    let mut out: Vec<u64> = vec![0];
    let mut ones = false;
    for &r in runs {
        if r == 0 {
            ones = !ones;
            continue;
        }
        let value_of_last = out.len().is_multiple_of(2);
        if value_of_last == ones {
            if let Some(last) = out.last_mut() {
                *last += u64::from(r);
            }
        } else {
            out.push(u64::from(r));
        }
        ones = !ones;
    }
    out.into_iter().map(|r| u32::try_from(r).unwrap_or(u32::MAX)).collect()
}

/// COCO RLE, compressed and uncompressed, through the server's mask decode
/// (its caps); accepted covering runs must decode to exactly their set
/// pixels and encode back to their canonical runs and string.
pub fn rle(data: &[u8]) {
    let Ok(case) = RleCase::arbitrary_take_rest(Unstructured::new(data)) else { return };
    let limits = Limits::default();
    let (w, h) = case.image.get(&limits);
    let total = u64::from(w) * u64::from(h);
    let (counts, compressed) = match &case.runs {
        Runs::Raw(r) => (r.clone(), String::new()),
        Runs::Covering(r) => (covering(r, total), String::new()),
        Runs::Text(s) => (Vec::new(), s.clone()),
        Runs::Encoded(r) => (Vec::new(), masks::rle::counts_to_string(&covering(r, total))),
    };
    let size = case.size.clone().unwrap_or(vec![h, w]);
    let mask = proto::Mask {
        kind: Some(proto::mask::Kind::Rle(proto::CocoRle { size, counts_compressed: compressed, counts })),
    };
    let decoded = checked_mask(mask, w, h, &limits);
    let (Some(m), Runs::Covering(r) | Runs::Encoded(r)) = (decoded, &case.runs) else { return };
    let runs = covering(r, total);
    let ones: u64 = runs.iter().skip(1).step_by(2).map(|&c| u64::from(c)).sum();
    assert_eq!(m.pixel_count() as u64, ones);
    assert_eq!(masks::encode_counts(&m, w, h), canonical(&runs));
    assert_eq!(masks::encode_compressed(&m, w, h), masks::rle::counts_to_string(&canonical(&runs)));
}

/// A polygon coordinate: any float, or a pixel position with a fraction
/// (where the rasteriser's edge cases are).
#[derive(Debug, PartialEq, Arbitrary)]
enum Coord {
    Raw(f32),
    Pixel(i16, u8),
}

impl Coord {
    fn value(&self) -> f32 {
        match *self {
            Coord::Raw(v) => v,
            Coord::Pixel(i, frac) => f32::from(i) + f32::from(frac) / 256.0,
        }
    }
}

#[derive(Debug, PartialEq, Arbitrary)]
struct PolygonCase {
    image: ImageSize,
    polygons: Vec<Vec<Coord>>,
}

/// Polygons through the server's mask decode (box cap before allocation).
pub fn polygon(data: &[u8]) {
    let Ok(case) = PolygonCase::arbitrary_take_rest(Unstructured::new(data)) else { return };
    let limits = Limits::default();
    let (w, h) = case.image.get(&limits);
    let polygons = case.polygons.iter().map(|p| proto::Polygon { xy: p.iter().map(Coord::value).collect() }).collect();
    let mask = proto::Mask { kind: Some(proto::mask::Kind::Polygons(proto::Polygons { polygons })) };
    checked_mask(mask, w, h, &limits);
}

#[derive(Debug, PartialEq, Arbitrary)]
struct BitmapCase {
    image: ImageSize,
    x: u32,
    y: u32,
    width: u16,
    height: u16,
    /// Whether `data` is cut or padded (with 1s) to `width * height` bytes.
    fit: bool,
    data: Vec<u8>,
}

/// A bitmap crop through the server's mask decode; an accepted crop holds
/// exactly the non-zero bytes of `data`.
pub fn bitmap(data: &[u8]) {
    let Ok(case) = BitmapCase::arbitrary_take_rest(Unstructured::new(data)) else { return };
    let limits = Limits::default();
    let (w, h) = case.image.get(&limits);
    let mut bytes = case.data;
    let area = usize::from(case.width) * usize::from(case.height);
    if case.fit && area as u64 <= limits.max_mask_box_pixels {
        bytes.resize(area, 1);
    }
    let set = bytes.iter().filter(|&&b| b != 0).count();
    let crop = proto::BitmapCrop {
        x: case.x,
        y: case.y,
        width: u32::from(case.width),
        height: u32::from(case.height),
        data: bytes,
    };
    let mask = proto::Mask { kind: Some(proto::mask::Kind::Bitmap(crop)) };
    if let Some(m) = checked_mask(mask, w, h, &limits) {
        assert_eq!(m.pixel_count(), set);
    }
}

/// [`decode_mask`] with the checks every decoded mask passes.
fn checked_mask(mask: proto::Mask, w: u32, h: u32, limits: &Limits) -> Option<Mask> {
    match decode_mask(Some(mask), w, h, limits) {
        Ok(m) => {
            check_mask(&m, w, h, limits);
            Some(m)
        }
        Err(e) => {
            assert_refusal(&e);
            None
        }
    }
}

/// The text of a file: bytes that are not UTF-8 are refused by the readers
/// (`read_to_string`) before any parser sees them.
fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// KITTI calib text; a parsed calib turns into a calibration or an
/// INVALID_ARGUMENT, and its own text parses back to it (13 significant
/// digits).
pub fn kitti_calib(data: &[u8]) {
    let Some(s) = text(data) else { return };
    let Ok(calib) = KittiCalib::parse(s) else { return };
    if let Err(e) = calib.to_calibration() {
        assert_refusal(&e);
    }
    let back = ok(KittiCalib::parse(&calib.to_text()));
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1e-300));
    assert!(close(&calib.p2, &back.p2) && close(&calib.r0_rect, &back.r0_rect));
    assert!(close(&calib.tr_velo_to_cam, &back.tr_velo_to_cam), "{calib:?} -> {back:?}");
}

/// KITTI label lines; a parsed label formats to a line that parses back to
/// exactly it.
pub fn kitti_label(data: &[u8]) {
    let Some(s) = text(data) else { return };
    for line in s.lines() {
        if let Ok(label) = Label::parse(line) {
            assert_eq!(ok(Label::parse(&label.format())), label, "{line:?}");
        }
    }
}

/// Velodyne `.bin` bytes: decode iff a whole number of points, bit-exact
/// back to the bytes; then the request's point validation.
pub fn kitti_points(data: &[u8]) {
    match kitti::points_from_bytes(data) {
        Some(points) => {
            assert_eq!(kitti::points_to_bytes(&points), data);
            let limits = Limits::default();
            match decode_points(data, &limits) {
                Ok(valid) => assert!(valid.iter().flatten().all(|v| v.is_finite()) && valid.len() <= limits.max_points),
                Err(e) => assert_refusal(&e),
            }
        }
        None => assert!(!data.len().is_multiple_of(16)),
    }
}

/// KITTI's image size, for COCO results lists (which carry none).
const COCO_FRAME_SIZE: (u32, u32) = kitti::DEFAULT_IMAGE_SIZE;

/// A COCO json file: parsed, then the instances of each of its images
/// decoded as `densify --coco` does.
pub fn coco_json(data: &[u8]) {
    let Some(s) = text(data) else { return };
    let Ok(file) = coco::parse_coco(s) else { return };
    for image in &file.images {
        let frame_id = if image.file_name.is_empty() {
            image.id.to_string()
        } else {
            let base = image.file_name.rsplit(['/', '\\']).next().unwrap_or_default();
            base.rsplit_once('.').map_or(base, |(stem, _)| stem).to_string()
        };
        let (w, h) = COCO_FRAME_SIZE;
        if let Err(e) = coco::instances_for_frame(&file, &frame_id, w, h) {
            assert_refusal(&e);
        }
    }
}

/// The parsed value of what a parser just wrote: failing is a finding.
fn ok<T>(r: Result<T>) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("a parser refused its own output: {e}"),
    }
}

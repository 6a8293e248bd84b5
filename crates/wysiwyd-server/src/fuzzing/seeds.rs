//! The seed corpus (`fuzz/corpus/<target>/seed-*`): small valid inputs of
//! every target, made here so that they stay valid as the formats move. The
//! replay test checks the committed files against [`seeds`] and rewrites
//! them with `WYSIWYD_WRITE_FUZZ_SEEDS=1`.
//!
//! The structured targets' seeds are written in the byte layout
//! `arbitrary` reads them back from (little-endian integers, a `1` byte
//! before each element of a sequence and a `0` after the last, a variant as
//! the `u32` that `arbitrary`'s derive maps to its index); the replay test
//! checks that they decode to the intended cases.

use super::{BitmapCase, Coord, ImageSize, PolygonCase, RleCase, Runs};
use crate::json::request_to_json;
use crate::proto;
use prost::Message as _;
use wysiwyd_core::geometry::kitti::{self, KittiCalib, Label};
use wysiwyd_core::geometry::{KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM};
use wysiwyd_core::masks::{self, Mask};

/// One seed file: `fuzz/corpus/<target>/seed-<name>`.
pub struct Seed {
    pub target: &'static str,
    pub name: &'static str,
    pub bytes: Vec<u8>,
}

/// Every seed of every target.
pub fn seeds() -> Vec<Seed> {
    let mut out = Vec::new();
    let mut add = |target, name, bytes| out.push(Seed { target, name, bytes });
    for (name, req) in [("generic", request(false)), ("kitti", request(true))] {
        add("proto_request", name, req.encode_to_vec());
        add("json_request", name, request_to_json(&req));
    }
    for (name, case) in rle_cases() {
        add("rle", name, encode_rle(&case));
    }
    add("polygon", "two", encode_polygon(&polygon_case()));
    add("bitmap", "crop", encode_bitmap(&bitmap_case()));
    add("kitti_calib", "made-up", calib().to_text().into_bytes());
    add("kitti_label", "lines", labels().into_bytes());
    add("kitti_points", "four", kitti::points_to_bytes(&POINTS));
    add("coco_json", "dataset", COCO_DATASET.as_bytes().to_vec());
    add("coco_json", "results", COCO_RESULTS.as_bytes().to_vec());
    out
}

/// Lidar points in front of the camera (x forward), a little spread.
const POINTS: [[f32; 4]; 4] =
    [[8.0, 0.5, -0.7, 0.3], [8.2, 0.4, -0.6, 0.25], [12.5, -1.0, -0.9, 0.5], [30.0, 3.0, 0.2, 0.0]];

/// A 64 x 48 image: an ellipse, the mask shape segmenters give.
const IMAGE: (u32, u32) = (64, 48);

fn ellipse(cx: f32, cy: f32, rx: f32, ry: f32) -> Mask {
    let (w, h) = IMAGE;
    let inside = |x: u32, y: u32| {
        let (a, b) = ((x as f32 + 0.5 - cx) / rx, (y as f32 + 0.5 - cy) / ry);
        a * a + b * b <= 1.0
    };
    let bits = (0..h).flat_map(|y| (0..w).map(move |x| inside(x, y))).collect();
    Mask::from_crop(0, 0, w, h, bits).map(Mask::tightened).unwrap_or_else(|_| Mask::empty())
}

/// The same request in two calibrations, with one mask of each kind.
fn request(kitti: bool) -> proto::DensifyRequest {
    use proto::mask::Kind;
    let (w, h) = IMAGE;
    let calibration = if kitti {
        proto::calibration::Kind::Kitti(proto::KittiCalibration {
            p2: KITTI_P2.to_vec(),
            r0_rect: KITTI_R0_RECT.to_vec(),
            tr_velo_to_cam: KITTI_TR_VELO_TO_CAM.to_vec(),
        })
    } else {
        proto::calibration::Kind::Generic(proto::GenericCalibration {
            k: vec![50.0, 0.0, 32.0, 0.0, 50.0, 24.0, 0.0, 0.0, 1.0],
            lidar_to_camera: vec![0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        })
    };
    let blob = ellipse(30.0, 26.0, 9.0, 6.0);
    let masks = [
        Kind::Rle(proto::CocoRle {
            size: vec![h, w],
            counts_compressed: masks::encode_compressed(&blob, w, h),
            counts: Vec::new(),
        }),
        Kind::Rle(proto::CocoRle {
            size: vec![h, w],
            counts_compressed: String::new(),
            counts: vec![300, 4, 44, 4, 2720],
        }),
        Kind::Polygons(proto::Polygons {
            polygons: vec![proto::Polygon { xy: vec![40.0, 10.0, 52.5, 11.0, 50.0, 20.25, 41.0, 19.0] }],
        }),
        Kind::Bitmap(proto::BitmapCrop { x: 5, y: 30, width: 3, height: 2, data: vec![1, 1, 0, 0, 1, 1] }),
    ];
    let instances = masks
        .into_iter()
        .zip(1u64..)
        .map(|(kind, id)| proto::Instance {
            id,
            class_name: ["Car", "Pedestrian", "Cyclist", "Car"][(id as usize - 1) % 4].into(),
            score: 0.5 + id as f32 / 10.0,
            mask: Some(proto::Mask { kind: Some(kind) }),
        })
        .collect();
    proto::DensifyRequest {
        frame_id: "000042".into(),
        points: kitti::points_to_bytes(&POINTS),
        calibration: Some(proto::Calibration { kind: Some(calibration) }),
        image_width: w,
        image_height: h,
        instances,
        options: Some(proto::Options {
            method: proto::Method::Nearest as i32,
            deadline_ms: 500,
            return_merged: true,
            return_kept: true,
            pixel_stride: 2,
            allow_degrade: false,
            min_confidence: None,
            edge_trim_px: None,
        }),
    }
}

/// `ImageSize` whose [`ImageSize::get`] is `IMAGE` under the default limits.
fn image() -> ImageSize {
    ImageSize { width: (IMAGE.0 - 1) as u16, height: (IMAGE.1 - 1) as u16 }
}

/// Runs of a mask on `IMAGE`, as the `Covering` / `Encoded` cases carry them.
fn short_runs(m: &Mask) -> Vec<u16> {
    masks::encode_counts(m, IMAGE.0, IMAGE.1).into_iter().map(|c| u16::try_from(c).unwrap_or(u16::MAX)).collect()
}

pub(super) fn rle_cases() -> Vec<(&'static str, RleCase)> {
    let blob = ellipse(20.0, 30.0, 12.0, 8.0);
    let (w, h) = IMAGE;
    vec![
        // pycocotools: mask.encode of a 3 x 4 mask (see masks::rle's tests), on a 4 x 3 image.
        ("small", RleCase { image: ImageSize { width: 3, height: 2 }, size: None, runs: Runs::Text("11133M".into()) }),
        ("ellipse", RleCase { image: image(), size: None, runs: Runs::Text(masks::encode_compressed(&blob, w, h)) }),
        (
            "encoded",
            RleCase { image: image(), size: None, runs: Runs::Encoded(short_runs(&ellipse(40.0, 10.0, 5.0, 9.0))) },
        ),
        ("counts", RleCase { image: image(), size: None, runs: Runs::Covering(short_runs(&blob)) }),
        ("raw", RleCase { image: image(), size: Some(vec![h, w]), runs: Runs::Raw(vec![100, 20, 2952]) }),
    ]
}

pub(super) fn polygon_case() -> PolygonCase {
    let px = |i, f| Coord::Pixel(i, f);
    PolygonCase {
        image: image(),
        polygons: vec![
            vec![px(3, 0), px(4, 128), px(20, 64), px(5, 0), px(12, 200), px(30, 0)],
            vec![
                Coord::Raw(40.0),
                Coord::Raw(2.5),
                Coord::Raw(60.25),
                Coord::Raw(3.0),
                Coord::Raw(50.0),
                Coord::Raw(40.0),
            ],
        ],
    }
}

pub(super) fn bitmap_case() -> BitmapCase {
    BitmapCase {
        image: image(),
        x: 10,
        y: 12,
        width: 4,
        height: 3,
        fit: true,
        data: vec![0, 1, 1, 0, 1, 1, 1, 1, 0, 9, 1, 0],
    }
}

/// Made-up numbers in a KITTI calib file's layout (not a real camera).
fn calib() -> KittiCalib {
    KittiCalib {
        p2: [700.0, 0.0, 600.5, 45.25, 0.0, 700.0, 180.25, -0.5, 0.0, 0.0, 1.0, 0.003],
        r0_rect: [0.9999, 0.01, -0.007, -0.01, 0.9999, -0.004, 0.007, 0.004, 0.9999],
        tr_velo_to_cam: [0.007, -1.0, -0.0006, -0.004, 0.015, 0.0007, -0.9999, -0.076, 0.9999, 0.0075, 0.015, -0.27],
    }
}

/// Made-up label lines: a car, a scored pedestrian, a DontCare.
fn labels() -> String {
    let mut car = Label::upright("Car", [2.5, 1.6, 14.0], [1.5, 1.7, 4.1], -1.55);
    car.bbox = [550.0, 170.5, 640.25, 230.0];
    car.alpha = -1.7;
    let mut ped = Label::upright("Pedestrian", [-3.0, 1.7, 9.5], [1.8, 0.6, 0.9], 0.3);
    (ped.truncated, ped.occluded, ped.score) = (0.25, 1, Some(0.875));
    [car.format(), ped.format(), "DontCare -1 -1 -10 500.0 180.0 520.0 200.0 -1 -1 -1 -1000 -1000 -1000 -10".into()]
        .join("\n")
}

const COCO_DATASET: &str = r#"{"images": [{"id": 7, "file_name": "training/image_2/000001.png", "width": 4, "height": 3}],
 "categories": [{"id": 1, "name": "Car"}, {"id": 2, "name": "Cyclist"}],
 "annotations": [
  {"id": 11, "image_id": 7, "category_id": 1, "segmentation": {"size": [3, 4], "counts": "11133M"}, "score": 0.9},
  {"id": 12, "image_id": 7, "category_id": 2, "segmentation": {"size": [3, 4], "counts": [0, 3, 9]}, "iscrowd": 1},
  {"id": 13, "image_id": 7, "category_id": 1, "segmentation": [[0, 0, 2, 0, 2, 2, 0, 2]]}]}"#;

const COCO_RESULTS: &str = r#"[{"image_id": 1, "category_id": 3, "segmentation": {"size": [375, 1242], "counts": "fjV>"}, "score": 0.5},
 {"image_id": "000001", "category_id": 1, "segmentation": [[600, 150, 660, 150, 660, 200, 600, 200]], "score": 0.75}]"#;

/// Bytes in the layout `arbitrary` reads (see the module docs).
#[derive(Default)]
struct Layout(Vec<u8>);

impl Layout {
    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.0.extend_from_slice(b);
        self
    }
    fn flag(&mut self, v: bool) -> &mut Self {
        self.bytes(&[u8::from(v)])
    }
    /// Variant `i` of `n`: the `u32` whose `(x * n) >> 32` is `i`.
    fn variant(&mut self, i: u64, n: u64) -> &mut Self {
        let x = (i << 32).div_ceil(n);
        self.bytes(&u32::try_from(x).unwrap_or(u32::MAX).to_le_bytes())
    }
    /// A sequence: each element after a `1`; a `0` ends it unless it is the
    /// input's last value (`arbitrary_take_rest`).
    fn seq<T>(&mut self, items: &[T], last: bool, mut put: impl FnMut(&mut Self, &T)) -> &mut Self {
        for item in items {
            self.flag(true);
            put(self, item);
        }
        if last {
            self
        } else {
            self.flag(false)
        }
    }
    fn image(&mut self, i: &ImageSize) -> &mut Self {
        self.bytes(&i.width.to_le_bytes()).bytes(&i.height.to_le_bytes())
    }
}

pub(super) fn encode_rle(c: &RleCase) -> Vec<u8> {
    let mut l = Layout::default();
    l.image(&c.image).flag(c.size.is_some());
    if let Some(size) = &c.size {
        l.seq(size, false, |l, v| {
            l.bytes(&v.to_le_bytes());
        });
    }
    let u16s = |l: &mut Layout, v: &u16| {
        l.bytes(&v.to_le_bytes());
    };
    match &c.runs {
        Runs::Raw(r) => l.variant(0, 4).seq(r, true, |l, v| {
            l.bytes(&v.to_le_bytes());
        }),
        Runs::Covering(r) => l.variant(1, 4).seq(r, true, u16s),
        Runs::Text(s) => l.variant(2, 4).bytes(s.as_bytes()),
        Runs::Encoded(r) => l.variant(3, 4).seq(r, true, u16s),
    };
    l.0
}

pub(super) fn encode_polygon(c: &PolygonCase) -> Vec<u8> {
    let mut l = Layout::default();
    l.image(&c.image).seq(&c.polygons, true, |l, p| {
        l.seq(p, false, |l, c| match *c {
            Coord::Raw(v) => {
                l.variant(0, 2).bytes(&v.to_bits().to_le_bytes());
            }
            Coord::Pixel(i, f) => {
                l.variant(1, 2).bytes(&i.to_le_bytes()).bytes(&[f]);
            }
        });
    });
    l.0
}

pub(super) fn encode_bitmap(c: &BitmapCase) -> Vec<u8> {
    let mut l = Layout::default();
    l.image(&c.image).bytes(&c.x.to_le_bytes()).bytes(&c.y.to_le_bytes());
    l.bytes(&c.width.to_le_bytes()).bytes(&c.height.to_le_bytes()).flag(c.fit);
    l.seq(&c.data, true, |l, b| {
        l.bytes(&[*b]);
    });
    l.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use arbitrary::{Arbitrary, Unstructured};

    fn decoded<'a, T: Arbitrary<'a>>(bytes: &'a [u8]) -> T {
        T::arbitrary_take_rest(Unstructured::new(bytes)).unwrap()
    }

    #[test]
    fn structured_seeds_decode_to_their_cases() {
        for (name, case) in rle_cases() {
            assert_eq!(decoded::<RleCase>(&encode_rle(&case)), case, "{name}");
        }
        assert_eq!(decoded::<PolygonCase>(&encode_polygon(&polygon_case())), polygon_case());
        assert_eq!(decoded::<BitmapCase>(&encode_bitmap(&bitmap_case())), bitmap_case());
    }

    /// The seeds reach past validation, where the deeper code is.
    #[test]
    fn request_and_mask_seeds_are_accepted() {
        use crate::decode::decode_request;
        use wysiwyd_core::config::Limits;
        for kitti in [false, true] {
            let lattice = wysiwyd_core::contract::Caps::DEFAULT.mdc_vertices;
            let frame = decode_request(request(kitti), &Limits::default(), lattice, std::time::Instant::now()).unwrap();
            assert_eq!(frame.instances.len(), 4);
        }
        let limits = Limits::default();
        for (name, case) in rle_cases() {
            let (w, h) = case.image.get(&limits);
            let decoded = match &case.runs {
                Runs::Text(s) => masks::decode_compressed(h, w, s),
                Runs::Raw(c) => masks::decode_counts(h, w, c),
                Runs::Covering(r) | Runs::Encoded(r) => {
                    masks::decode_counts(h, w, &super::super::covering(r, u64::from(w * h)))
                }
            };
            assert!(!decoded.unwrap().is_empty(), "{name}");
        }
    }
}

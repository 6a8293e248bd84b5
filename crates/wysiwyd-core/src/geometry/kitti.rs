//! KITTI files: velodyne `.bin`, calib `.txt`, label_2 `.txt` (read and
//! write), the 3D box geometry of a label, and a whole frame from a KITTI
//! `training/` folder.
//!
//! Conventions are the devkit's: points are little-endian float32
//! `x, y, z, intensity` in the lidar frame; labels live in the rectified
//! camera frame (x right, y down, z forward), `location` is the bottom centre
//! of the box, `rotation_y` turns the box about camera y, and the box length
//! runs along x before that rotation.

use crate::error::{Error, Result};
use crate::geometry::Calibration;
use crate::geometry::Point;
use anyhow::Context;
use std::fmt::Write as _;
use std::path::Path;

// ---------------------------------------------------------------- velodyne

/// Decode little-endian `x, y, z, intensity` float32 quadruples; `None`
/// when the length is not a multiple of 16 bytes.
pub fn points_from_bytes(bytes: &[u8]) -> Option<Vec<Point>> {
    let (quads, rest) = bytes.as_chunks::<16>();
    if !rest.is_empty() {
        return None;
    }
    Some(
        quads
            .iter()
            .map(|q| {
                let f = |i: usize| f32::from_le_bytes([q[i], q[i + 1], q[i + 2], q[i + 3]]);
                [f(0), f(4), f(8), f(12)]
            })
            .collect(),
    )
}

/// Encode points as KITTI `.bin` bytes (little-endian float32, 16 per point).
pub fn points_to_bytes(points: &[Point]) -> Vec<u8> {
    floats_to_bytes(points)
}

/// Encode 5-channel points (`x, y, z, intensity, flag`) as little-endian float32, 20 bytes each.
pub fn points5_to_bytes(points: &[[f32; 5]]) -> Vec<u8> {
    floats_to_bytes(points)
}

/// Fixed-size float rows to little-endian bytes, writing into a zeroed
/// buffer (several times faster than growing a `Vec` value by value).
fn floats_to_bytes<const N: usize>(rows: &[[f32; N]]) -> Vec<u8> {
    let mut out = vec![0u8; rows.len() * N * 4];
    for (dst, row) in out.chunks_exact_mut(N * 4).zip(rows) {
        for (d, v) in dst.as_chunks_mut::<4>().0.iter_mut().zip(row) {
            *d = v.to_le_bytes();
        }
    }
    out
}

/// Read a velodyne `.bin`; `InvalidData` when its length is not a multiple of 16.
pub fn read_velodyne(path: impl AsRef<Path>) -> std::io::Result<Vec<Point>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path)?;
    points_from_bytes(&bytes).ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{}: {} bytes is not a whole number of 16-byte points", path.display(), bytes.len()),
        )
    })
}

pub fn write_velodyne(path: impl AsRef<Path>, points: &[Point]) -> std::io::Result<()> {
    std::fs::write(path, points_to_bytes(points))
}

/// Write 5-channel points (`x, y, z, intensity, flag`), the layout MVP-style
/// merged clouds use (flag 0 real / 1 virtual), little-endian float32.
pub fn write_velodyne5(path: impl AsRef<Path>, points: &[[f32; 5]]) -> std::io::Result<()> {
    std::fs::write(path, floats_to_bytes(points))
}

// ---------------------------------------------------------------- calib

/// The three matrices of a KITTI calib file the pipeline uses, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct KittiCalib {
    pub p2: [f64; 12],
    pub r0_rect: [f64; 9],
    pub tr_velo_to_cam: [f64; 12],
}

fn parse_values<const N: usize>(key: &str, text: &str) -> Result<[f64; N]> {
    let mut out = [0.0; N];
    let mut n = 0usize;
    for tok in text.split_whitespace() {
        let v: f64 = tok.parse().map_err(|_| Error::invalid(key, format!("{tok:?} is not a number")))?;
        if !v.is_finite() {
            return Err(Error::invalid(format!("{key}[{n}]"), "value is not finite"));
        }
        if let Some(slot) = out.get_mut(n) {
            *slot = v;
        }
        n += 1;
    }
    if n != N {
        return Err(Error::invalid(key, format!("expected {N} values, got {n}")));
    }
    Ok(out)
}

/// `%.12e` as C prints it (`7.070493000000e+02`), the form KITTI files use.
fn sci(v: f64) -> String {
    let s = format!("{v:.12e}");
    match s.split_once('e') {
        Some((mant, exp)) => {
            let e: i32 = exp.parse().unwrap_or(0);
            format!("{mant}e{}{:02}", if e < 0 { '-' } else { '+' }, e.unsigned_abs())
        }
        None => s,
    }
}

fn write_matrix(out: &mut String, key: &str, values: &[f64]) {
    let _ = write!(out, "{key}:");
    for v in values {
        let _ = write!(out, " {}", sci(*v));
    }
    out.push('\n');
}

impl KittiCalib {
    /// Parse calib text. `R_rect` and `Tr_velo_cam` (the tracking
    /// benchmark's names) are accepted for `R0_rect` and `Tr_velo_to_cam`;
    /// other lines are ignored. Error fields are the keys (`P2`, ...).
    pub fn parse(text: &str) -> Result<KittiCalib> {
        let (mut p2, mut r0, mut tr) = (None, None, None);
        for line in text.lines() {
            let Some((key, values)) = line.split_once(':') else { continue };
            match key.trim() {
                "P2" => p2 = Some(parse_values::<12>("P2", values)?),
                "R0_rect" | "R_rect" => r0 = Some(parse_values::<9>("R0_rect", values)?),
                "Tr_velo_to_cam" | "Tr_velo_cam" => tr = Some(parse_values::<12>("Tr_velo_to_cam", values)?),
                _ => {}
            }
        }
        let missing = |k: &str| Error::invalid(k, "line missing from the calib file");
        Ok(KittiCalib {
            p2: p2.ok_or_else(|| missing("P2"))?,
            r0_rect: r0.ok_or_else(|| missing("R0_rect"))?,
            tr_velo_to_cam: tr.ok_or_else(|| missing("Tr_velo_to_cam"))?,
        })
    }

    pub fn read(path: impl AsRef<Path>) -> anyhow::Result<KittiCalib> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        KittiCalib::parse(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// The file text, every line KITTI tools expect. We keep only P2, so
    /// P0, P1 and P3 repeat it, and `Tr_imu_to_velo` is written as `[I | 0]`
    /// (nothing here uses either). Values have 13 significant digits
    /// (`%.12e`), as in the KITTI files.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        for key in ["P0", "P1", "P2", "P3"] {
            write_matrix(&mut out, key, &self.p2);
        }
        write_matrix(&mut out, "R0_rect", &self.r0_rect);
        write_matrix(&mut out, "Tr_velo_to_cam", &self.tr_velo_to_cam);
        write_matrix(&mut out, "Tr_imu_to_velo", &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        out
    }

    pub fn write(&self, path: impl AsRef<Path>) -> anyhow::Result<()> {
        let path = path.as_ref();
        std::fs::write(path, self.to_text()).with_context(|| format!("writing {}", path.display()))
    }

    pub fn to_calibration(&self) -> Result<Calibration> {
        Calibration::kitti(&self.p2, &self.r0_rect, &self.tr_velo_to_cam)
    }
}

// ---------------------------------------------------------------- labels

/// One line of a KITTI `label_2` file (15 fields, or 16 with a score).
#[derive(Clone, Debug, PartialEq)]
pub struct Label {
    /// `Car`, `Pedestrian`, ..., `DontCare`.
    pub kind: String,
    pub truncated: f64,
    pub occluded: i32,
    pub alpha: f64,
    /// Image box: left, top, right, bottom.
    pub bbox: [f64; 4],
    /// Height, width, length (metres).
    pub dims_hwl: [f64; 3],
    /// Bottom centre in the rectified camera frame.
    pub location: [f64; 3],
    pub rotation_y: f64,
    pub score: Option<f64>,
}

impl Label {
    /// A fully visible, untruncated label of `kind` with its 3D box
    /// (height, width, length; bottom centre in the rectified camera frame;
    /// yaw) and no image box or score: what tests and tools that place
    /// objects by hand start from.
    pub fn upright(kind: &str, location: [f64; 3], dims_hwl: [f64; 3], rotation_y: f64) -> Label {
        Label {
            kind: kind.into(),
            truncated: 0.0,
            occluded: 0,
            alpha: 0.0,
            bbox: [0.0; 4],
            dims_hwl,
            location,
            rotation_y,
            score: None,
        }
    }

    pub fn is_dont_care(&self) -> bool {
        self.kind == "DontCare"
    }

    /// Parse one line. Errors name the KITTI field (`truncated`, `bbox[2]`, ...).
    pub fn parse(line: &str) -> Result<Label> {
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() != 15 && toks.len() != 16 {
            return Err(Error::invalid("", format!("a label line has 15 or 16 fields, got {}", toks.len())));
        }
        let num = |i: usize, field: &str| -> Result<f64> {
            let tok = toks.get(i).copied().unwrap_or("");
            tok.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| Error::invalid(field, format!("{tok:?} is not a finite number")))
        };
        let occluded = num(2, "occluded")?;
        if occluded.fract() != 0.0 || occluded.abs() > 1e6 {
            return Err(Error::invalid("occluded", format!("{occluded} is not an integer")));
        }
        Ok(Label {
            kind: toks.first().copied().unwrap_or("").to_string(),
            truncated: num(1, "truncated")?,
            occluded: occluded as i32,
            alpha: num(3, "alpha")?,
            bbox: [num(4, "bbox[0]")?, num(5, "bbox[1]")?, num(6, "bbox[2]")?, num(7, "bbox[3]")?],
            dims_hwl: [num(8, "dims_hwl[0]")?, num(9, "dims_hwl[1]")?, num(10, "dims_hwl[2]")?],
            location: [num(11, "location[0]")?, num(12, "location[1]")?, num(13, "location[2]")?],
            rotation_y: num(14, "rotation_y")?,
            score: if toks.len() == 16 { Some(num(15, "score")?) } else { None },
        })
    }

    /// The label line (no newline). Numbers use the shortest text that
    /// parses back to the same value, so `parse(format())` is exact.
    pub fn format(&self) -> String {
        let mut s = format!("{} {} {} {}", self.kind, self.truncated, self.occluded, self.alpha);
        for v in self.bbox.iter().chain(&self.dims_hwl).chain(&self.location) {
            let _ = write!(s, " {v}");
        }
        let _ = write!(s, " {}", self.rotation_y);
        if let Some(score) = self.score {
            let _ = write!(s, " {score}");
        }
        s
    }

    /// The box's corners in the camera frame, in the devkit's order
    /// (`compute_box_3d`): 0-3 the bottom face, 4-7 the top face above them.
    pub fn corners_camera(&self) -> [[f64; 3]; 8] {
        let [h, w, l] = self.dims_hwl;
        let (s, c) = self.rotation_y.sin_cos();
        let xs = [l / 2.0, l / 2.0, -l / 2.0, -l / 2.0, l / 2.0, l / 2.0, -l / 2.0, -l / 2.0];
        let ys = [0.0, 0.0, 0.0, 0.0, -h, -h, -h, -h];
        let zs = [w / 2.0, -w / 2.0, -w / 2.0, w / 2.0, w / 2.0, -w / 2.0, -w / 2.0, w / 2.0];
        let [lx, ly, lz] = self.location;
        std::array::from_fn(|i| {
            let (x, y, z) = (xs[i], ys[i], zs[i]);
            [lx + c * x + s * z, ly + y, lz - s * x + c * z]
        })
    }

    /// Whether camera-frame `p` lies in the box grown by `margin` metres on
    /// every side (negative shrinks it).
    pub fn contains_camera_point(&self, p: [f64; 3], margin: f64) -> bool {
        let [h, w, l] = self.dims_hwl;
        let (s, c) = self.rotation_y.sin_cos();
        let (dx, dy, dz) = (p[0] - self.location[0], p[1] - self.location[1], p[2] - self.location[2]);
        // Into the box frame: the transpose of the rotation about y.
        let (bx, bz) = (c * dx - s * dz, s * dx + c * dz);
        bx.abs() <= l / 2.0 + margin && bz.abs() <= w / 2.0 + margin && dy <= margin && dy >= -h - margin
    }
}

/// Read a label file; blank lines are skipped. Errors name the line number.
pub fn read_labels(path: impl AsRef<Path>) -> anyhow::Result<Vec<Label>> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| Label::parse(l).with_context(|| format!("{} line {}", path.display(), i + 1)))
        .collect()
}

pub fn write_labels(path: impl AsRef<Path>, labels: &[Label]) -> anyhow::Result<()> {
    let path = path.as_ref();
    let text: String = labels.iter().map(|l| l.format() + "\n").collect();
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

// ---------------------------------------------------------------- frame

/// The image size assumed when a frame has no image (the usual KITTI size).
pub const DEFAULT_IMAGE_SIZE: (u32, u32) = (1242, 375);

/// One KITTI frame from a `training/`-style folder.
#[derive(Clone, Debug)]
pub struct KittiFrame {
    pub id: String,
    pub points: Vec<Point>,
    pub calib: KittiCalib,
    /// Empty when the frame has no `label_2` file.
    pub labels: Vec<Label>,
    pub image_width: u32,
    pub image_height: u32,
}

impl KittiFrame {
    /// Load `velodyne/{id}.bin`, `calib/{id}.txt`, and when present
    /// `label_2/{id}.txt` and `image_2/{id}.png` under `root`. The image
    /// size is read from the PNG header; only when the PNG is absent is it
    /// assumed to be [`DEFAULT_IMAGE_SIZE`] (1242x375), which is right for
    /// most but not all KITTI frames (sizes vary by a few pixels per drive).
    pub fn load(root: &Path, id: &str) -> anyhow::Result<KittiFrame> {
        let velo = root.join("velodyne").join(format!("{id}.bin"));
        let points = read_velodyne(&velo).with_context(|| format!("reading {}", velo.display()))?;
        let calib = KittiCalib::read(root.join("calib").join(format!("{id}.txt")))?;
        let label_path = root.join("label_2").join(format!("{id}.txt"));
        let labels = if label_path.exists() { read_labels(&label_path)? } else { Vec::new() };
        let image_path = root.join("image_2").join(format!("{id}.png"));
        let (image_width, image_height) = if image_path.exists() {
            image::image_dimensions(&image_path).with_context(|| format!("reading {}", image_path.display()))?
        } else {
            DEFAULT_IMAGE_SIZE
        };
        Ok(KittiFrame { id: id.to_string(), points, calib, labels, image_width, image_height })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti/training");

    fn root() -> Option<&'static Path> {
        let p = Path::new(ROOT);
        if p.join("velodyne").is_dir() {
            Some(p)
        } else {
            eprintln!("skipping: KITTI frames not found at {ROOT}");
            None
        }
    }

    #[test]
    fn bytes_round_trip() {
        let pts = vec![[1.0, -2.5, 3.25, 0.5], [f32::MAX, 0.0, -0.0, 1e-30]];
        let b = points_to_bytes(&pts);
        assert_eq!(b.len(), 32);
        assert_eq!(&b[..4], &1.0f32.to_le_bytes());
        assert_eq!(points_from_bytes(&b), Some(pts));
        assert_eq!(points_from_bytes(&b[..31]), None);
        assert_eq!(points_from_bytes(&[]), Some(vec![]));
    }

    #[test]
    fn velodyne_files_round_trip_and_reject_odd_lengths() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        let pts = vec![[1.0, 2.0, 3.0, 0.25]; 3];
        write_velodyne(&p, &pts).unwrap();
        assert_eq!(read_velodyne(&p).unwrap(), pts);
        std::fs::write(&p, [0u8; 17]).unwrap();
        let e = read_velodyne(&p).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("17 bytes"));
        write_velodyne5(&p, &[[1.0, 2.0, 3.0, 4.0, 1.0]]).unwrap();
        assert_eq!(std::fs::read(&p).unwrap().len(), 20);
    }

    #[test]
    fn real_velodyne_counts() {
        let Some(root) = root() else { return };
        for (id, n) in [("000000", 115_384), ("000001", 120_268), ("000008", 17_238)] {
            let pts = read_velodyne(root.join("velodyne").join(format!("{id}.bin"))).unwrap();
            assert_eq!(pts.len(), n, "{id}");
            assert!(pts.iter().all(|p| p.iter().all(|v| v.is_finite())));
        }
    }

    #[test]
    fn real_calib_parses_and_round_trips() {
        let Some(root) = root() else { return };
        let c = KittiCalib::read(root.join("calib/000000.txt")).unwrap();
        assert_eq!(c.p2[0], 707.0493);
        assert_eq!(c.p2[3], 45.75831);
        assert_eq!(c.r0_rect[0], 0.9999128);
        assert_eq!(c.tr_velo_to_cam[11], -0.3321029);
        let text = c.to_text();
        assert!(text.starts_with("P0: 7.070493000000e+02 0.000000000000e+00"), "{text}");
        assert!(text.contains("\nP2: 7.070493000000e+02") && text.contains("-3.454157000000e-01"));
        assert!(text.contains("\nTr_imu_to_velo: "));
        assert_eq!(KittiCalib::parse(&text).unwrap(), c);
        let cal = c.to_calibration().unwrap();
        assert_eq!(cal.projection()[(0, 0)], 707.0493);
    }

    #[test]
    fn calib_errors_name_the_key() {
        assert_eq!(KittiCalib::parse("P2: 1 2 3\n").unwrap_err().field, "P2");
        let e = KittiCalib::parse("P2: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n").unwrap_err();
        assert_eq!(e.field, "Tr_velo_to_cam");
        let e = KittiCalib::parse("P2: 1 0 0 0 0 1 0 0 0 0 1 x\n").unwrap_err();
        assert!(e.message.contains("\"x\""));
        // Tracking-benchmark names are accepted.
        let c = KittiCalib::parse(
            "P2: 1 0 0 0 0 1 0 0 0 0 1 0\nR_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n",
        );
        assert!(c.is_ok());
    }

    #[test]
    fn sci_matches_printf() {
        assert_eq!(sci(707.0493), "7.070493000000e+02");
        assert_eq!(sci(-0.3454157), "-3.454157000000e-01");
        assert_eq!(sci(0.0), "0.000000000000e+00");
        assert_eq!(sci(1.5e-120), "1.500000000000e-120");
    }

    #[test]
    fn labels_parse_and_format() {
        let l =
            Label::parse("Car 0.88 3 -0.69 0.00 192.37 402.31 374.00 1.60 1.57 3.23 -2.70 1.74 3.68 -1.29").unwrap();
        assert_eq!(l.kind, "Car");
        assert_eq!((l.truncated, l.occluded, l.alpha), (0.88, 3, -0.69));
        assert_eq!(l.bbox, [0.0, 192.37, 402.31, 374.0]);
        assert_eq!(l.dims_hwl, [1.6, 1.57, 3.23]);
        assert_eq!(l.location, [-2.7, 1.74, 3.68]);
        assert_eq!((l.rotation_y, l.score), (-1.29, None));
        assert_eq!(Label::parse(&l.format()).unwrap(), l);
        let d =
            Label::parse("DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10 0.5").unwrap();
        assert!(d.is_dont_care());
        assert_eq!((d.occluded, d.score), (-1, Some(0.5)));
        assert_eq!(Label::parse(&d.format()).unwrap(), d);
        assert!(Label::parse("Car 0 0").is_err());
        assert_eq!(Label::parse("Car 0 0 0 1 2 3 4 1 1 1 0 0 nan 0").unwrap_err().field, "location[2]");
        assert_eq!(Label::parse("Car 0 0.5 0 1 2 3 4 1 1 1 0 0 5 0").unwrap_err().field, "occluded");
    }

    #[test]
    fn real_labels_and_frame_load() {
        let Some(root) = root() else { return };
        let labels = read_labels(root.join("label_2/000001.txt")).unwrap();
        let kinds: Vec<&str> = labels.iter().map(|l| l.kind.as_str()).collect();
        assert_eq!(kinds, ["Truck", "Car", "Cyclist", "DontCare", "DontCare", "DontCare", "DontCare"]);
        assert_eq!(labels[0].location, [0.47, 1.49, 69.44]);

        let f = KittiFrame::load(root, "000001").unwrap();
        assert_eq!((f.points.len(), f.labels.len()), (120_268, 7));
        let (w, h) = image::image_dimensions(root.join("image_2/000001.png")).unwrap();
        assert_eq!((f.image_width, f.image_height), (w, h));
        assert!((1200..1300).contains(&w) && (360..390).contains(&h), "{w}x{h}");
        assert!(KittiFrame::load(root, "999999").is_err());
    }

    #[test]
    fn labels_file_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.txt");
        let l = Label::parse("Pedestrian 0 1 0.3 10 20 30 40 1.8 0.6 0.9 1.5 1.6 12.25 0.1 0.875").unwrap();
        write_labels(&p, &[l.clone(), l.clone()]).unwrap();
        assert_eq!(read_labels(&p).unwrap(), vec![l.clone(), l]);
    }

    fn boxed(loc: [f64; 3], hwl: [f64; 3], ry: f64) -> Label {
        Label::upright("Car", loc, hwl, ry)
    }

    #[test]
    fn box_contains_hand_made_points() {
        // ry = 0: x in [-1, 3], y in [0.5, 2], z in [9.2, 10.8].
        let b = boxed([1.0, 2.0, 10.0], [1.5, 1.6, 4.0], 0.0);
        assert!(b.contains_camera_point([1.0, 1.0, 10.0], 0.0));
        assert!(b.contains_camera_point([2.9, 0.6, 10.7], 0.0));
        assert!(!b.contains_camera_point([3.1, 1.0, 10.0], 0.0));
        assert!(!b.contains_camera_point([1.0, 2.1, 10.0], 0.0)); // below the bottom (y down)
        assert!(!b.contains_camera_point([1.0, 0.4, 10.0], 0.0)); // above the top
        assert!(!b.contains_camera_point([1.0, 1.0, 10.9], 0.0));
        assert!(b.contains_camera_point([1.0, 1.0, 10.9], 0.15));
        assert!(!b.contains_camera_point([2.9, 1.0, 10.0], -0.2));

        // ry = pi/2: the length now runs along z: x in [0.2, 1.8], z in [8, 12].
        let r = boxed([1.0, 2.0, 10.0], [1.5, 1.6, 4.0], std::f64::consts::FRAC_PI_2);
        assert!(r.contains_camera_point([1.0, 1.0, 11.9], 0.0));
        assert!(r.contains_camera_point([1.7, 1.0, 8.1], 0.0));
        assert!(!r.contains_camera_point([2.5, 1.0, 10.0], 0.0));
        assert!(!r.contains_camera_point([1.0, 1.0, 12.1], 0.0));
    }

    #[test]
    fn corners_match_the_box() {
        let b = boxed([1.0, 2.0, 10.0], [1.5, 1.6, 4.0], 0.0);
        let c = b.corners_camera();
        assert_eq!(c[0], [3.0, 2.0, 10.8]);
        assert_eq!(c[6], [-1.0, 0.5, 9.2]);
        let r = boxed([-3.0, 1.7, 25.0], [1.5, 1.6, 4.0], 0.7);
        for p in r.corners_camera() {
            assert!(r.contains_camera_point(p, 1e-9) && !r.contains_camera_point(p, -1e-6), "{p:?}");
        }
        // Rotated front corner: x = l/2 along (cos ry, 0, -sin ry).
        let front = r.corners_camera()[0];
        let want =
            [-3.0 + 2.0 * 0.7f64.cos() + 0.8 * 0.7f64.sin(), 1.7, 25.0 - 2.0 * 0.7f64.sin() + 0.8 * 0.7f64.cos()];
        for k in 0..3 {
            assert!((front[k] - want[k]).abs() < 1e-12);
        }
    }
}

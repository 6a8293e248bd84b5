//! Per-stage timing of the pure-Rust preprocessing on frame-sized inputs:
//! a synthetic KITTI-like frame (~120k points, 12 objects) and, when present,
//! the real KITTI frames with their 2D label boxes as masks. Ignored by
//! default; run with
//! `cargo test --release -p wysiwyd-core --lib pipeline::baselines::bench -- --ignored --nocapture --test-threads=1`.

use crate::contract::{Caps, IFST_BINS, KDE_BANDWIDTH_M};
use crate::frame::Point;
use crate::geometry::{Calibration, KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM};
use crate::masks::Mask;
use crate::pipeline::baselines::{ipbasic::ipbasic, nearest::nearest};
use crate::pipeline::grid::{grid_vertices, lattice};
use crate::pipeline::{frustum, ifst_input, mesh, split, unproject};
use rand::{Rng, SeedableRng};
use std::time::Instant;

const W: u32 = 1242;
const H: u32 = 375;

fn kitti_calib() -> Calibration {
    Calibration::kitti(&KITTI_P2, &KITTI_R0_RECT, &KITTI_TR_VELO_TO_CAM).unwrap()
}

/// An ellipse inscribed in the box, like a segmentation mask.
fn ellipse_mask(x0: u32, y0: u32, w: u32, h: u32) -> Mask {
    let (a, b) = (w as f32 / 2.0, h as f32 / 2.0);
    let bits = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| {
            let (dx, dy) = ((x as f32 + 0.5 - a) / a, (y as f32 + 0.5 - b) / b);
            dx * dx + dy * dy <= 1.0
        })
        .collect();
    Mask { x0, y0, width: w, height: h, bits }
}

/// Box of the projected corners of a lidar-frame box, clipped to the image.
fn project_box(c: &Calibration, lo: [f32; 3], hi: [f32; 3]) -> Option<(u32, u32, u32, u32)> {
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for k in 0..8 {
        let p = [[lo[0], hi[0]][k & 1], [lo[1], hi[1]][(k >> 1) & 1], [lo[2], hi[2]][k >> 2]];
        let (u, v) = c.camera_to_pixel(c.lidar_to_camera(p))?;
        (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
    }
    let (u0, v0) = (u0.max(0.0) as u32, v0.max(0.0) as u32);
    let (u1, v1) = (u1.min(W as f64 - 1.0) as u32, v1.min(H as f64 - 1.0) as u32);
    (u1 > u0 && v1 > v0).then_some((u0, v0, u1 - u0 + 1, v1 - v0 + 1))
}

fn synthetic_frame() -> (Vec<Point>, Calibration, Vec<Mask>) {
    let calib = kitti_calib();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let mut points = Vec::with_capacity(120_000);
    let mut masks = Vec::new();
    for i in 0..12 {
        let d = 6.0 + 3.0 * i as f32;
        let y = ((i % 5) as f32 - 2.0) * 3.0;
        let (lo, hi) = ([d, y - 0.85, -1.73], [d + 4.0, y + 0.85, -0.23]);
        let n = (180_000.0 / (d * d)).min(6000.0) as usize;
        for _ in 0..n {
            // The visible faces: the near one (x = d) and the top.
            let p = if rng.random_bool(0.7) {
                [d + rng.random_range(0.0..0.05), rng.random_range(lo[1]..hi[1]), rng.random_range(lo[2]..hi[2])]
            } else {
                [rng.random_range(lo[0]..hi[0]), rng.random_range(lo[1]..hi[1]), hi[2] + rng.random_range(0.0..0.05)]
            };
            points.push([p[0], p[1], p[2], 0.3]);
        }
        if let Some((x0, y0, w, h)) = project_box(&calib, lo, hi) {
            masks.push(ellipse_mask(x0, y0, w, h));
        }
    }
    while points.len() < 120_000 {
        let az = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
        let r = if rng.random_bool(0.8) { rng.random_range(3.0..70.0f32) } else { rng.random_range(10.0..40.0) };
        let z = if rng.random_bool(0.8) { -1.73 + rng.random_range(-0.03..0.03) } else { rng.random_range(-1.7..3.0) };
        points.push([r * az.cos(), r * az.sin(), z, 0.1]);
    }
    (points, calib, masks)
}

/// On-CPU time of this thread in ns (/proc/thread-self/schedstat; it only
/// advances at scheduler ticks, so stages are timed over many repetitions).
fn cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat").ok()?.split_whitespace().next()?.parse().ok()
}

/// Mean (CPU ms, wall ms) of one run of `f`, over enough runs for 0.3 s.
fn time<T>(mut f: impl FnMut() -> T) -> (f64, f64) {
    let once = Instant::now();
    std::hint::black_box(f());
    let reps = (0.3 / once.elapsed().as_secs_f64().max(1e-6)).clamp(3.0, 2000.0) as usize;
    let (c0, w0) = (cpu_ns(), Instant::now());
    for _ in 0..reps {
        std::hint::black_box(f());
    }
    let wall = w0.elapsed().as_secs_f64() * 1e3 / reps as f64;
    let cpu = match (c0, cpu_ns()) {
        (Some(a), Some(b)) => b.saturating_sub(a) as f64 / 1e6 / reps as f64,
        _ => f64::NAN,
    };
    (cpu, wall)
}

fn report(name: &str, points: &[Point], calib: &Calibration, masks: &[Mask]) {
    println!("{name}: {} points, {} masks", points.len(), masks.len());
    let refs: Vec<&Mask> = masks.iter().collect();
    let frustums = frustum::gather(points, calib, W, H, &refs);
    let splits: Vec<split::Split> =
        frustums.iter().map(|f| split::split(&f.depths(), KDE_BANDWIDTH_M, IFST_BINS)).collect();
    let build_ifst = || -> Vec<ifst_input::IfstItem> {
        frustums
            .iter()
            .zip(&splits)
            .zip(masks)
            .map(|((f, sp), m)| ifst_input::build(f, sp, m, Caps::DEFAULT.ifst_points, (W, H)))
            .collect()
    };
    let items = build_ifst();
    // Pretend IFST keeps the points within 3 m of the median depth.
    let logits: Vec<Vec<f32>> = items.iter().map(|it| it.xyz.iter().map(|x| 0.375 - x[2].abs()).collect()).collect();
    let keep_all = || -> Vec<Vec<bool>> {
        items.iter().zip(&frustums).zip(&logits).map(|((it, f), l)| ifst_input::keep_mask(it, f, l)).collect()
    };
    let keeps = keep_all();
    type Kept = (Vec<[f32; 2]>, Vec<f32>, Vec<f32>);
    let kept: Vec<Kept> = frustums
        .iter()
        .zip(&splits)
        .zip(&keeps)
        .map(|((f, sp), k)| {
            let rows: Vec<usize> = (0..f.len()).filter(|&i| k[i]).collect();
            (
                rows.iter().map(|&i| f.pixel[i]).collect(),
                rows.iter().map(|&i| f.cam[i][2]).collect(),
                rows.iter().map(|&i| sp.kde[i]).collect(),
            )
        })
        .collect();
    let build_meshes = || -> Vec<Option<mesh::MeshItem>> {
        masks.iter().zip(&kept).map(|(m, (px, z, kde))| mesh::build(m, &lattice(m), px, z, kde)).collect()
    };
    let meshes = build_meshes();
    let outputs: Vec<Vec<f32>> = meshes.iter().map(|m| vec![0.1f32; m.as_ref().map_or(0, |m| m.v[2])]).collect();
    let unproject_all = || {
        let mut virtual_points = Vec::new();
        for (m, out) in meshes.iter().zip(&outputs) {
            if let Some(m) = m {
                virtual_points.extend(unproject::unproject(calib, &mesh::depths(m, out), 1.0));
            }
        }
        unproject::merge(points, &virtual_points)
    };

    for (i, ((f, m), mi)) in frustums.iter().zip(masks).zip(&meshes).enumerate() {
        let g = grid_vertices(m, Caps::DEFAULT.mdc_vertices);
        println!(
            "  instance {i:2}: box {:4}x{:3} mask px {:6} frustum {:5} kept {:5} stride {:2} V {:?} T {}",
            m.width,
            m.height,
            m.pixel_count(),
            f.len(),
            kept[i].0.len(),
            g.stride,
            mi.as_ref().map(|x| x.v),
            mi.as_ref().map_or(0, |x| x.t)
        );
    }
    let stages = [
        ("frustum", time(|| frustum::gather(points, calib, W, H, &refs))),
        (
            "split",
            time(|| frustums.iter().map(|f| split::split(&f.depths(), KDE_BANDWIDTH_M, IFST_BINS)).collect::<Vec<_>>()),
        ),
        ("ifst_input", time(build_ifst)),
        ("keep_mask", time(keep_all)),
        ("mesh", time(build_meshes)),
        ("unproject+merge", time(unproject_all)),
        ("nearest", time(|| frustums.iter().zip(masks).map(|(f, m)| nearest(&lattice(m), f).len()).sum::<usize>())),
        ("ipbasic", time(|| frustums.iter().zip(masks).map(|(f, m)| ipbasic(m, &lattice(m), f).len()).sum::<usize>())),
    ];
    let mut total = (0.0, 0.0);
    for (i, (label, (cpu, wall))) in stages.iter().enumerate() {
        if i < 6 {
            total = (total.0 + cpu, total.1 + wall);
        }
        println!("  {label:16} cpu {cpu:8.3} ms   wall {wall:8.3} ms");
    }
    println!(
        "  {:16} cpu {:8.3} ms   wall {:8.3} ms  (frustum..unproject, all instances)",
        "wysiwyd prep", total.0, total.1
    );
}

#[test]
#[ignore = "timing; run in release with --ignored --nocapture"]
fn bench_synthetic_frame() {
    let (points, calib, masks) = synthetic_frame();
    report("synthetic", &points, &calib, &masks);
}

fn read_kitti(dir: &str, id: &str) -> Option<(Vec<Point>, Calibration, Vec<Mask>)> {
    let bin = std::fs::read(format!("{dir}/velodyne/{id}.bin")).ok()?;
    let points: Vec<Point> = bin
        .chunks_exact(16)
        .map(|c| std::array::from_fn(|k| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]])))
        .collect();
    let calib_txt = std::fs::read_to_string(format!("{dir}/calib/{id}.txt")).ok()?;
    let row = |key: &str| -> Option<Vec<f64>> {
        let line = calib_txt.lines().find(|l| l.starts_with(key))?;
        line.split_whitespace().skip(1).map(|v| v.parse().ok()).collect()
    };
    let calib = Calibration::kitti(&row("P2:")?, &row("R0_rect:")?, &row("Tr_velo_to_cam:")?).ok()?;
    let labels = std::fs::read_to_string(format!("{dir}/label_2/{id}.txt")).ok()?;
    let masks = labels
        .lines()
        .filter(|l| !l.starts_with("DontCare"))
        .filter_map(|l| {
            let f: Vec<f32> = l.split_whitespace().skip(4).take(4).filter_map(|v| v.parse().ok()).collect();
            let (x0, y0) = (f.first()?.max(0.0) as u32, f.get(1)?.max(0.0) as u32);
            let (x1, y1) = (f.get(2)?.min(W as f32 - 1.0) as u32, f.get(3)?.min(H as f32 - 1.0) as u32);
            (x1 > x0 && y1 > y0).then(|| ellipse_mask(x0, y0, x1 - x0 + 1, y1 - y0 + 1))
        })
        .collect();
    Some((points, calib, masks))
}

#[test]
#[ignore = "timing; run in release with --ignored --nocapture"]
fn bench_kitti_frames() {
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti/training");
    let dir = std::env::var("KITTI_DIR").unwrap_or_else(|_| default.to_string());
    let dir = dir.as_str();
    for id in ["000000", "000001", "000008"] {
        match read_kitti(dir, id) {
            Some((points, calib, masks)) => report(&format!("kitti {id}"), &points, &calib, &masks),
            None => println!("kitti {id}: not found under {dir}, skipped"),
        }
    }
}

//! The synthetic data generator end to end: the reference frame's content,
//! determinism, the files written, and that the lidar and the dense depth
//! agree on the objects.

use std::path::Path;
use wysiwyd_core::geometry::kitti::{points_from_bytes, read_labels, KittiCalib};
use wysiwyd_core::sources::coco::read_coco;
use wysiwyd_data::synth::{
    generate_frame, reference_frame, write_dataset, write_reference, Split, SynthConfig, SynthFrame,
};

fn summary(f: &SynthFrame) -> String {
    let mut s =
        format!("frame {} seed {:#x}: {} points, {} instances\n", f.id, f.seed, f.points.len(), f.instances.len());
    for i in &f.instances {
        s += &format!(
            "  #{} {:?} px {} noisy {} vis {:.2} occ {} trunc {:.2} z {:.1} defect {:?}\n",
            i.id,
            i.class,
            i.clean.pixel_count(),
            i.noisy.pixel_count(),
            i.visible_fraction,
            i.occlusion,
            i.truncation,
            i.label.location[2],
            i.defect
        );
    }
    s
}

#[test]
fn reference_frame_counts_are_in_range() {
    let t = std::time::Instant::now();
    let f = reference_frame();
    println!("{}generated in {:.2?} (test profile)", summary(&f), t.elapsed());
    assert!(f.points.len() > 100_000 && f.points.len() < 140_000, "{}", f.points.len());
    assert!(f.instances.len() >= 10 && f.instances.len() <= 14, "{}", f.instances.len());
    let classes: Vec<&str> = f.instances.iter().map(|i| i.class.name()).collect();
    for c in ["Car", "Pedestrian", "Cyclist"] {
        assert!(classes.contains(&c), "{c} missing from {classes:?}");
    }
    assert!(f.instances.iter().any(|i| i.occlusion > 0), "no occluded instance");
    for i in &f.instances {
        let z = i.label.location[2];
        assert!((4.0..=62.0).contains(&z), "instance {} at {z} m", i.id);
    }
    assert_eq!(f.points.len(), f.point_instance.len());
    // Every point lies within the lidar's range.
    assert!(f.points.iter().all(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() <= 120.5));
    // Intensities in [0, 1].
    assert!(f.points.iter().all(|p| (0.0..=1.0).contains(&p[3])));
}

#[test]
fn lidar_depth_agrees_with_dense_depth_on_objects() {
    let f = reference_frame();
    let mut diffs = Vec::new();
    for (p, inst) in f.points.iter().zip(&f.point_instance) {
        if *inst == 0 {
            continue;
        }
        let Some(obj) = f.instances.iter().find(|i| i.id == u32::from(*inst)) else { continue };
        let cam = f.calibration.lidar_to_camera([p[0], p[1], p[2]]);
        let Some((u, v)) = f.calibration.camera_to_pixel(cam) else { continue };
        let (x, y) = (u.floor(), v.floor());
        if x < 0.0 || y < 0.0 || x >= f.image_w as f64 || y >= f.image_h as f64 {
            continue;
        }
        // Only points whose pixel the camera sees as the same object (the
        // camera sits 0.27 m ahead of the lidar, so a few points it cannot see).
        let Some(d) = obj.depth_at(x as u32, y as u32) else { continue };
        let full = f.depth[y as usize * f.image_w as usize + x as usize];
        assert_eq!(d, full);
        diffs.push((cam[2] - f64::from(d)).abs());
    }
    assert!(diffs.len() > 1000, "{} points compared", diffs.len());
    diffs.sort_by(f64::total_cmp);
    let median = diffs[diffs.len() / 2];
    let p90 = diffs[diffs.len() * 9 / 10];
    println!("{} object points: |lidar z - dense depth| median {median:.4} m, p90 {p90:.4} m", diffs.len());
    assert!(median < 0.03, "median {median}");
    assert!(p90 < 0.08, "p90 {p90}");
}

#[test]
fn thread_count_does_not_change_the_frame() {
    use wysiwyd_data::synth::{generate_frame_with, FrameOptions};
    let one = generate_frame_with(3, 1, Split::Train, &FrameOptions { image: false, threads: 1 });
    let four = generate_frame_with(3, 1, Split::Train, &FrameOptions { image: false, threads: 4 });
    assert_eq!(one.points, four.points);
    assert_eq!(one.point_instance, four.point_instance);
    assert_eq!(one.depth, four.depth);
    assert_eq!(one.labels, four.labels);
    assert_eq!(one.instances.len(), four.instances.len());
    for (a, b) in one.instances.iter().zip(&four.instances) {
        assert_eq!((&a.clean, &a.noisy, a.score), (&b.clean, &b.noisy, b.score));
    }
}

fn read_all(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_different_seed_different_frames() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    let cfg = SynthConfig { frames: 2, seed: 7, split: Split::Train, images: false, jobs: 2 };
    write_dataset(a.path(), &cfg).unwrap();
    write_dataset(b.path(), &SynthConfig { jobs: 1, ..cfg.clone() }).unwrap();
    write_dataset(c.path(), &SynthConfig { seed: 8, ..cfg.clone() }).unwrap();
    let (fa, fb, fc) = (read_all(a.path()), read_all(b.path()), read_all(c.path()));
    assert_eq!(fa.len(), 1 + 2 * 7);
    assert!(fa == fb, "same seed gave different bytes");
    let bin = |f: &[(String, Vec<u8>)]| f.iter().find(|(n, _)| n.ends_with("velodyne/000000.bin")).unwrap().1.clone();
    assert_ne!(bin(&fa), bin(&fc));
    // Another split with the same seed is another frame too.
    let t0 = generate_frame(7, 0, Split::Test);
    let v0 = generate_frame(7, 0, Split::Train);
    assert_ne!(t0.seed, v0.seed);
    assert_ne!(t0.points.len(), v0.points.len());
}

#[test]
fn written_files_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    write_reference(dir.path()).unwrap();
    let f = reference_frame();
    let root = dir.path();
    // Lidar.
    let bytes = std::fs::read(root.join("velodyne/000000.bin")).unwrap();
    assert_eq!(points_from_bytes(&bytes).unwrap(), f.points);
    let ids = std::fs::read(root.join("velodyne_instance/000000.bin")).unwrap();
    assert_eq!(ids.len(), 2 * f.points.len());
    // Calibration and labels.
    let calib = KittiCalib::read(root.join("calib/000000.txt")).unwrap();
    assert_eq!(calib, f.calib);
    let labels = read_labels(root.join("label_2/000000.txt")).unwrap();
    assert_eq!(labels, f.labels);
    // COCO masks: both segmentations decode back to the frame's masks.
    let coco = read_coco(root.join("masks/000000.json")).unwrap();
    assert_eq!(coco.images[0].file_name, "000000.png");
    assert_eq!(coco.annotations.len(), f.instances.len());
    for (a, inst) in coco.annotations.iter().zip(&f.instances) {
        assert_eq!(a.id, u64::from(inst.id));
        assert_eq!(a.segmentation.decode(f.image_w, f.image_h).unwrap(), inst.noisy);
        assert_eq!(a.clean_segmentation.as_ref().unwrap().decode(f.image_w, f.image_h).unwrap(), inst.clean);
        let name = &coco.categories.iter().find(|c| c.id == a.category_id).unwrap().name;
        assert_eq!(name, inst.class.name());
    }
    // Depth and instance PNGs.
    let depth = image::open(root.join("depth_2/000000.png")).unwrap().into_luma16();
    let inst = image::open(root.join("instance_2/000000.png")).unwrap().into_luma16();
    assert_eq!(depth.dimensions(), (f.image_w, f.image_h));
    for i in &f.instances {
        for (x, y) in i.clean.pixels().step_by(7) {
            let d = f64::from(depth.get_pixel(x, y).0[0]) / 256.0;
            assert!((d - f64::from(i.depth_at(x, y).unwrap())).abs() <= 0.5 / 256.0 + 1e-6);
            assert_eq!(u32::from(inst.get_pixel(x, y).0[0]), i.id);
        }
    }
    let labelled = inst.pixels().filter(|p| p.0[0] > 0).count();
    assert_eq!(labelled, f.instances.iter().map(|i| i.clean.pixel_count()).sum::<usize>());
    assert!(root.join("image_2/000000.png").exists());
    let manifest = std::fs::read_to_string(root.join("synth.json")).unwrap();
    assert!(manifest.contains("\"reference\": true"), "{manifest}");
}

#[test]
fn random_frames_look_like_kitti() {
    for i in 0..3 {
        let f = generate_frame(1, i, Split::Val);
        println!("{}", summary(&f));
        assert!(f.points.len() > 60_000 && f.points.len() < 160_000, "{}", f.points.len());
        assert!(!f.instances.is_empty());
        for inst in &f.instances {
            assert!(inst.clean.pixel_count() >= 25);
            assert!(!inst.noisy.is_empty());
            assert!(inst.depth.iter().all(|d| *d >= 0.0 && d.is_finite()));
        }
    }
}

/// Writes the reference frame and three val frames (with images) to
/// `$WYSIWYD_SYNTH_DUMP` for inspection: `cargo test --test synth dump -- --ignored`.
#[test]
#[ignore = "writes to $WYSIWYD_SYNTH_DUMP for inspection"]
fn dump() {
    let Ok(dir) = std::env::var("WYSIWYD_SYNTH_DUMP") else {
        println!("set WYSIWYD_SYNTH_DUMP to a folder");
        return;
    };
    let dir = Path::new(&dir);
    write_reference(&dir.join("reference")).unwrap();
    let cfg = SynthConfig { frames: 3, seed: 1, split: Split::Val, images: true, jobs: 0 };
    write_dataset(&dir.join("val"), &cfg).unwrap();
}

/// An overlay for eyes: the rendering darkened, clean masks green, noisy-mask
/// pixels outside the clean mask red, clean pixels the noisy mask missed
/// blue, lidar points yellow (object) or white (background).
#[test]
#[ignore = "writes to $WYSIWYD_SYNTH_DUMP for inspection"]
fn dump_overlay() {
    let Ok(dir) = std::env::var("WYSIWYD_SYNTH_DUMP") else { return };
    let f = wysiwyd_data::synth::reference::reference_frame_with(&wysiwyd_data::synth::FrameOptions {
        image: true,
        threads: 0,
    });
    let (w, h) = (f.image_w, f.image_h);
    let mut img = image::RgbImage::from_raw(w, h, f.image.clone().unwrap()).unwrap();
    for p in img.pixels_mut() {
        p.0 = p.0.map(|c| c / 3);
    }
    for inst in &f.instances {
        for (x, y) in inst.clean.pixels() {
            let c = if inst.noisy.contains(x.into(), y.into()) { [40, 160, 40] } else { [40, 40, 220] };
            img.put_pixel(x, y, image::Rgb(c));
        }
        for (x, y) in inst.noisy.pixels() {
            if !inst.clean.contains(x.into(), y.into()) {
                img.put_pixel(x, y, image::Rgb([220, 40, 40]));
            }
        }
    }
    for (p, id) in f.points.iter().zip(&f.point_instance) {
        let cam = f.calibration.lidar_to_camera([p[0], p[1], p[2]]);
        if let Some((u, v)) = f.calibration.camera_to_pixel(cam) {
            if u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64 {
                let c = if *id > 0 { [255, 230, 0] } else { [200, 200, 200] };
                img.put_pixel(u as u32, v as u32, image::Rgb(c));
            }
        }
    }
    img.save(Path::new(&dir).join("reference_overlay.png")).unwrap();
}

/// CPU time of this thread (immune to other processes' load), from /proc.
fn thread_cpu() -> std::time::Duration {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    let ns: u64 = text.split_whitespace().next().and_then(|t| t.parse().ok()).unwrap_or(0);
    std::time::Duration::from_nanos(ns)
}

/// Stage timings of the reference frame: `cargo test --release --test synth stage_timings -- --ignored --nocapture`.
#[test]
#[ignore = "timing"]
fn stage_timings() {
    use rand::SeedableRng;
    use std::time::Instant;
    use wysiwyd_data::synth::{camera, lidar, reference};
    let t = Instant::now();
    let layout = reference::reference_layout();
    let t_layout = t.elapsed();
    let t = Instant::now();
    let scene = layout.build();
    let t_build = t.elapsed();
    let t = Instant::now();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let s = lidar::scan(&scene, &lidar::LidarModel::hdl64e(), &mut rng);
    let t_scan = t.elapsed();
    let cam = camera::Camera::kitti().unwrap();
    let mut hits = camera::PixelHits::new(cam.width, cam.height);
    let t = Instant::now();
    hits.cast_box(
        &scene,
        &cam,
        &wysiwyd_core::masks::PixelBox { x_min: 0, y_min: 0, x_max: cam.width, y_max: cam.height },
    );
    let t_image = t.elapsed();
    let opts1 = wysiwyd_data::synth::FrameOptions { image: false, threads: 1 };
    let (mut t_frame, mut c_frame, mut t_all) =
        (std::time::Duration::MAX, std::time::Duration::MAX, std::time::Duration::MAX);
    let mut f = reference_frame();
    for _ in 0..3 {
        let t = Instant::now();
        let c = thread_cpu();
        f = reference::reference_frame_with(&opts1);
        t_frame = t_frame.min(t.elapsed());
        c_frame = c_frame.min(thread_cpu() - c);
        let t = Instant::now();
        let _ = reference_frame();
        t_all = t_all.min(t.elapsed());
    }
    println!(
        "layout {t_layout:.2?}, build {t_build:.2?} ({} parts), lidar {t_scan:.2?} ({} points), full image cast {t_image:.2?}, whole frame on 1 thread {t_frame:.2?} wall, {c_frame:.2?} cpu; on {} threads {t_all:.2?} wall ({} instances) (best of 3)",
        scene.parts.len(),
        s.points.len(),
        wysiwyd_data::synth::par::default_threads(),
        f.instances.len()
    );
}

/// Every camera ray pointing 6 degrees or more below the horizon meets the
/// ground or something on it (no falling through ground-tile seams), and
/// ground hits carry the ground's normal.
#[test]
fn no_ray_below_the_horizon_escapes() {
    use wysiwyd_data::synth::{camera, layout, scene::Owner, seeds};
    let cam = camera::Camera::kitti().unwrap();
    for index in 0..3 {
        let fs = seeds::frame_seed(Split::Val, 1, index);
        let scene = layout::random_layout(&mut seeds::stream(fs, seeds::STREAM_LAYOUT)).build();
        let (mut rays, mut ground) = (0, 0);
        for v in (250..375u32).step_by(2) {
            for u in 0..cam.width {
                let ray = cam.ray(u as f64 + 0.5, v as f64 + 0.5);
                let hit =
                    scene.cast(&ray, 200.0).unwrap_or_else(|| panic!("frame {index}: pixel ({u}, {v}) saw nothing"));
                rays += 1;
                if hit.owner == Owner::Ground {
                    ground += 1;
                    assert!(hit.normal.z > 0.95, "frame {index}: ({u}, {v}) ground normal {:?}", hit.normal);
                }
            }
        }
        assert!(ground > rays / 10, "{ground} of {rays}");
    }
}

/// Point statistics next to KITTI frame 000000's (when the data is there):
/// count, share in the front quadrant, points beyond 40 m, intensity quantiles.
#[test]
fn point_statistics_are_kitti_like() {
    fn stats(pts: &[[f32; 4]]) -> (usize, usize, usize, [f32; 3]) {
        let far = pts.iter().filter(|p| (p[0] * p[0] + p[1] * p[1]).sqrt() > 40.0).count();
        let front = pts.iter().filter(|p| p[0] > 0.0 && p[1].abs() < p[0]).count();
        let mut is: Vec<f32> = pts.iter().map(|p| p[3]).collect();
        is.sort_by(f32::total_cmp);
        (pts.len(), front, far, [is[is.len() / 10], is[is.len() / 2], is[is.len() * 9 / 10]])
    }
    let f = reference_frame();
    let ours = stats(&f.points);
    println!("synthetic reference: points, front quadrant, beyond 40 m, intensity p10/p50/p90 = {ours:?}");
    let (n, front, far, [_, p50, p90]) = ours;
    assert!(front * 5 > n && front * 3 < n, "front share {front} of {n}");
    assert!(far > 500, "{far} points beyond 40 m");
    assert!((0.2..0.4).contains(&p50) && p90 < 0.6, "intensity {p50} {p90}");
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti/training/velodyne/000000.bin");
    match std::fs::read(path) {
        Ok(b) => println!("KITTI 000000: {:?}", stats(&points_from_bytes(&b).unwrap())),
        Err(_) => println!("KITTI frame not found at {path}; comparison skipped"),
    }
}

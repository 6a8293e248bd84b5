//! `wysiwyd densify` as a user runs it: the real binary on a real KITTI frame
//! with masks derived from its labelled boxes, writing a .bin that a KITTI
//! reader (OpenPCDet, mmdetection3d) takes unchanged.

use std::path::PathBuf;
use std::process::Command;

fn kitti_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti/training"));
    if dir.join("velodyne/000001.bin").exists() {
        Some(dir)
    } else {
        eprintln!("skipping: the shared KITTI frames are not at {}", dir.display());
        None
    }
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd")).args(args).env("RUST_LOG", "warn").output();
    let out = out.unwrap_or_else(|e| panic!("cannot run wysiwyd: {e}"));
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn densify_writes_original_plus_virtual_points() {
    let Some(kitti) = kitti_dir() else { return };
    let tmp = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    for (method, flag) in [("wysiwyd", false), ("nearest", true), ("ipbasic", false)] {
        let out = tmp.path().join(format!("{method}.bin"));
        let mut args = vec![
            "densify",
            "--kitti",
            kitti.to_str().unwrap_or_default(),
            "--frame",
            "000001",
            "--masks-from-boxes",
            "--method",
            method,
            "--out",
            out.to_str().unwrap_or_default(),
        ];
        if flag {
            args.push("--flag-channel");
        }
        let (ok, stdout, stderr) = run(&args);
        assert!(ok, "densify --method {method} failed:\n{stdout}\n{stderr}");
        // The instance table names the three labelled objects, and the timings are printed.
        for needle in ["Truck", "Car", "Cyclist", "frustum", "total", "120268 real"] {
            assert!(stdout.contains(needle), "{needle:?} missing from:\n{stdout}");
        }
        let bytes = std::fs::read(&out).unwrap_or_else(|e| panic!("{e}"));
        let channels = if flag { 5 } else { 4 };
        assert_eq!(bytes.len() % (4 * channels), 0);
        let n = bytes.len() / (4 * channels);
        assert!(n > 120_268, "{method}: {n} points, expected the 120268 originals plus virtual points");
        let floats: Vec<f32> = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        // The original points come first, unchanged: compare with the input file.
        let input = std::fs::read(kitti.join("velodyne/000001.bin")).unwrap_or_else(|e| panic!("{e}"));
        let first: Vec<f32> =
            input.chunks_exact(4).take(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        assert_eq!(&floats[..4], &first[..]);
        // Virtual points are finite and in front of the car (positive lidar x).
        for p in floats.chunks_exact(channels).skip(120_268) {
            assert!(p.iter().all(|v| v.is_finite()));
            assert!(p[0] > 0.0, "{method}: virtual point behind the sensor: {p:?}");
            if flag {
                assert_eq!(p[4], 1.0);
            }
        }
    }
}

#[test]
fn densify_explains_bad_arguments() {
    let (ok, _, stderr) = run(&["densify", "--out", "/tmp/never.bin"]);
    assert!(!ok);
    assert!(stderr.contains("--reference") || stderr.contains("--kitti"), "{stderr}");
    let Some(kitti) = kitti_dir() else { return };
    let k = kitti.to_str().unwrap_or_default();
    let (ok, _, stderr) = run(&["densify", "--kitti", k, "--frame", "000001", "--out", "/tmp/never.bin"]);
    assert!(!ok);
    assert!(stderr.contains("--masks"), "{stderr}");
    let (ok, _, stderr) = run(&[
        "densify",
        "--kitti",
        k,
        "--frame",
        "000001",
        "--masks-from-boxes",
        "--method",
        "magic",
        "--out",
        "/tmp/x.bin",
    ]);
    assert!(!ok);
    assert!(stderr.contains("unknown --method"), "{stderr}");
}

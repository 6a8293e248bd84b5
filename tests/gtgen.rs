//! `wysiwyd gtgen` as a user runs it: on synthetic frames (where the exact
//! truth is known, so its error can be bounded) and on the shared KITTI
//! frames with box-derived masks; its output read back by eval's loader.

use std::path::Path;
use std::process::Command;
use wysiwyd_data::eval::load_synth_frame;
use wysiwyd_data::synth::{write_dataset, Split, SynthConfig};
mod common;
use common::kitti_dir;

fn wysiwyd(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd")).args(args).env("RUST_LOG", "warn").output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "wysiwyd {args:?} failed:\n{stdout}\n{stderr}");
    stdout.into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn gtgen_on_synthetic_frames_is_close_to_the_exact_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    write_dataset(&data, &SynthConfig { frames: 2, seed: 11, split: Split::Test, images: false, jobs: 0 }).unwrap();
    let out = tmp.path().join("gt");
    let report = tmp.path().join("score.json");
    let masks = data.join("masks");
    let stdout = wysiwyd(&[
        "gtgen",
        "--kitti",
        s(&data),
        "--masks",
        s(&masks),
        "--clean-masks",
        "--out",
        s(&out),
        "--score-against",
        s(&data),
        "--json",
        s(&report),
    ]);
    assert!(stdout.contains("gtgen depth vs exact truth"), "{stdout}");
    let r = json(&report);
    let all = &r["groups"]["overall"];
    let (mae, coverage, over) =
        (all["mae_m"].as_f64().unwrap(), all["coverage"].as_f64().unwrap(), all["over_1m"].as_f64().unwrap());
    println!("{stdout}");
    // Bounds well above what it reaches (about 0.17 m MAE, 100 % coverage on clean masks) and
    // far below what a wrong frame or a mirrored-the-wrong-way shape gives (metres).
    assert!(mae < 0.4, "MAE {mae}");
    assert!(coverage > 0.95, "coverage {coverage}");
    assert!(over < 0.05, "share over 1 m {over}");
    assert!(r["counts"]["with_truth"].as_u64().unwrap() > 5);

    // Eval's loader reads the output as a synthetic-layout folder: same points, ids = label line + 1.
    let frame = load_synth_frame(&out, "000000").unwrap();
    let truth = frame.truth.as_ref().unwrap();
    assert!(!frame.instances.is_empty());
    assert!(truth.depth.iter().filter(|d| **d > 0.0).count() > 1000);
    let original = load_synth_frame(&data, "000000").unwrap();
    assert_eq!(frame.points, original.points);
    for inst in &frame.instances {
        assert_eq!(inst.label, original.instances.iter().find(|o| o.id == inst.id).unwrap().label);
    }
    // Per-point instance ids agree with the generator's on most of the object points.
    let pi = &truth.point_instance;
    let ours = pi.iter().filter(|v| **v > 0).count();
    let agree =
        pi.iter().zip(&original.truth.as_ref().unwrap().point_instance).filter(|(a, b)| **a > 0 && a == b).count();
    assert!(ours > 100 && agree as f64 > 0.8 * ours as f64, "{agree} of {ours}");

    // The ablations run and mirror-only / no-expansion change the result.
    let no_alpha = tmp.path().join("no_alpha.json");
    wysiwyd(&[
        "gtgen",
        "--kitti",
        s(&data),
        "--masks",
        s(&masks),
        "--clean-masks",
        "--out",
        s(&tmp.path().join("gt2")),
        "--no-donor",
        "--alpha-scale",
        "0",
        "--score-against",
        s(&data),
        "--json",
        s(&no_alpha),
    ]);
    let b = json(&no_alpha);
    assert_eq!(b["counts"]["donor_used"].as_u64(), Some(0));
    assert!(b["groups"]["overall"]["coverage"].as_f64().unwrap() < coverage);
}

#[test]
fn gtgen_on_kitti_with_box_masks() {
    let Some(kitti) = kitti_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("gt");
    let stdout = wysiwyd(&["gtgen", "--kitti", s(&kitti), "--masks-from-boxes", "--out", s(&out)]);
    println!("{stdout}");
    let m = json(&out.join("gtgen.json"));
    let c = &m["counts"];
    assert_eq!(c["frames"].as_u64(), Some(3));
    assert!(c["with_truth"].as_u64().unwrap() >= 3, "{c}");
    for id in ["000000", "000001", "000008"] {
        let f = load_synth_frame(&out, id).unwrap();
        let truth = f.truth.as_ref().unwrap();
        // Every depth is positive and within the labelled objects' range.
        let depths: Vec<f32> = truth.depth.iter().copied().filter(|d| *d > 0.0).collect();
        assert!(!depths.is_empty(), "{id}");
        let far = f.instances.iter().map(|i| i.label.location[2]).fold(0.0, f64::max) + 5.0;
        assert!(depths.iter().all(|d| f64::from(*d) < far), "{id}");
        assert!(truth.point_instance.iter().any(|v| *v > 0), "{id}");
    }
}

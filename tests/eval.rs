//! `wysiwyd eval` end to end: a tiny synthetic dataset written to a temp
//! dir (scored by an oracle in process, then by the binary with every method
//! and both mask kinds), and the leave-out test on the real KITTI frames.

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use wysiwyd_core::frame::{InstanceResult, Method};
use wysiwyd_core::pipeline::frustum;
use wysiwyd_data::eval::score::{score_instance, FrameInput, InstanceInput};
use wysiwyd_data::eval::{load_synth_frame, MaskChoice};
use wysiwyd_data::synth::{write_dataset, Split, SynthConfig};

const KITTI_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/kitti/training");

fn eval_bin(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd"))
        .arg("eval")
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run wysiwyd eval");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "wysiwyd eval {args:?} failed:\n{stdout}\n{stderr}");
    println!("{stdout}");
    stdout
}

fn f(v: &Value, path: &str) -> Option<f64> {
    path.split('.').try_fold(v, |v, k| v.get(k)).and_then(Value::as_f64)
}

fn share(v: &Value, path: &str) {
    if let Some(x) = f(v, path) {
        assert!((0.0..=1.0).contains(&x), "{path} = {x}");
    }
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The dense-truth checks every (method, masks) record must pass.
fn check_dense_record(r: &Value) {
    let (method, masks) = (r["method"].as_str().unwrap(), r["masks"].as_str().unwrap());
    assert_eq!(r["frames"], 2);
    assert!(r["served_by"].as_str().unwrap().starts_with("wysiwyd-v1"));
    let o = &r["overall"];
    let inst = o["instances"].as_u64().unwrap();
    assert!(inst > 0, "{method}/{masks}: no instances");
    for g in ["by_class", "by_distance", "by_occlusion"] {
        let groups = r[g].as_object().unwrap();
        let sum: u64 = groups.values().map(|v| v["instances"].as_u64().unwrap()).sum();
        assert_eq!(sum, inst, "{method}/{masks} {g}");
        for v in groups.values() {
            for p in ["segmentation.miou", "segmentation.precision", "segmentation.recall", "depth.in_box_share"] {
                share(v, p);
            }
        }
    }
    assert!(r["by_distance"].as_object().unwrap().keys().all(|k| ["0-20m", "20-40m", "40m+"].contains(&k.as_str())));
    assert!(r["by_occlusion"].as_object().unwrap().keys().all(|k| ["0", "1", "2"].contains(&k.as_str())));
    for p in [
        "segmentation.miou",
        "segmentation.iou_foreground",
        "segmentation.iou_background",
        "segmentation.precision",
        "segmentation.recall",
        "depth.with_truth.leak_rate",
        "depth.boundary.leak_rate",
        "depth.no_truth_share",
        "depth.in_box_share",
    ] {
        share(o, p);
    }
    let seg = &o["segmentation"];
    assert!(seg["frustum_points"].as_u64().unwrap() > 0);
    assert!(seg["miou"].is_number(), "{method}/{masks}: no mIoU");
    if method != "wysiwyd" {
        // Geometric methods keep every frustum point.
        assert_eq!(f(o, "segmentation.recall"), Some(1.0), "{method}/{masks}");
        assert_eq!(seg["kept_points"], seg["frustum_points"]);
    }
    let d = &o["depth"];
    let (mae, rmse) = (f(d, "with_truth.mae_m").unwrap(), f(d, "with_truth.rmse_m").unwrap());
    assert!(mae >= 0.0 && rmse >= mae && rmse.is_finite(), "{method}/{masks}: MAE {mae} RMSE {rmse}");
    let vp = d["virtual_points"].as_u64().unwrap();
    let with = d["with_truth"]["points"].as_u64().unwrap();
    let none = d["no_truth_points"].as_u64().unwrap();
    assert!(vp > 0 && with + none == vp, "{method}/{masks}: {with} + {none} != {vp}");
    assert!(d["boundary"]["points"].as_u64().unwrap() <= with);
    if masks == "clean" {
        // Virtual points on clean-mask pixels all project back onto the clean mask.
        assert_eq!(none, 0, "{method}/clean: {none} virtual points off the clean mask");
    }
    if method != "wysiwyd" {
        // Lidar-derived depth on the object is not wildly off (the models may be untrained; the baselines are not).
        assert!(mae < 3.0, "{method}/{masks}: MAE {mae}");
    }
    check_error_split(o, method, masks, mae, with);
}

/// Every instance is in one bucket, the buckets' points are the group's, and
/// their contributions add up to its MAE; only the learned path falls back.
fn check_error_split(o: &Value, method: &str, masks: &str, mae: f64, with_truth: u64) {
    let buckets = o["error_split"]["buckets"].as_object().unwrap();
    let names: Vec<&str> = buckets.keys().map(String::as_str).collect();
    assert_eq!(names, ["fallback", "kept_background", "lost_foreground", "well_segmented"]);
    let sum = |k: &str| buckets.values().map(|b| b[k].as_u64().unwrap()).sum::<u64>();
    assert_eq!(sum("instances"), o["instances"].as_u64().unwrap(), "{method}/{masks}");
    assert_eq!(sum("points"), with_truth, "{method}/{masks}");
    let parts: f64 = buckets.values().filter_map(|b| b["mae_contribution_m"].as_f64()).sum();
    assert!((parts - mae).abs() < 1e-9, "{method}/{masks}: contributions {parts} != MAE {mae}");
    let fallbacks = o["fallbacks"].as_u64().unwrap();
    assert_eq!(buckets["fallback"]["instances"].as_u64().unwrap(), fallbacks);
    let hist: u64 =
        o["error_split"]["fallback_kept_points"].as_object().unwrap().values().filter_map(Value::as_u64).sum();
    assert_eq!(hist, fallbacks, "{method}/{masks}: kept-points histogram");
    let abstained = o["abstained_instances"].as_u64().unwrap();
    for key in ["abstained_kept_points", "abstained_foreground_points"] {
        let hist: u64 = o["error_split"][key].as_object().unwrap().values().filter_map(Value::as_u64).sum();
        assert_eq!(hist, abstained, "{method}/{masks}: {key}");
    }
    if method != "wysiwyd" {
        assert_eq!(fallbacks, 0, "{method}/{masks}");
    }
}

#[test]
fn synthetic_dataset_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    let t = std::time::Instant::now();
    write_dataset(&data, &SynthConfig { frames: 2, seed: 5, split: Split::Test, images: false, jobs: 0 }).unwrap();
    println!("wrote 2 synthetic frames in {:.1?}", t.elapsed());

    // Oracle: virtual points at every clean-mask pixel with the truth depth
    // score (almost) zero error, no bleeding, and sit inside their boxes.
    let frame = load_synth_frame(&data, "000000").unwrap();
    let truth = frame.truth.as_ref().unwrap();
    let clean = frame.as_given(MaskChoice::Clean).unwrap();
    assert!(clean.instances.iter().zip(&frame.instances).all(|(c, i)| Some(&c.mask) == i.clean.as_ref()));
    let masks: Vec<_> = frame.instances.iter().map(|i| i.clean.as_ref().unwrap()).collect();
    let frustums = frustum::gather(&frame.points, &frame.calibration, frame.image_width, frame.image_height, &masks);
    let input = FrameInput {
        points: &frame.points,
        calib: &frame.calibration,
        image_width: frame.image_width,
        image_height: frame.image_height,
        truth,
    };
    let (mut n, mut inside, mut band) = (0u64, 0u64, 0u64);
    for ((inst, mask), fr) in frame.instances.iter().zip(&masks).zip(&frustums) {
        let virtual_points = mask
            .pixels()
            .filter_map(|(x, y)| {
                let d = truth.depth_for(frame.image_width, x, y, inst.id).ok()?;
                let p = frame.calibration.pixel_to_lidar(f64::from(x) + 0.5, f64::from(y) + 0.5, f64::from(d));
                Some([p[0] as f32, p[1] as f32, p[2] as f32, 0.0])
            })
            .collect();
        let result = InstanceResult { id: inst.id, method: Method::Nearest, virtual_points, ..Default::default() };
        let t = score_instance(
            &input,
            &InstanceInput { id: inst.id, label: &inst.label, mask, frustum: fr },
            &result,
            Method::Nearest,
        )
        .unwrap();
        assert_eq!(t.no_truth, 0, "instance {}", inst.id);
        assert_eq!(t.depth.count, mask.pixel_count() as u64, "instance {}", inst.id);
        assert!(t.depth.mae().unwrap() < 1e-3 && t.depth.leaks == 0, "instance {}: {:?}", inst.id, t.depth);
        // Foreground points of a clean-mask frustum: most of them hit the object.
        assert!(t.confusion.tp > 0 || fr.is_empty());
        n += t.virtual_points;
        inside += t.in_box;
        band += t.band.count;
    }
    let in_box = inside as f64 / n as f64;
    println!("oracle: {n} truth points, {:.2} % inside the boxes, {band} in the boundary bands", 100.0 * in_box);
    assert!(in_box > 0.99, "only {in_box} of the truth surface is inside the label boxes");
    assert!(band > 0 && band < n);

    // The binary: every method on both mask kinds, JSON and plot.
    let json = dir.path().join("eval.json");
    let png = dir.path().join("eval.png");
    let d = data.to_str().unwrap();
    let out = eval_bin(&[
        "--data",
        d,
        "--method",
        "all",
        "--masks",
        "both",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
        "--worst",
        "2",
        "--worst-in",
        "all,0-20m",
    ]);
    assert!(out.contains("== summary") && out.contains("nearest/clean") && out.contains("mIoU"));
    assert!(out.contains("error split") && out.contains("== worst 2 by MAE: wysiwyd/noisy, group 0-20m"), "{out}");
    let report = read_json(&json);
    // The worst lists: per record and group, at most 2, worst first, in their group.
    let worst = &report["worst"]["ipbasic/clean"];
    for g in ["all", "0-20m"] {
        let list = worst[g].as_array().unwrap();
        assert!(list.len() <= 2);
        let maes: Vec<f64> = list.iter().map(|x| x["mae_m"].as_f64().unwrap()).collect();
        assert!(maes.windows(2).all(|w| w[0] >= w[1]), "{g}: {maes:?}");
        assert!(list.iter().all(|x| x["points"].as_u64().unwrap() >= 10));
        if g == "0-20m" {
            assert!(list.iter().all(|x| x["distance"] == "0-20m"));
        }
    }
    assert!(!report["worst"]["wysiwyd/noisy"]["all"].as_array().unwrap().is_empty());
    assert_eq!(report["kind"], "dense");
    assert_eq!(report["settings"]["boundary_band_px"], 3);
    let records = report["records"].as_array().unwrap();
    let names: Vec<String> =
        records.iter().map(|r| format!("{}/{}", r["method"].as_str().unwrap(), r["masks"].as_str().unwrap())).collect();
    assert_eq!(
        names,
        ["wysiwyd/noisy", "nearest/noisy", "ipbasic/noisy", "wysiwyd/clean", "nearest/clean", "ipbasic/clean"]
    );
    for r in records {
        check_dense_record(r);
    }
    // Same frames, same frustums, whatever the geometric method.
    assert_eq!(records[1]["overall"]["segmentation"], records[2]["overall"]["segmentation"]);
    let (w, h) = image::image_dimensions(&png).unwrap();
    assert!(w > 400 && h > 300);

    // The leave-out test also runs on synthetic frames.
    let lo = dir.path().join("lo.json");
    eval_bin(&[
        "--data",
        d,
        "--method",
        "nearest",
        "--leave-out",
        "0.3",
        "--seed",
        "4",
        "--json",
        lo.to_str().unwrap(),
    ]);
    let lo = read_json(&lo);
    assert_eq!(lo["kind"], "leave_out");
    check_leave_out(&lo["records"][0], 0.3);

    // Derived masks (what real frames get from their boxes): the same
    // objects, fewer of them (a box needs 5 lidar points), and frustums
    // that hold more background than the segmenter-like masks'.
    let derived = dir.path().join("derived.json");
    eval_bin(&["--data", d, "--method", "nearest", "--masks", "derived", "--json", derived.to_str().unwrap()]);
    let derived = read_json(&derived);
    let r = &derived["records"][0];
    assert_eq!((r["method"].as_str(), r["masks"].as_str()), (Some("nearest"), Some("derived")));
    check_dense_record(r);
    let noisy = &records[1];
    assert_eq!(noisy["masks"], "noisy");
    let inst = |r: &Value| r["overall"]["instances"].as_u64().unwrap();
    assert!(inst(r) > 0 && inst(r) <= inst(noisy), "{} derived vs {} noisy instances", inst(r), inst(noisy));
    // Geometric methods keep every frustum point, so precision is the frustum's object share.
    let object_share = |r: &Value| f(&r["overall"], "segmentation.precision").unwrap();
    assert!(object_share(r) < object_share(noisy), "{} vs {}", object_share(r), object_share(noisy));
}

fn check_leave_out(r: &Value, share_hidden: f64) {
    let o = &r["overall"];
    let (cand, hidden, covered, inst) = (
        o["candidate_points"].as_u64().unwrap(),
        o["hidden_points"].as_u64().unwrap(),
        o["covered_points"].as_u64().unwrap(),
        o["instances"].as_u64().unwrap(),
    );
    // Each instance hides round(share * its candidates): within half a point each.
    let want = share_hidden * cand as f64;
    assert!((hidden as f64 - want).abs() <= 0.5 * inst as f64 + 1e-9, "hid {hidden} of {cand}");
    assert!(hidden > 0 && covered <= hidden);
    share(o, "coverage");
    share(o, "leak_rate");
    if covered > 0 {
        let (mae, rmse) = (f(o, "mae_m").unwrap(), f(o, "rmse_m").unwrap());
        assert!(mae >= 0.0 && rmse >= mae && rmse.is_finite());
    }
}

#[test]
fn leave_out_on_kitti_frames() {
    if !Path::new(KITTI_ROOT).join("velodyne/000001.bin").exists() {
        eprintln!("skipping: KITTI frames not found at {KITTI_ROOT}");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("lo.json");
    let png = dir.path().join("lo.png");
    let out = eval_bin(&[
        "--kitti",
        KITTI_ROOT,
        "--frame",
        "000000,000001,000008",
        "--masks-from-boxes",
        "--leave-out",
        "0.5",
        "--seed",
        "1",
        "--method",
        "all",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(out.contains("leave-out"));
    let report = read_json(&json);
    assert_eq!(report["kind"], "leave_out");
    assert_eq!(report["settings"]["frames"].as_array().unwrap().len(), 3);
    let records = report["records"].as_array().unwrap();
    assert_eq!(records.len(), 3);
    for r in records {
        assert_eq!(r["masks"], "boxes");
        assert_eq!(r["frames"], 3);
        check_leave_out(r, 0.5);
    }
    // The same seed hides the same points for every method.
    let hidden: Vec<&Value> = records.iter().map(|r| &r["overall"]["hidden_points"]).collect();
    assert!(hidden.windows(2).all(|w| w[0] == w[1]), "{hidden:?}");
    // The geometric baselines cover some hidden points and land near them.
    // Coverage is low by construction on near objects: their vertex grid is
    // coarser than the 1.5 px match radius (the vertex cap), so only far,
    // small masks are densified at every pixel.
    for r in &records[1..] {
        let cov = f(&r["overall"], "coverage").unwrap();
        let mae = f(&r["overall"], "mae_m").unwrap();
        assert!(cov > 0.05 && mae < 2.0, "{}: coverage {cov}, MAE {mae}", r["method"]);
        let far = f(&r["by_distance"]["40m+"], "coverage").unwrap();
        assert!(far > 0.9, "{}: coverage {far} at 40 m+", r["method"]);
    }
    assert!(png.exists());
}

/// `--degrade-curve` on two test frames with a gain table fitted on two val
/// frames: every rule at every budget; with no budget every rule is
/// `nearest`, with one that fits every frame every rule (but the oracle,
/// which skips instances the model makes worse) is the learned path, and
/// both ends match the eval's own records of the two methods.
#[test]
fn degrade_curve_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let (test, val) = (dir.path().join("test"), dir.path().join("val"));
    write_dataset(&test, &SynthConfig { frames: 2, seed: 5, split: Split::Test, images: false, jobs: 0 }).unwrap();
    write_dataset(&val, &SynthConfig { frames: 2, seed: 1, split: Split::Val, images: false, jobs: 0 }).unwrap();
    let (csv, png, json) = (dir.path().join("curve.csv"), dir.path().join("curve.png"), dir.path().join("eval.json"));
    let out = eval_bin(&[
        "--data",
        test.to_str().unwrap(),
        "--method",
        "wysiwyd,nearest",
        "--json",
        json.to_str().unwrap(),
        "--degrade-curve",
        csv.to_str().unwrap(),
        "--degrade-plot",
        png.to_str().unwrap(),
        "--degrade-fit",
        val.to_str().unwrap(),
        "--degrade-budgets-ms",
        "0,3,100000",
    ]);
    assert!(out.contains("== degrade curve") && out.contains("gain table fitted") && out.contains("| mdcnet | 256 |"));
    let report = read_json(&json);
    let mae = |k: usize| f(&report["records"][k]["overall"], "depth.with_truth.mae_m").unwrap();
    let (learned, nearest) = (mae(0), mae(1));
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let rules = [
        "admission",
        "depth-table",
        "fitted",
        "fitted-off",
        "oracle",
        "nearest-first",
        "far-first",
        "cheapest-first",
        "random",
    ];
    assert_eq!(rows.len(), rules.len() * 3, "{text}");
    for rule in rules {
        let at = |b: &str| {
            let r = rows.iter().find(|r| r[0] == rule && r[1] == b).unwrap_or_else(|| panic!("{rule} at {b}"));
            (r[2].parse::<f64>().unwrap(), r[4].parse::<f64>().unwrap())
        };
        let ((none, share0), (mid, _), (all, share1)) = (at("0"), at("3"), at("100000"));
        assert!((none - nearest).abs() < 1e-4 && share0 == 0.0, "{rule}: {none} vs nearest {nearest}");
        if rule == "oracle" {
            assert!(all <= learned + 1e-4 && mid <= none + 1e-9, "{rule}: {all} vs {learned}");
        } else {
            assert!((all - learned).abs() < 1e-3 && share1 == 1.0, "{rule}: {all} vs wysiwyd {learned}");
        }
    }
    let (w, h) = image::image_dimensions(&png).unwrap();
    assert!(w > 400 && h > 300);

    // Fitting on the test frames themselves is refused.
    let refused = Command::new(env!("CARGO_BIN_EXE_wysiwyd"))
        .args(["eval", "--data"])
        .arg(&val)
        .args(["--method", "nearest", "--degrade-curve"])
        .arg(&csv)
        .arg("--degrade-fit")
        .arg(&test)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("never on the test frames"));
}

//! The bench as a user runs it: real servers on loopback (`--spawn-server`,
//! the real ONNX models), a tiny load, and the report, JSON, CSV and plot
//! it writes.

use clap::Parser;
use wysiwyd_bench::report::{csv_header, Level, Report};
use wysiwyd_bench::BenchArgs;

/// Small windows so each level is a handful of requests: `--requests 1`
/// windows, three of them (always stable at 1000 %), no warm-up.
const TINY: [&str; 8] = ["--requests", "1", "--max-windows", "3", "--stability-pct", "1000", "--warmup", "0"];

async fn bench(extra: &[&str]) -> Report {
    let mut argv = vec!["wysiwyd-bench", "--spawn-server", "--reference"];
    argv.extend_from_slice(&TINY);
    argv.extend_from_slice(extra);
    let args = BenchArgs::try_parse_from(&argv).unwrap_or_else(|e| panic!("{e}"));
    wysiwyd_bench::run(args).await.unwrap()
}

fn reference_instances() -> usize {
    wysiwyd::client::reference().instances.len()
}

fn check_served(l: &Level, instances: usize) {
    assert_eq!(l.requests, 3, "{l:?}");
    assert_eq!(l.ok, 3, "{l:?}");
    assert!(l.errors.is_empty(), "{:?}", l.errors);
    assert!(l.throughput_fps > 0.0);
    assert!((l.throughput_ips - l.throughput_fps * instances as f64).abs() < 1e-6 * l.throughput_ips, "{l:?}");
    assert!(l.p50_ms > 0.0 && l.p50_ms <= l.p90_ms && l.p90_ms <= l.p95_ms);
    assert!(l.p95_ms <= l.p99_ms && l.p99_ms <= l.max_ms);
    let s = &l.stages_p50_ms;
    assert!(s.get("total") > 0.0 && s.get("ifst_compute") > 0.0 && s.get("mdcnet_compute") > 0.0, "{s:?}");
    // The server's time is part of what the client waited for.
    assert!(s.get("total") <= l.max_ms, "{s:?} vs max {}", l.max_ms);
    assert_eq!((l.windows, l.stable), (3, true));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_transport_is_measured_and_written() {
    let dir = tempfile::tempdir().unwrap();
    let (json, csv, png) = (dir.path().join("r.json"), dir.path().join("r.csv"), dir.path().join("r.png"));
    let report = bench(&[
        "--target",
        "grpc://127.0.0.1:0",
        "--grpc-modes",
        "unary,stream",
        "--target",
        "http://127.0.0.1:0",
        "--body",
        "protobuf,json",
        "--concurrency",
        "1,2",
        "--json",
        json.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ])
    .await;
    let n = reference_instances();
    let got: Vec<(&str, Option<usize>)> = report.levels.iter().map(|l| (l.transport, l.concurrency)).collect();
    let want = ["grpc-unary", "grpc-stream", "http-protobuf", "http-json"]
        .into_iter()
        .flat_map(|t| [(t, Some(1)), (t, Some(2))])
        .collect::<Vec<_>>();
    assert_eq!(got, want);
    for l in &report.levels {
        check_served(l, n);
        assert!(l.target.starts_with(if l.transport.starts_with("grpc") {
            "grpc://127.0.0.1:"
        } else {
            "http://127.0.0.1:"
        }));
    }

    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let levels = v["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 8);
    for (rec, l) in levels.iter().zip(&report.levels) {
        for key in ["concurrency", "throughput_fps", "p50_ms", "p90_ms", "p95_ms", "p99_ms", "errors", "stages_p50_ms"]
        {
            assert!(!rec[key].is_null(), "{key} missing in {rec}");
        }
        assert_eq!(rec["concurrency"].as_u64(), l.concurrency.map(|c| c as u64));
        assert!(rec["rate"].is_null(), "a closed-loop level has no rate");
        assert_eq!(rec["errors"], serde_json::json!({}));
        let stages = rec["stages_p50_ms"].as_object().unwrap();
        for s in ["receive", "decode", "ifst_queue", "ifst_compute", "mdcnet_queue", "mdcnet_compute", "total"] {
            assert!(stages.get(s).and_then(|x| x.as_f64()).is_some(), "stage {s} missing: {stages:?}");
        }
    }
    assert!(v["machine"]["cores"].as_u64().unwrap() >= 1);

    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert_eq!(header, csv_header());
    assert!(header.starts_with("transport,target,concurrency,rate,requests,ok,"), "{header}");
    assert_eq!(lines.clone().count(), 8);
    for line in lines {
        assert_eq!(line.split(',').count(), header.split(',').count(), "{line}");
    }

    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let img = image::load_from_memory(&bytes).unwrap();
    assert_eq!((img.width(), img.height()), wysiwyd_bench::plot::SIZE);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_is_counted_as_resource_exhausted() {
    // One waiting IFST instance at most: the reference frame's second
    // instance is refused at once, so every frame is.
    let report = bench(&[
        "--ifst-queue",
        "1",
        "--target",
        "grpc://127.0.0.1:0",
        "--grpc-modes",
        "unary,stream",
        "--target",
        "http://127.0.0.1:0",
    ])
    .await;
    assert_eq!(report.levels.len(), 3);
    for l in &report.levels {
        assert_eq!((l.requests, l.ok), (3, 0), "{l:?}");
        assert_eq!(l.errors.get("RESOURCE_EXHAUSTED"), Some(&3), "{}: {:?}", l.transport, l.errors);
        assert!(l.p50_ms.is_nan(), "no served frame, no latency");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_passed_deadline_is_counted_as_deadline_exceeded() {
    // 1 ms is gone before the reference frame's frustum and split are done.
    let report = bench(&[
        "--deadline-ms",
        "1",
        "--target",
        "grpc://127.0.0.1:0",
        "--grpc-modes",
        "unary,stream",
        "--target",
        "http://127.0.0.1:0",
        "--body",
        "json",
    ])
    .await;
    assert_eq!(report.levels.len(), 3);
    for l in &report.levels {
        assert_eq!((l.requests, l.ok), (3, 0), "{l:?}");
        assert_eq!(l.errors.get("DEADLINE_EXCEEDED"), Some(&3), "{}: {:?}", l.transport, l.errors);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn open_loop_levels_report_their_rate() {
    let report = bench(&[
        "--target",
        "grpc://127.0.0.1:0",
        "--grpc-modes",
        "unary,stream",
        "--rate",
        "4",
        "--arrivals",
        "poisson",
    ])
    .await;
    let n = reference_instances();
    assert_eq!(report.levels.len(), 2);
    for l in &report.levels {
        assert_eq!((l.rate, l.concurrency), (Some(4.0), None));
        check_served(l, n);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn model_only_times_both_models_on_the_frames_instances() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("m.json");
    let argv = [
        "wysiwyd-bench",
        "--model-only",
        "--reference",
        "--model-repeats",
        "2",
        "--batch-sizes",
        "1,3",
        "--batch-repeats",
        "1",
        "--json",
        json.to_str().unwrap(),
    ];
    let report = wysiwyd_bench::run(BenchArgs::try_parse_from(argv).unwrap()).await.unwrap();
    assert!(report.levels.is_empty());
    let m = report.model_only.unwrap();
    assert_eq!((m.frames, m.passes), (1, 2));
    assert!(m.instances_per_frame > 0.0 && m.instances_per_frame <= reference_instances() as f64);
    assert!(m.ifst_compute_p50_ms > 0.0 && m.mdcnet_compute_p50_ms > 0.0, "{m:?}");
    // Each of a model's sessions runs one batch at a time, so a stage's
    // batches add up to at most (sessions x its wall time).
    let sessions = wysiwyd_core::config::BatchConfig::default().workers as f64;
    assert!(m.ifst_compute_p50_ms <= m.ifst_wall_p50_ms * sessions, "{m:?}");
    assert!(m.mdcnet_compute_p50_ms <= m.mdcnet_wall_p50_ms * sessions, "{m:?}");
    assert!(m.model_compute_p50_ms <= m.model_wall_p50_ms * sessions);
    let sizes: Vec<(&str, usize)> = report.batch_sizes.iter().map(|b| (b.model, b.batch_size)).collect();
    assert_eq!(sizes, [("ifst", 1), ("ifst", 3), ("mdcnet", 1), ("mdcnet", 3)]);
    for b in &report.batch_sizes {
        assert!(b.median_ms > 0.0 && (b.per_instance_ms * b.batch_size as f64 - b.median_ms).abs() < 1e-9, "{b:?}");
    }
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["model_only"]["model_compute_p50_ms"].as_f64().unwrap() > 0.0);
    assert_eq!(v["batch_sizes"].as_array().unwrap().len(), 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn op_profile_splits_each_models_kernel_time_by_op_type() {
    let dir = tempfile::tempdir().unwrap();
    let (json, prof) = (dir.path().join("p.json"), dir.path().join("profiles"));
    let argv = [
        "wysiwyd-bench",
        "--model-only",
        "--reference",
        "--model-repeats",
        "1",
        "--profile-ops",
        prof.to_str().unwrap(),
        "--profile-passes",
        "1",
        "--json",
        json.to_str().unwrap(),
    ];
    let report = wysiwyd_bench::run(BenchArgs::try_parse_from(argv).unwrap()).await.unwrap();
    let p = report.op_profile.unwrap();
    let models: Vec<&str> = p.models.iter().map(|m| m.model).collect();
    assert_eq!(models, ["ifst", "mdcnet"]);
    for m in &p.models {
        let shares: f64 = m.ops.iter().map(|o| o.share).sum();
        assert!((shares - 1.0).abs() < 1e-6, "{m:?}");
        assert!(m.kernel_ms_per_frame > 0.0 && m.kernel_ms_per_frame <= m.run_ms_per_frame, "{m:?}");
        assert!(m.ops.iter().any(|o| o.op == "MatMul"), "{:?}", m.ops);
        assert!(m.matmul_gflop_per_frame > 0.0 && m.mbytes_per_frame > 0.0, "{m:?}");
        assert!(m.batches_per_frame > 0);
    }
    assert!(p.roofline.peak_gflops > 0.0 && p.roofline.copy_gbs > 0.0, "{:?}", p.roofline);
    // ORT's raw profiles are kept for a trace viewer.
    assert_eq!(std::fs::read_dir(&prof).unwrap().count(), 2);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["op_profile"]["models"].as_array().unwrap().len(), 2);
}

#[tokio::test]
async fn bad_arguments_say_what_is_wrong() {
    let run = |argv: &[&str]| {
        let args = BenchArgs::try_parse_from(argv).unwrap();
        async move { wysiwyd_bench::run(args).await.unwrap_err().to_string() }
    };
    let e = run(&["b", "--reference", "--target", "tcp://h:1"]).await;
    assert!(e.contains("grpc://host:port"), "{e}");
    let e = run(&["b", "--reference"]).await;
    assert!(e.contains("--target") && e.contains("--spawn-server"), "{e}");
    let e = run(&["b", "--reference", "--target", "grpc://h:1", "--duration", "0"]).await;
    assert!(e.contains("--duration"), "{e}");
    assert!(BenchArgs::try_parse_from(["b", "--reference", "--synthetic", "2"]).is_err());
    assert!(BenchArgs::try_parse_from(["b", "--concurrency", "1", "--rate", "3"]).is_err());
}

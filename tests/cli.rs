//! The `wysiwyd` binary as a user runs it: `densify` on a real KITTI frame
//! with masks derived from its labelled boxes, writing a .bin that a KITTI
//! reader (OpenPCDet, mmdetection3d) takes unchanged; `serve` refusing bad
//! model files and draining on SIGTERM.

use std::path::PathBuf;
use std::process::Command;
mod common;
use common::kitti_dir;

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
    // A cap beyond what the contract's size classes hold names the flag and the range.
    let (ok, _, stderr) = run(&["densify", "--reference", "--mdc-max-vertices", "2000", "--out", "/tmp/never.bin"]);
    assert!(!ok);
    assert!(stderr.contains("--mdc-max-vertices") && stderr.contains("64..=1024"), "{stderr}");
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

#[test]
fn serve_refuses_bad_models_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let models = tmp.path();
    let fixtures = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let bundled = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models"));
    let m = models.to_str().unwrap_or_default();
    let serve = ["serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0", "--models", m];

    // Missing files.
    let (ok, _, stderr) = run(&serve);
    assert!(!ok, "serve started without models");
    assert!(stderr.contains("ifst.onnx"), "{stderr}");

    // A corrupt IFST, then one of another contract; MDCNet is the real one.
    std::fs::copy(bundled.join("mdcnet.onnx"), models.join("mdcnet.onnx")).unwrap_or_else(|e| panic!("{e}"));
    for (fixture, needle) in [("corrupt.onnx", "ifst.onnx"), ("wrong_contract.onnx", "wysiwyd-v0")] {
        std::fs::copy(fixtures.join(fixture), models.join("ifst.onnx")).unwrap_or_else(|e| panic!("{e}"));
        let (ok, _, stderr) = run(&serve);
        assert!(!ok, "serve started with {fixture}");
        assert!(stderr.contains(needle) && stderr.contains(m), "{fixture}: {stderr}");
    }
}

#[cfg(unix)]
#[test]
fn serve_drains_and_exits_cleanly_on_sigterm() {
    use std::time::Duration;
    // `ServeProcess` starts again on other ports if a picked port was taken
    // before the server bound it.
    let mut serve = common::serve_process::ServeProcess::start(&["--drain-timeout-s", "5"], &[]);
    serve.wait_ready();
    serve.terminate();
    let code = serve.wait_exit(Duration::from_secs(30));
    assert!(code.success(), "serve exited with {code:?} after SIGTERM:\n{}", serve.log());
    assert!(serve.get("/health/live").is_none(), "still answering after exit");
}

/// `wysiwyd serve --log-format json`, seen as an operator sees it: the
/// probe goes from "loading" (or not yet listening) to SERVING, and a
/// refused frame's log line is one JSON object carrying the caller's
/// `x-request-id` and `traceparent` ids in its span fields.
#[cfg(unix)]
#[test]
fn serve_logs_json_lines_with_the_request_id() {
    use std::io::{Read, Write};
    use std::time::{Duration, Instant};
    let mut serve = common::serve_process::ServeProcess::start(&["--log-format", "json"], &[]);
    let probe = |grpc: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd"))
            .args(["health", "--grpc", &format!("http://{grpc}"), "--timeout-ms", "2000"])
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        (out.status.code(), String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let until = Instant::now() + Duration::from_secs(120);
    let mut seen = Vec::new();
    while probe(&serve.grpc).0 != Some(0) {
        serve.restart_if_it_lost_a_port();
        let p = probe(&serve.grpc);
        assert!(matches!(p.0, Some(0 | 1 | 4)), "unexpected probe answer {p:?}");
        seen.push(p);
        assert!(Instant::now() < until, "never SERVING; probes said {seen:?}:\n{}", serve.log());
        std::thread::sleep(Duration::from_millis(100));
    }
    // A frame the server refuses (not JSON), with a request id and a trace context.
    let body = "not json";
    let mut s = std::net::TcpStream::connect(&serve.http).unwrap_or_else(|e| panic!("{e}"));
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap_or_else(|e| panic!("{e}"));
    write!(
        s,
        "POST /v1/densify HTTP/1.1\r\nHost: x\r\nConnection: close\r\ncontent-type: application/json\r\n\
         x-request-id: cli-log-7\r\ntraceparent: 00-0af7651916cd43dd8448eb211c80319c-b7ad6b7169203331-01\r\n\
         content-length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let mut resp = String::new();
    let _ = s.read_to_string(&mut resp);
    assert!(
        resp.starts_with("HTTP/1.1 400") && resp.to_ascii_lowercase().contains("x-request-id: cli-log-7"),
        "{resp}"
    );
    serve.terminate();
    let status = serve.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "serve exited with {status:?}");
    let logs = serve.log();
    let lines: Vec<serde_json::Value> = logs
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON line ({e}): {l}")))
        .collect();
    let refused = lines
        .iter()
        .find(|v| v["span"]["request_id"] == "cli-log-7")
        .unwrap_or_else(|| panic!("no log line with the request id in:\n{logs}"));
    assert_eq!(refused["span"]["trace_id"], "0af7651916cd43dd8448eb211c80319c", "{refused}");
    assert_eq!(refused["span"]["parent_span_id"], "b7ad6b7169203331", "{refused}");
    assert_eq!(refused["span"]["transport"], "http", "{refused}");
    assert!(lines.iter().any(|v| v["fields"]["message"] == "ready"), "the ready transition is logged:\n{logs}");
}

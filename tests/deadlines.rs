//! Deadlines as a user meets them, on a real `wysiwyd serve` slowed down on
//! purpose (`WYSIWYD_FAULTS`, test builds only: `wysiwyd_core::infer::fault`):
//! a deadline that passes inside a CPU stage stops the frame there; a model
//! that cannot start in time for a frame's deadline either stops the frame
//! before computing for it, or, with degradation allowed, serves the late
//! instances by `nearest` and answers on time. Each frame with a deadline
//! is counted by where it ended (`wysiwyd_deadline_outcomes_total`). A call
//! whose `grpc-timeout` its connection's last frame could not meet is
//! refused at its headers, its body unread.
//!
//! Nothing here asserts a duration: the injected sleeps are lower bounds
//! far past the deadlines, and "on time" is the server's own verdict (a
//! frame it answers OK finished before its deadline, or it would have been
//! stopped at the next stage boundary).

mod common;

use common::serve_process::ServeProcess;
use common::*;
use std::time::Duration;
use tonic::transport::Channel;
use tonic_types::StatusExt as _;
use wysiwyd_proto as proto;
use wysiwyd_proto::densifier_client::DensifierClient;

const DEGRADED: &str = "degraded under load";

/// One model worker each, so a slow batch holds the model.
fn start(faults: &str) -> ServeProcess {
    let extra = ["--ifst-workers", "1", "--mdcnet-workers", "1"];
    let mut s = ServeProcess::start(&extra, &[("WYSIWYD_FAULTS", faults)]);
    s.wait_ready();
    s
}

/// [`start`] with IFST's first batch held 4 s, the server logging one JSON
/// `wysiwyd::admission` event per decision, and `extra` flags.
fn start_logging_admission(extra: &[&str]) -> ServeProcess {
    let mut args = vec!["--ifst-workers", "1", "--mdcnet-workers", "1", "--log-format", "json"];
    args.extend_from_slice(extra);
    let env = [("WYSIWYD_FAULTS", "ifst:sleep=4000@1"), ("RUST_LOG", "info,wysiwyd::admission=debug")];
    let mut s = ServeProcess::start(&args, &env);
    s.wait_ready();
    s
}

/// Stops the server (which must exit cleanly) and returns its log and the
/// fields of its admission events.
fn stop_and_read_admission_events(server: &mut ServeProcess) -> (String, Vec<serde_json::Value>) {
    server.terminate();
    let status = tokio::task::block_in_place(|| server.wait_exit(Duration::from_secs(30)));
    assert!(status.success(), "serve exited with {status:?}");
    let log = server.log();
    let events = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["target"] == "wysiwyd::admission")
        .map(|v| v["fields"].clone())
        .collect();
    (log, events)
}

async fn client(server: &ServeProcess) -> DensifierClient<Channel> {
    let ch = Channel::from_shared(server.grpc_url()).unwrap().connect().await.unwrap();
    DensifierClient::new(ch).max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
}

fn frame(id: &str, deadline_ms: u32, allow_degrade: bool) -> TestFrame {
    let mut f = synthetic_frame(id);
    let o = f.request.options.as_mut().unwrap();
    o.deadline_ms = deadline_ms;
    o.allow_degrade = allow_degrade;
    f
}

/// Starts a frame without a deadline whose first model batch then holds
/// the (only) worker for the injected sleep; returns once it has had time
/// to get there (the sleep is long enough for that on any machine).
async fn occupy(server: &ServeProcess) -> tokio::task::JoinHandle<()> {
    let mut c = client(server).await;
    let f = frame("occupier", 0, false);
    let h = tokio::spawn(async move {
        let resp = c.densify(f.request.clone()).await.unwrap().into_inner();
        check_response(&f, &resp);
    });
    tokio::time::sleep(Duration::from_millis(500)).await;
    h
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadline_that_passes_in_a_cpu_stage_stops_the_frame_there() {
    let server = tokio::task::spawn_blocking(|| start("frustum:sleep=1500@1+")).await.unwrap();
    let mut c = client(&server).await;
    let err = c.densify(frame("slow-frustum", 300, false).request).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::DeadlineExceeded, "{err:?}");
    assert!(err.message().contains("after the frustum stage"), "{err:?}");
    // Every method stops there: the deadline is checked at every boundary.
    let mut f = frame("slow-frustum-nearest", 300, true);
    f.request.options.as_mut().unwrap().method = proto::Method::Nearest as i32;
    let err = c.densify(f.request).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::DeadlineExceeded, "{err:?}");
    assert!(err.message().contains("after the frustum stage"), "{err:?}");
    assert_eq!(deadline_outcomes(&server, "stopped"), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_whose_ifst_cannot_start_in_time_is_stopped_or_degraded() {
    // The first IFST batch (the occupier's) takes 4 s.
    let server = tokio::task::spawn_blocking(|| start("ifst:sleep=4000@1")).await.unwrap();
    let occupier = occupy(&server).await;
    let mut c = client(&server).await;

    // Without degradation: stopped before IFST computes for it, as DEADLINE_EXCEEDED.
    let err = c.densify(frame("refused", 1000, false).request).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::DeadlineExceeded, "{err:?}");
    assert!(err.message().contains("latest start"), "{err:?}");

    // With it: every instance by `nearest`, the reason says why, answered OK.
    let f = frame("degraded", 1000, true);
    let resp = c.densify(f.request.clone()).await.unwrap().into_inner();
    check_response(&f, &resp);
    assert_eq!(resp.instances.len(), 2);
    for i in &resp.instances {
        assert_eq!(i.method, proto::Method::Nearest as i32, "{i:?}");
        assert!(i.fallback_reason.starts_with(DEGRADED) && i.fallback_reason.contains("IFST"), "{i:?}");
        assert!(!i.virtual_points.is_empty(), "{i:?}");
    }
    // A call dropped while its frame waits for IFST counts as cancelled.
    let mut dropping = client(&server).await;
    let dropped = tokio::spawn(async move { dropping.densify(frame("dropped", 10_000, false).request).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    dropped.abort();
    occupier.await.unwrap();
    let (_, metrics) = server.get("/metrics").unwrap();
    assert!(
        metrics.lines().any(|l| l.starts_with("wysiwyd_degraded_instances_total{reason=\"LATE_IFST\"} 2")),
        "{metrics}"
    );
    // The occupier had no deadline, so it is not counted.
    let outcomes = ["stopped", "on_time", "cancelled", "late_in_pipeline"].map(|o| deadline_outcomes(&server, o));
    assert_eq!(outcomes, [1, 1, 1, 0], "{metrics}");
}

/// `wysiwyd_deadline_outcomes_total{outcome}` from `/metrics` (0 when absent).
fn deadline_outcomes(server: &ServeProcess, outcome: &str) -> u64 {
    let (_, metrics) = server.get("/metrics").unwrap();
    let prefix = format!("wysiwyd_deadline_outcomes_total{{outcome=\"{outcome}\"}} ");
    metrics.lines().find_map(|l| l.strip_prefix(&prefix)).map_or(0, |n| n.trim().parse().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_whose_mdcnet_cannot_start_in_time_keeps_ifst_and_the_nearest_kept_depth() {
    let server = tokio::task::spawn_blocking(|| start("mdcnet:sleep=4000@1")).await.unwrap();
    let occupier = occupy(&server).await;
    let mut c = client(&server).await;
    let f = frame("late-mdcnet", 1000, true);
    let resp = c.densify(f.request.clone()).await.unwrap().into_inner();
    check_response(&f, &resp);
    for i in &resp.instances {
        assert_eq!(i.method, proto::Method::Nearest as i32, "{i:?}");
        assert!(i.fallback_reason.starts_with(DEGRADED) && i.fallback_reason.contains("MDCNet"), "{i:?}");
        // IFST ran: its kept points are there, and the depths come from them.
        assert!(i.kept_count > 0 && !i.virtual_points.is_empty(), "{i:?}");
    }
    occupier.await.unwrap();
}

/// With `RUST_LOG=...,wysiwyd::admission=debug` and `--log-format json`,
/// every frame that reached admission leaves one JSON event saying what
/// the forecast saw and how the frame ended (served, stopped, cancelled),
/// and `scripts/admission_report.py` reads them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_admitted_frame_leaves_one_admission_event() {
    let mut server = tokio::task::spawn_blocking(|| start_logging_admission(&[])).await.unwrap();
    let occupier = occupy(&server).await;
    let mut c = client(&server).await;
    let err = c.densify(frame("stopped", 1000, false).request).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::DeadlineExceeded, "{err:?}");
    let mut dropping = client(&server).await;
    let dropped = tokio::spawn(async move { dropping.densify(frame("dropped", 10_000, false).request).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    dropped.abort();
    occupier.await.unwrap();
    let (log, events) = stop_and_read_admission_events(&mut server);
    let of = |id: &str| {
        let mine: Vec<&serde_json::Value> = events.iter().filter(|e| e["frame_id"] == id).collect();
        assert_eq!(mine.len(), 1, "one event for {id} in:\n{log}");
        mine[0].clone()
    };
    let (occ, stopped, dropped) = (of("occupier"), of("stopped"), of("dropped"));
    assert_eq!((occ["decision"].as_str(), occ["outcome"].as_str()), (Some("learned"), Some("served")), "{occ}");
    assert_eq!(occ["remaining_ms"], -1.0, "no deadline: {occ}");
    assert!(occ["elapsed_ms"].as_f64().unwrap() >= 4000.0, "it held IFST for the injected 4 s: {occ}");
    assert_eq!(stopped["outcome"], "stopped", "{stopped}");
    // Admitted while the occupier was in flight, on a forecast, with time left.
    assert_eq!(stopped["frames_ahead"], 1, "{stopped}");
    assert!(stopped["remaining_ms"].as_f64().unwrap() > 0.0 && stopped["raw_ms"].as_f64().unwrap() > 0.0, "{stopped}");
    assert!(stopped["own_ifst_units"].as_u64().unwrap() > 0 && stopped["instances"] == 2, "{stopped}");
    assert_eq!(dropped["outcome"], "cancelled", "{dropped}");

    // The report reads the same log.
    if let Some(text) = admission_report(&log) {
        assert!(text.starts_with("3 frames over"), "{text}");
        for want in ["learned/served 1", "learned/stopped 1", "learned/cancelled 1"] {
            assert!(text.contains(want), "{want} in:\n{text}");
        }
    }
}

/// What `scripts/admission_report.py` prints for this server log (which it
/// must read without error); `None`, with a message, where python3 is not
/// runnable.
fn admission_report(log: &str) -> Option<String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("serve.log");
    std::fs::write(&path, log).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/admission_report.py");
    match std::process::Command::new("python3").arg(script).arg(&path).output() {
        Ok(out) => {
            let text = String::from_utf8_lossy(&out.stdout).into_owned();
            assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
            Some(text)
        }
        Err(e) => {
            eprintln!("skipped the report check: python3 is not runnable here ({e})");
            None
        }
    }
}

/// The frame limit in force, from `/metrics`.
fn limit_in_force(server: &ServeProcess) -> usize {
    let (_, metrics) = server.get("/metrics").unwrap();
    let line =
        metrics.lines().find(|l| l.starts_with("wysiwyd_in_flight_limit ")).unwrap_or_else(|| panic!("{metrics}"));
    line.rsplit(' ').next().unwrap().parse::<f64>().unwrap() as usize
}

/// `n` cheap frames at once, each on the shared connection, with this deadline (0 = none).
async fn nearest_frames(
    c: &DensifierClient<Channel>,
    n: usize,
    deadline_ms: u32,
    round: usize,
) -> Vec<Result<(), tonic::Status>> {
    let calls = (0..n).map(|i| {
        let mut c = c.clone();
        let mut f = frame(&format!("r{round}-{i}"), deadline_ms, false);
        f.request.options.as_mut().unwrap().method = proto::Method::Nearest as i32;
        async move { c.densify(f.request).await.map(|_| ()) }
    });
    futures::future::join_all(calls).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_that_miss_their_deadlines_lower_the_frame_limit_and_it_then_refuses_the_excess() {
    // Every frustum stage takes 500 ms on one of two CPU threads: a frame
    // with a 100 ms deadline always misses it, one without any is slow.
    let server = tokio::task::spawn_blocking(|| {
        let mut s = ServeProcess::start(
            &["--cpu-threads", "2", "--max-in-flight-frames", "64"],
            &[("WYSIWYD_FAULTS", "frustum:sleep=500@1+")],
        );
        s.wait_ready();
        s
    })
    .await
    .unwrap();
    let c = client(&server).await;
    assert_eq!(limit_in_force(&server), 16, "the adaptive limit starts at 16");

    // Rounds of 4 late frames: each round is one generation, so it cuts the
    // limit by a tenth once however many of its frames are late.
    const ROUNDS: usize = 5;
    for round in 0..ROUNDS {
        for r in nearest_frames(&c, 4, 100, round).await {
            let s = r.expect_err("a 100 ms deadline cannot be met past a 500 ms stage");
            // Late (DEADLINE_EXCEEDED), or refused at admission once the CPU pool's queue shows it.
            assert!(matches!(s.code(), tonic::Code::DeadlineExceeded | tonic::Code::ResourceExhausted), "{s:?}");
        }
    }
    let lowered = limit_in_force(&server);
    eprintln!("the limit after {ROUNDS} rounds of late frames: {lowered}");
    // 16 x 0.9^5 = 9.4: one cut per round, never more.
    assert!((9..16).contains(&lowered), "{ROUNDS} rounds of late frames left the limit at {lowered}");

    // A burst of 16 frames (no deadline: they wait their turn) now gets the
    // lowered limit's worth of slots; the rest are refused at once, saying why.
    let results = nearest_frames(&c, 16, 0, ROUNDS).await;
    let refused: Vec<_> = results.iter().filter_map(|r| r.as_ref().err()).collect();
    assert_eq!(results.len() - refused.len(), lowered, "{refused:?}");
    for s in refused {
        assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
        assert!(
            s.message().contains(&format!("limit of {lowered} frames")) && s.message().contains("adaptive"),
            "{s:?}"
        );
    }
}

fn reason(s: &tonic::Status) -> String {
    s.get_details_error_info().map(|i| i.reason).unwrap_or_default()
}

/// `wysiwyd_refusals_total{reason}` from `/metrics` (0 when absent).
fn refusals(server: &ServeProcess, reason: &str) -> u64 {
    let (_, metrics) = server.get("/metrics").unwrap();
    let prefix = format!("wysiwyd_refusals_total{{reason=\"{reason}\"}} ");
    metrics.lines().find_map(|l| l.strip_prefix(&prefix)).map_or(0, |n| n.trim().parse().unwrap())
}

/// A call with a client deadline (`grpc-timeout`) on `c`'s connection;
/// `broken` sends a body the server refuses once it reads it.
async fn call_with_timeout(c: &mut DensifierClient<Channel>, id: &str, timeout_ms: u64, broken: bool) -> tonic::Status {
    let mut f = frame(id, 0, false);
    if broken {
        f.request.image_width = 0;
    }
    let mut req = tonic::Request::new(f.request);
    req.set_timeout(Duration::from_millis(timeout_ms));
    c.densify(req).await.expect_err("no frame here can be answered in time")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_call_whose_deadline_its_connections_last_frame_could_not_meet_is_refused_unread() {
    // While the occupier holds IFST's one worker (4 s), a frame's forecast
    // includes IFST's wait for company (1 s here), so a frame with a 300 ms
    // deadline cannot be answered in time.
    let mut server =
        tokio::task::spawn_blocking(|| start_logging_admission(&["--ifst-max-delay-ms", "1000"])).await.unwrap();
    let occupier = occupy(&server).await;

    // The connection's first call is read and refused on its own frame.
    let mut c = client(&server).await;
    let s = call_with_timeout(&mut c, "first", 300, false).await;
    assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
    assert!(!s.message().contains("refused at its headers"), "{s:?}");
    assert_eq!(refusals(&server, "DEADLINE_UNREACHABLE_AT_HEADERS"), 0);

    // Its next calls are refused at their headers, judged on that frame:
    // their bodies, which would fail validation, are never read...
    for i in 0..3 {
        let s = call_with_timeout(&mut c, &format!("unread-{i}"), 300, true).await;
        assert_eq!(s.code(), tonic::Code::ResourceExhausted, "call {i}: {s:?}");
        assert!(s.message().contains("refused at its headers") && s.message().contains("2 instances"), "{s:?}");
        assert_eq!(reason(&s), "DEADLINE_UNREACHABLE", "{s:?}");
        assert!(s.get_details_retry_info().is_some(), "a retry hint: {s:?}");
    }
    assert_eq!(refusals(&server, "DEADLINE_UNREACHABLE_AT_HEADERS"), 3);
    // ... but every fourth in a row is read, so a client whose frames changed is seen.
    let s = call_with_timeout(&mut c, "probe", 300, true).await;
    assert_eq!(s.code(), tonic::Code::InvalidArgument, "the probe was read: {s:?}");
    // A call without a client deadline, or with one its last frame can
    // meet, or on a connection that has sent no frame, is read too.
    let mut broken = frame("no-timeout", 0, false);
    broken.request.image_width = 0;
    let s = c.densify(broken.request).await.unwrap_err();
    assert_eq!(s.code(), tonic::Code::InvalidArgument, "{s:?}");
    let s = call_with_timeout(&mut c, "long-timeout", 60_000, true).await;
    assert_eq!(s.code(), tonic::Code::InvalidArgument, "{s:?}");
    let mut d = client(&server).await;
    let s = call_with_timeout(&mut d, "other-connection", 300, true).await;
    assert_eq!(s.code(), tonic::Code::InvalidArgument, "{s:?}");
    assert_eq!(refusals(&server, "DEADLINE_UNREACHABLE_AT_HEADERS"), 3);
    occupier.await.unwrap();

    // Every refusal admission made left its event, the unread ones included.
    let (_, events) = stop_and_read_admission_events(&mut server);
    let decided: Vec<(String, String, String)> = events
        .iter()
        .map(|f| {
            let s = |k: &str| f[k].as_str().unwrap_or_default().to_string();
            (s("frame_id"), s("decision"), s("outcome"))
        })
        .collect();
    let count = |id: &str, decision: &str| {
        decided.iter().filter(|(i, d, o)| i == id && d == decision && o == "refused").count()
    };
    assert_eq!(count("first", "refuse"), 1, "{decided:?}");
    assert_eq!(count(wysiwyd_core::core::UNREAD_FRAME_ID, "refuse_unread"), 3, "{decided:?}");
}

/// A call the frame limit refuses before admission judges it leaves an
/// admission event too (no forecast: its times are -1), so the admission
/// report counts the limit's refusals beside admission's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_call_the_frame_limit_refuses_leaves_an_admission_event() {
    let mut server = tokio::task::spawn_blocking(|| {
        start_logging_admission(&["--in-flight-limit", "fixed", "--max-in-flight-frames", "1"])
    })
    .await
    .unwrap();
    let occupier = occupy(&server).await;
    let mut c = client(&server).await;
    let s = c.densify(frame("over-the-limit", 0, false).request).await.unwrap_err();
    assert_eq!((s.code(), reason(&s).as_str()), (tonic::Code::ResourceExhausted, "TOO_MANY_FRAMES"), "{s:?}");
    occupier.await.unwrap();

    let (log, events) = stop_and_read_admission_events(&mut server);
    let limited: Vec<&serde_json::Value> =
        events.iter().filter(|e| e["decision"] == "refuse_too_many_frames").collect();
    assert_eq!(limited.len(), 1, "one event for the refused call in:\n{log}");
    let e = limited[0];
    assert_eq!(
        (e["frame_id"].as_str(), e["outcome"].as_str()),
        (Some(wysiwyd_core::core::UNREAD_FRAME_ID), Some("refused")),
        "{e}"
    );
    // The occupier held the one slot; nothing was forecast.
    assert_eq!((e["frames_ahead"].as_u64(), e["forecast_ms"].as_f64()), (Some(1), Some(-1.0)), "{e}");
    assert_eq!(events.iter().filter(|e| e["frame_id"] == "occupier").count(), 1, "{log}");

    // The report counts it, and keeps it out of the refusals' forecast figures.
    if let Some(text) = admission_report(&log) {
        assert!(text.contains("refuse_too_many_frames/refused 1"), "{text}");
        assert!(text.contains("refused by admission: time left - / - / - ms"), "{text}");
    }
}

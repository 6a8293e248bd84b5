//! Injected faults, seen as a user sees them: a real `wysiwyd serve` whose
//! model worker panics or hangs mid-batch (`WYSIWYD_FAULTS`, compiled into
//! test builds only: see `wysiwyd_core::infer::fault`), whose model files
//! are removed while it serves, and whose drain runs out of time; and
//! clients that disconnect mid-stream from an in-process server.
//!
//! The frames here have one instance, so each makes exactly one IFST batch
//! and `ifst:<fault>@<n>` hits the `n`-th frame sent.

mod common;

use common::serve_process::ServeProcess;
use common::*;
use futures::StreamExt as _;
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use tonic_types::StatusExt as _;
use wysiwyd_proto as proto;
use wysiwyd_proto::densifier_client::DensifierClient;

/// The synthetic frame with its first instance only.
fn one_instance(id: &str) -> TestFrame {
    let mut f = synthetic_frame(id);
    f.request.instances.truncate(1);
    f.masks.truncate(1);
    f
}

fn start(extra: &[&str], faults: &str) -> ServeProcess {
    let mut s = ServeProcess::start(extra, &[("WYSIWYD_FAULTS", faults)]);
    s.wait_ready();
    s
}

async fn client(server: &ServeProcess) -> DensifierClient<Channel> {
    let ch = Channel::from_shared(server.grpc_url()).unwrap().connect().await.unwrap();
    DensifierClient::new(ch).max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
}

async fn send(c: &mut DensifierClient<Channel>, id: &str) -> Result<proto::DensifyResponse, tonic::Status> {
    let f = one_instance(id);
    let resp = c.densify(f.request.clone()).await?.into_inner();
    check_response(&f, &resp);
    Ok(resp)
}

fn reason(s: &tonic::Status) -> String {
    s.get_details_error_info().map(|i| i.reason).unwrap_or_default()
}

/// `/v1/info`'s entry for `model`.
fn model_info(server: &ServeProcess, model: &str) -> serde_json::Value {
    let (code, body) = server.get("/v1/info").unwrap_or_else(|| panic!("no /v1/info"));
    assert_eq!(code, 200, "{body}");
    let info: serde_json::Value = serde_json::from_str(&body).unwrap();
    info["models"].as_array().unwrap().iter().find(|m| m["name"] == model).cloned().unwrap()
}

/// Polls until `cond` holds on the server (at most 60 s: a rebuild loads and warms a model).
fn eventually(server: &ServeProcess, what: &str, mut cond: impl FnMut(&ServeProcess) -> bool) {
    let until = Instant::now() + Duration::from_secs(60);
    while !cond(server) {
        assert!(Instant::now() < until, "not within 60 s: {what}\n{}", server.log());
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_worker_fails_its_frame_only_and_is_rebuilt() {
    let server = tokio::task::spawn_blocking(|| start(&[], "ifst:panic@2")).await.unwrap();
    let mut c = client(&server).await;
    send(&mut c, "before").await.unwrap();
    let err = send(&mut c, "boom").await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::Internal, "{err:?}");
    assert!(err.message().contains("panicked"), "{err:?}");
    // The other worker serves on at once; the broken one is rebuilt.
    for i in 0..3 {
        send(&mut c, &format!("after-{i}")).await.unwrap();
    }
    let server = tokio::task::spawn_blocking(move || {
        eventually(&server, "the rebuilt IFST worker is live", |s| model_info(s, "ifst")["live_workers"] == 2);
        server
    })
    .await
    .unwrap();
    assert_eq!(server.get("/health/ready").map(|r| r.0), Some(200));
    assert!(server.log().contains("model worker panicked; building a fresh instance"), "{}", server.log());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hanging_batch_is_answered_model_stalled_and_others_are_served() {
    let server = tokio::task::spawn_blocking(|| start(&["--batch-timeout-ms", "3000"], "ifst:hang@1")).await.unwrap();
    let mut stuck_client = client(&server).await;
    let t = Instant::now();
    let stuck = tokio::spawn(async move { send(&mut stuck_client, "hangs").await });
    // While one IFST worker hangs, the other serves every other frame.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut c = client(&server).await;
    for i in 0..3 {
        send(&mut c, &format!("meanwhile-{i}")).await.unwrap();
    }
    assert_eq!(server.get("/health/ready").map(|r| r.0), Some(200), "one live worker is enough to be ready");
    let err = stuck.await.unwrap().unwrap_err();
    assert!(t.elapsed() >= Duration::from_millis(3000), "answered before the watchdog: {:?}", t.elapsed());
    assert_eq!((err.code(), reason(&err).as_str()), (tonic::Code::Unavailable, "MODEL_STALLED"), "{err:?}");
    let server = tokio::task::spawn_blocking(move || {
        eventually(&server, "a fresh IFST worker replaced the stuck one", |s| {
            let m = model_info(s, "ifst");
            m["live_workers"] == 2 && m["stuck_batches"] == 1
        });
        server
    })
    .await
    .unwrap();
    send(&mut c, "after").await.unwrap();
    assert!(server.log().contains("model batch stalled; building a fresh instance"), "{}", server.log());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn removed_model_files_serve_on_until_a_rebuild_needs_them() {
    let models = tempfile::tempdir().unwrap();
    let bundled = wysiwyd_core::config::default_models_dir();
    for f in ["ifst.onnx", "mdcnet.onnx"] {
        std::fs::copy(bundled.join(f), models.path().join(f)).unwrap();
    }
    let dir = models.path().to_str().unwrap().to_string();
    let server = tokio::task::spawn_blocking(move || {
        start(&["--models", &dir, "--ifst-workers", "1", "--mdcnet-workers", "1"], "ifst:panic@3")
    })
    .await
    .unwrap();
    let mut c = client(&server).await;
    send(&mut c, "with-files").await.unwrap();
    for f in ["ifst.onnx", "mdcnet.onnx"] {
        std::fs::remove_file(models.path().join(f)).unwrap();
    }
    // The sessions are in memory: serving goes on.
    send(&mut c, "without-files").await.unwrap();
    // A panic now needs a rebuild, which cannot load the file: the worker is gone.
    assert_eq!(send(&mut c, "boom").await.unwrap_err().code(), tonic::Code::Internal);
    let server = tokio::task::spawn_blocking(move || {
        eventually(&server, "readiness false", |s| s.get("/health/ready").is_some_and(|r| r.0 == 503));
        server
    })
    .await
    .unwrap();
    let (_, body) = server.get("/health/ready").unwrap();
    let ready: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(ready["state"], "no_model_worker", "{body}");
    assert!(ready["reason"].as_str().unwrap().contains("ifst: no model worker is left"), "{body}");
    let err = send(&mut c, "later").await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::Unavailable, "{err:?}");
    let log = server.log();
    assert!(log.contains("cannot rebuild the model worker") && log.contains("does not exist"), "{log}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_abandoned_drain_exits_non_zero_and_says_how_many() {
    let flags = ["--batch-timeout-ms", "60000", "--drain-timeout-s", "1"];
    let server = tokio::task::spawn_blocking(move || start(&flags, "ifst:hang@1")).await.unwrap();
    let mut c = client(&server).await;
    let hung = tokio::spawn(async move { send(&mut c, "hangs").await });
    tokio::time::sleep(Duration::from_millis(500)).await;
    server.terminate();
    let (status, log) = tokio::task::spawn_blocking(move || {
        let mut server = server;
        (server.wait_exit(Duration::from_secs(30)), server.log())
    })
    .await
    .unwrap();
    assert!(!status.success(), "an abandoned drain exited {status:?}:\n{log}");
    // The log line (its fields may be coloured) and the error the process exits with.
    assert!(log.contains("abandoned the frames still in flight"), "{log}");
    assert!(log.contains("error: drain timeout (1s) passed with 1 frame(s) still in flight: abandoned"), "{log}");
    assert!(hung.await.unwrap().is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_that_disconnect_mid_stream_leak_nothing() {
    let (core, servers) = start_servers().await;
    wait_ready(&core).await;
    let mut steady = grpc_client(&servers).await;
    for round in 0..3 {
        // A stream whose client goes away with frames in flight.
        let mut c = grpc_client(&servers).await;
        let (tx, rx) = tokio::sync::mpsc::channel(8);
        for i in 0..4 {
            tx.send(synthetic_frame(&format!("gone-{round}-{i}")).request).await.unwrap();
        }
        let mut out = c.densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
        let first = out.next().await.unwrap().unwrap();
        assert!(first.frame_id.starts_with("gone-"), "{first:?}");
        drop(out);
        drop(tx);
        drop(c);
        // A unary call given up on while it runs.
        let mut u = grpc_client(&servers).await;
        let _ = tokio::time::timeout(Duration::from_millis(5), u.densify(synthetic_frame("given-up").request)).await;
        drop(u);
        // Everyone else is served meanwhile.
        let f = synthetic_frame(&format!("steady-{round}"));
        check_response(&f, &steady.densify(f.request.clone()).await.unwrap().into_inner());
    }
    let t = Instant::now();
    while servers.in_flight() != 0 {
        assert!(t.elapsed() < Duration::from_secs(10), "{} frames still counted in flight", servers.in_flight());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(core.ifst_batcher().queue_depth() + core.mdcnet_batcher().queue_depth(), 0);
    servers.shutdown().await.unwrap();
}

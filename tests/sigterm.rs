//! SIGTERM under load loses no frame. The real `wysiwyd serve` binary is
//! loaded by 6 gRPC unary clients and 3 gRPC streams (two frames in flight
//! each) sharing one HTTP/2 connection, and 2 HTTP clients, and terminated
//! at several moments. Every frame a client
//! sent must end one of two ways: answered (the right frame id, a result),
//! or refused before the server took it: UNAVAILABLE with reason
//! `DRAINING` (in-band, a stream's trailer for its unread frames, or
//! HTTP 503), or a connection refused before the request was sent. A
//! client stops at its first refusal, as a client of a draining replica
//! should. Anything else (CANCELLED, a broken connection, a stream that
//! ends without answering) is a lost frame, and the assertion is 0 lost;
//! the server must also exit 0 ("drained").

mod common;

use common::serve_process::ServeProcess;
use common::synthetic_frame;
use futures::StreamExt as _;
use std::error::Error as _;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tonic::transport::Channel;
use tonic_types::StatusExt as _;
use wysiwyd_proto as proto;
use wysiwyd_proto::densifier_client::DensifierClient;
use wysiwyd_proto::densify_stream_response::Outcome;

/// How each frame sent ended, over every client of one run.
#[derive(Default, Debug)]
struct Tally {
    answered: usize,
    refused: usize,
    /// One line per lost frame: transport and what the client saw.
    lost: Vec<String>,
}

type Shared = Arc<Mutex<Tally>>;

fn add(t: &Shared, f: impl FnOnce(&mut Tally)) {
    f(&mut t.lock().unwrap());
}

/// Whether an error chain holds "connection refused" (nothing was sent).
fn refused_connection(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(e) = cur {
        if let Some(io) = e.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::ConnectionRefused {
                return true;
            }
        }
        cur = e.source();
    }
    false
}

/// A gRPC status that says "not taken": DRAINING, or no connection.
fn grpc_refusal(s: &tonic::Status) -> bool {
    let draining =
        s.code() == tonic::Code::Unavailable && s.get_details_error_info().is_some_and(|i| i.reason == "DRAINING");
    draining || s.source().is_some_and(refused_connection)
}

/// A stream's in-band frame error that says "not taken": the same status a
/// unary call would get (UNAVAILABLE, reason `DRAINING`).
fn in_band_refusal(e: &proto::FrameError) -> bool {
    let details = tonic::codegen::Bytes::from(e.status_details.clone());
    e.code == "UNAVAILABLE" && grpc_refusal(&tonic::Status::with_details(tonic::Code::Unavailable, &e.message, details))
}

async fn channel(url: &str) -> DensifierClient<Channel> {
    let ch = Channel::from_shared(url.to_string()).unwrap().connect().await.unwrap();
    DensifierClient::new(ch).max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
}

async fn unary_client(mut client: DensifierClient<Channel>, name: String, tally: Shared) {
    for k in 0.. {
        let id = format!("{name}-{k}");
        match client.densify(synthetic_frame(&id).request).await {
            Ok(r) if r.get_ref().frame_id == id => add(&tally, |t| t.answered += 1),
            Ok(r) => add(&tally, |t| t.lost.push(format!("unary {id}: answer for {}", r.get_ref().frame_id))),
            Err(s) if grpc_refusal(&s) => return add(&tally, |t| t.refused += 1),
            Err(s) => return add(&tally, |t| t.lost.push(format!("unary {id}: {:?} {}", s.code(), s.message()))),
        }
    }
}

async fn stream_client(mut client: DensifierClient<Channel>, name: String, tally: Shared) {
    const IN_FLIGHT: usize = 2;
    let (tx, rx) = tokio::sync::mpsc::channel(IN_FLIGHT + 1);
    let mut outstanding = std::collections::VecDeque::new();
    let mut next = 0usize;
    // Fails once the server has ended the stream (tonic then drops the
    // request side): that frame was never sent, so it is not counted.
    let mut send = |outstanding: &mut std::collections::VecDeque<String>| {
        let id = format!("{name}-{next}");
        next += 1;
        // The channel has room for every frame outstanding.
        if tx.try_send(synthetic_frame(&id).request).is_ok() {
            outstanding.push_back(id);
        }
    };
    for _ in 0..IN_FLIGHT {
        send(&mut outstanding);
    }
    let mut answers = match client.densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await {
        Ok(r) => r.into_inner(),
        Err(s) if grpc_refusal(&s) => return add(&tally, |t| t.refused += outstanding.len()),
        Err(s) => return add(&tally, |t| t.lost.push(format!("stream {name}: open: {:?} {}", s.code(), s.message()))),
    };
    // After a refusal the client sends nothing more and reads the rest.
    let mut stopped = false;
    loop {
        match answers.next().await {
            Some(Ok(r)) => {
                let expected = outstanding.pop_front().unwrap_or_default();
                match r.outcome {
                    Some(Outcome::Result(_)) if r.frame_id == expected => add(&tally, |t| t.answered += 1),
                    // Refused in-band: the server was draining when it read this frame.
                    Some(Outcome::Error(e)) if r.frame_id == expected && in_band_refusal(&e) => {
                        add(&tally, |t| t.refused += 1);
                        stopped = true;
                    }
                    other => add(&tally, |t| t.lost.push(format!("stream {expected}: got {} {other:?}", r.frame_id))),
                }
                if !stopped {
                    send(&mut outstanding);
                } else if outstanding.is_empty() {
                    return;
                }
            }
            // The trailer of a draining server: the frames not answered were not read.
            Some(Err(s)) if grpc_refusal(&s) => return add(&tally, |t| t.refused += outstanding.len()),
            Some(Err(s)) => {
                let why = format!("{:?} {}", s.code(), s.message());
                return add(&tally, |t| t.lost.extend(outstanding.iter().map(|id| format!("stream {id}: {why}"))));
            }
            None => {
                return add(&tally, |t| t.lost.extend(outstanding.iter().map(|id| format!("stream {id}: ended OK"))))
            }
        }
    }
}

async fn http_client(url: String, name: String, tally: Shared) {
    let client = reqwest::Client::new();
    for k in 0.. {
        let id = format!("{name}-{k}");
        let body = serde_json::to_vec(&common::request_to_json(&synthetic_frame(&id).request)).unwrap();
        let sent = client.post(&url).header("content-type", "application/json").body(body).send().await;
        let resp = match sent {
            Ok(r) => r,
            Err(e) if e.is_connect() || refused_connection(&e) => return add(&tally, |t| t.refused += 1),
            Err(e) => return add(&tally, |t| t.lost.push(format!("http {id}: {e:?}"))),
        };
        let status = resp.status();
        let body: serde_json::Value = match resp.json().await {
            Ok(v) => v,
            Err(e) => return add(&tally, |t| t.lost.push(format!("http {id}: {status}, body lost: {e}"))),
        };
        if status == reqwest::StatusCode::OK && body["frameId"] == id.as_str() {
            add(&tally, |t| t.answered += 1);
        } else if status == reqwest::StatusCode::SERVICE_UNAVAILABLE && common::json_error_reason(&body) == "DRAINING" {
            return add(&tally, |t| t.refused += 1);
        } else {
            return add(&tally, |t| t.lost.push(format!("http {id}: {status} {body}")));
        }
    }
}

/// One server, loaded until `answers` frames were answered, then SIGTERM:
/// the tally and the log. (A moment set by answers, not by the clock, so
/// a slow machine moves it but cannot make it come before the load.)
async fn run_once(answers: usize) -> (Tally, String) {
    let mut server = tokio::task::spawn_blocking(|| {
        let mut s = ServeProcess::start(&["--drain-timeout-s", "20"], &[]);
        s.wait_ready();
        s
    })
    .await
    .unwrap();
    let tally: Shared = Arc::default();
    let mut clients = tokio::task::JoinSet::new();
    // As the bench does: every gRPC client on one HTTP/2 connection, so a
    // GOAWAY meets requests of several of them at once.
    let grpc = channel(&server.grpc_url()).await;
    for i in 0..6 {
        clients.spawn(unary_client(grpc.clone(), format!("u{i}"), tally.clone()));
    }
    for i in 0..3 {
        clients.spawn(stream_client(grpc.clone(), format!("s{i}"), tally.clone()));
    }
    drop(grpc);
    for i in 0..2 {
        clients.spawn(http_client(server.http_url("/v1/densify"), format!("h{i}"), tally.clone()));
    }
    let until = std::time::Instant::now() + Duration::from_secs(120);
    while tally.lock().unwrap().answered < answers {
        assert!(std::time::Instant::now() < until, "not {answers} answers in 120 s:\n{}", server.log());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    server.terminate();
    let ended = tokio::time::timeout(Duration::from_secs(60), async { while clients.join_next().await.is_some() {} });
    assert!(ended.await.is_ok(), "clients still running 60 s after SIGTERM:\n{}", server.log());
    let (status, log) = tokio::task::spawn_blocking(move || {
        let status = server.wait_exit(Duration::from_secs(30));
        (status, server.log())
    })
    .await
    .unwrap();
    assert!(status.success(), "serve exited with {status:?} after SIGTERM:\n{log}");
    let tally = std::mem::take(&mut *tally.lock().unwrap());
    (tally, log)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sigterm_under_load_answers_or_refuses_every_frame() {
    let mut lost = Vec::new();
    for answers in [1, 10, 30] {
        let (t, log) = run_once(answers).await;
        println!(
            "SIGTERM after {answers} answers: {} answered, {} refused, {} lost",
            t.answered,
            t.refused,
            t.lost.len()
        );
        assert!(log.contains("drained"), "no \"drained\" line:\n{log}");
        lost.extend(t.lost.into_iter().map(|l| format!("SIGTERM after {answers} answers: {l}")));
    }
    assert!(lost.is_empty(), "{} frames lost:\n{}", lost.len(), lost.join("\n"));
}

//! Fairness and connection limits, on real servers over loopback with real
//! clients: a flooding connection cannot starve a second one, the global
//! frame limit refuses with its reason on every transport, slow HTTP
//! clients are cut off, and a connection past its maximum age is closed
//! and the client reconnects.
//!
//! None of these waits on a clock to pass or fail: the floods repeat until
//! the limit has been seen to refuse (a slow machine only takes more
//! rounds), and the time-outs under test are small while the tests' own
//! bounds are 100 times larger.

mod common;

use common::*;
use futures::StreamExt as _;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tonic::transport::{Channel, Endpoint};
use tonic_types::StatusExt as _;
use wysiwyd_core::Core;
use wysiwyd_proto as proto;
use wysiwyd_proto::densifier_client::DensifierClient;
use wysiwyd_proto::densify_stream_response::Outcome;
use wysiwyd_server::{FrameLimits, ServeConfig, Servers, TransportConfig};

/// How long any one wait in these tests may take before it fails: far
/// past what the small limits under test need, even on a busy machine.
const PATIENCE: Duration = Duration::from_secs(60);

/// Most flood rounds before a test gives up seeing a limit refuse.
const MAX_ROUNDS: usize = 200;

/// Servers with these limits and settings over a fresh, ready core.
async fn serve(frames: FrameLimits, transport: TransportConfig) -> (Arc<Core>, Servers) {
    let core = start_core().await;
    let any = "127.0.0.1:0".parse().unwrap();
    let cfg = ServeConfig { frames, transport, ..ServeConfig::for_core(core.config(), any, any) };
    let servers = wysiwyd_server::bind(cfg).await.unwrap();
    servers.attach(core.clone());
    wait_ready(&core).await;
    (core, servers)
}

/// A cheap frame: the synthetic one, method `nearest`, nothing extra returned.
fn cheap_frame(id: &str) -> proto::DensifyRequest {
    let mut r = synthetic_frame(id).request;
    r.options = Some(proto::Options { method: proto::Method::Nearest as i32, ..Default::default() });
    r
}

fn reason(s: &tonic::Status) -> String {
    s.get_details_error_info().map(|i| i.reason).unwrap_or_default()
}

/// A client on a connection of its own (one tonic `Channel` = one HTTP/2 connection).
async fn own_connection(servers: &Servers) -> DensifierClient<Channel> {
    grpc_client(servers).await
}

/// Sends `n` frames at once on `client`'s connection; the refusals'
/// reasons, after checking that every other frame was served.
async fn burst(client: &DensifierClient<Channel>, n: usize, round: usize) -> Vec<String> {
    let calls = (0..n).map(|i| {
        let mut c = client.clone();
        async move { c.densify(cheap_frame(&format!("a{round}-{i}"))).await }
    });
    let mut refused = Vec::new();
    for r in futures::future::join_all(calls).await {
        match r {
            Ok(_) => {}
            Err(s) => {
                assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
                assert!(s.get_details_retry_info().is_some(), "a retry hint: {s:?}");
                refused.push(reason(&s));
            }
        }
    }
    refused
}

#[tokio::test]
async fn a_flooding_connection_cannot_starve_a_second_one() {
    let frames = FrameLimits { per_connection: 4, ..FrameLimits::default() };
    let (_core, servers) = serve(frames, TransportConfig::default()).await;
    let flooder = own_connection(&servers).await;
    let mut steady = own_connection(&servers).await;

    // A floods, 32 frames at a time on its one connection, until B is done
    // and A has been refused at least once.
    let b_done = Arc::new(AtomicBool::new(false));
    let flood = tokio::spawn({
        let b_done = b_done.clone();
        async move {
            let (mut refused, mut rounds) = (Vec::new(), 0);
            while rounds < MAX_ROUNDS && (!b_done.load(Ordering::SeqCst) || refused.is_empty()) {
                refused.extend(burst(&flooder, 32, rounds).await);
                rounds += 1;
            }
            refused
        }
    });

    // B: one frame at a time, each with a (generous) deadline; every one served.
    for i in 0..10 {
        let mut req = tonic::Request::new(cheap_frame(&format!("b{i}")));
        req.set_timeout(PATIENCE);
        let resp = steady.densify(req).await.unwrap_or_else(|s| panic!("B's frame {i} was not served: {s:?}"));
        assert_eq!(resp.into_inner().frame_id, format!("b{i}"));
    }
    b_done.store(true, Ordering::SeqCst);

    let refused = flood.await.unwrap();
    assert!(!refused.is_empty(), "A was never refused in {MAX_ROUNDS} rounds of 32 frames on one connection");
    assert!(refused.iter().all(|r| r == "TOO_MANY_FRAMES_ON_CONNECTION"), "{refused:?}");
}

/// A raw HTTP/2 connection to the gRPC port, ready for a request.
async fn raw_h2(servers: &Servers) -> h2::client::SendRequest<bytes::Bytes> {
    let tcp = tokio::net::TcpStream::connect(servers.grpc).await.unwrap();
    let (client, connection) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(connection);
    client.ready().await.unwrap()
}

/// Waits until `done(frames in flight)`, at most `PATIENCE`; `what` names the wait.
async fn wait_in_flight(servers: &Servers, done: impl Fn(usize) -> bool, what: &str) {
    let wait = async {
        while !done(servers.in_flight()) {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    };
    tokio::time::timeout(PATIENCE, wait).await.expect(what);
}

/// A unary Densify call's headers alone, on a raw HTTP/2 connection: the
/// body is never sent (the stream stays open until it is reset).
fn headers_only(
    client: &mut h2::client::SendRequest<bytes::Bytes>,
    addr: SocketAddr,
) -> (h2::client::ResponseFuture, h2::SendStream<bytes::Bytes>) {
    let req = tonic::codegen::http::Request::post(format!("http://{addr}/wysiwyd.v1.Densifier/Densify"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .header("x-request-id", "headers-only")
        .body(())
        .unwrap();
    client.send_request(req, false).unwrap()
}

#[tokio::test]
async fn a_unary_call_takes_its_frame_slot_at_its_headers_and_is_refused_before_its_body() {
    let frames = FrameLimits { max_in_flight: 1, ..FrameLimits::default() };
    let (_core, servers) = serve(frames, TransportConfig::default()).await;
    let mut client = raw_h2(&servers).await;

    // The first call's headers take the only slot; no byte of its body is sent.
    let (first, mut first_body) = headers_only(&mut client, servers.grpc);
    wait_in_flight(&servers, |n| n > 0, "the call's headers took a frame slot").await;

    // A second call is refused at its headers: the answer comes although
    // its body never will, trailers-only, with the reason and request id.
    let mut client = client.ready().await.unwrap();
    let (second, _second_body) = headers_only(&mut client, servers.grpc);
    let answer = tokio::time::timeout(PATIENCE, second).await.expect("answered without its body").unwrap();
    let status = tonic::Status::from_header_map(answer.headers()).expect("a gRPC status in the headers");
    assert_eq!(status.code(), tonic::Code::ResourceExhausted, "{status:?}");
    assert_eq!(reason(&status), "TOO_MANY_FRAMES");
    assert_eq!(answer.headers().get("x-request-id").and_then(|v| v.to_str().ok()), Some("headers-only"));

    // The first call given up: its slot comes back and a whole frame is served.
    first_body.send_reset(h2::Reason::CANCEL);
    drop(first);
    wait_in_flight(&servers, |n| n == 0, "the reset call gave its slot back").await;
    let mut grpc = own_connection(&servers).await;
    grpc.densify(cheap_frame("after")).await.expect("served once the slot is free");
}

#[tokio::test]
async fn an_http_request_takes_its_frame_slot_at_its_head() {
    let frames = FrameLimits { max_in_flight: 1, ..FrameLimits::default() };
    let (_core, servers) = serve(frames, TransportConfig::default()).await;
    // A gRPC call's headers hold the only slot (its body never comes).
    let mut client = raw_h2(&servers).await;
    let (_held, _held_body) = headers_only(&mut client, servers.grpc);
    wait_in_flight(&servers, |n| n > 0, "the call's headers took a frame slot").await;

    // A head that announces a 1 MB body and waits for a go-ahead (`Expect:
    // 100-continue`, as curl sends for large bodies): refused at once, no
    // 100 Continue, and the connection closed with the body never sent.
    let said = send_raw(
        servers.http,
        b"POST /v1/densify HTTP/1.1\r\nHost: x\r\ncontent-type: application/x-protobuf\r\ncontent-length: 1000000\r\nexpect: 100-continue\r\nx-request-id: head-only\r\n\r\n",
    )
    .await;
    assert!(said.starts_with("HTTP/1.1 429"), "{said}");
    assert!(said.contains("TOO_MANY_FRAMES"), "{said}");
    let head = said.to_ascii_lowercase();
    assert!(head.contains("connection: close") && head.contains("x-request-id: head-only"), "{said}");

    // A client that sends its body without asking reads the refusal after
    // it: the body is read and dropped (not decoded: it is no frame at all).
    let mut req = b"POST /v1/densify HTTP/1.1\r\nHost: x\r\ncontent-type: application/x-protobuf\r\ncontent-length: 100000\r\nconnection: close\r\n\r\n".to_vec();
    req.extend(std::iter::repeat_n(0xffu8, 100_000));
    let said = send_raw(servers.http, &req).await;
    assert!(said.starts_with("HTTP/1.1 429"), "{said}");
    assert!(said.contains("TOO_MANY_FRAMES"), "{said}");
}

#[tokio::test]
async fn the_global_limit_refuses_on_every_transport() {
    let frames = FrameLimits { max_in_flight: 1, ..FrameLimits::default() };
    let (_core, servers) = serve(frames, TransportConfig::default()).await;

    // gRPC unary.
    let client = own_connection(&servers).await;
    let mut refused = Vec::new();
    for round in 0..MAX_ROUNDS {
        refused.extend(burst(&client, 16, round).await);
        if !refused.is_empty() {
            break;
        }
    }
    assert!(!refused.is_empty(), "gRPC: nothing refused over a limit of 1");
    assert!(refused.iter().all(|r| r == "TOO_MANY_FRAMES"), "{refused:?}");

    // gRPC stream: refused in-band, the stream carries on.
    let mut stream_refusal = None;
    for round in 0..MAX_ROUNDS {
        // Two streams at once, so one's frames meet the other's.
        let streams = (0..2).map(|s| {
            let mut c = client.clone();
            async move {
                let frames: Vec<_> = (0..8).map(|i| cheap_frame(&format!("s{round}-{s}-{i}"))).collect();
                let mut out = c.densify_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
                let mut got = Vec::new();
                while let Some(r) = out.next().await {
                    got.push(r.unwrap());
                }
                got
            }
        });
        for got in futures::future::join_all(streams).await {
            assert_eq!(got.len(), 8, "every frame of a stream is answered");
            for r in got {
                if let Some(Outcome::Error(e)) = r.outcome {
                    assert_eq!(e.code, "RESOURCE_EXHAUSTED", "{e:?}");
                    stream_refusal = Some(e);
                }
            }
        }
        if stream_refusal.is_some() {
            break;
        }
    }
    let e = stream_refusal.expect("gRPC stream: nothing refused over a limit of 1");
    // The same google.rpc.Status a unary call carries.
    let st = <tonic_types::pb::Status as prost::Message>::decode(e.status_details.as_slice()).unwrap();
    let info = st.details.iter().find(|a| a.type_url.ends_with("google.rpc.ErrorInfo")).unwrap();
    let info = <tonic_types::pb::ErrorInfo as prost::Message>::decode(info.value.as_slice()).unwrap();
    assert_eq!(info.reason, "TOO_MANY_FRAMES");

    // HTTP.
    let http = reqwest::Client::new();
    let body = prost::Message::encode_to_vec(&cheap_frame("h"));
    let mut seen = None;
    for _ in 0..MAX_ROUNDS {
        let posts = (0..16).map(|_| {
            http.post(http_url(&servers, "/v1/densify"))
                .header("content-type", "application/x-protobuf")
                .body(body.clone())
                .send()
        });
        for resp in futures::future::join_all(posts).await {
            let resp = resp.unwrap();
            match resp.status().as_u16() {
                200 => {}
                429 => {
                    let retry_after = resp.headers().get("retry-after").cloned();
                    let v: serde_json::Value = resp.json().await.unwrap();
                    seen = Some((retry_after, json_error_reason(&v)));
                }
                other => panic!("HTTP {other}: {}", resp.text().await.unwrap()),
            }
        }
        if seen.is_some() {
            break;
        }
    }
    let (retry_after, reason) = seen.expect("HTTP: nothing refused over a limit of 1");
    assert_eq!(reason, "TOO_MANY_FRAMES");
    assert!(retry_after.is_some(), "a 429 carries Retry-After");

    // Counted by reason.
    let metrics = http.get(http_url(&servers, "/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(
        metrics.lines().any(|l| l.starts_with("wysiwyd_refusals_total") && l.contains(r#"reason="TOO_MANY_FRAMES""#)),
        "{metrics}"
    );
    assert!(metrics.contains("wysiwyd_in_flight_frames"), "the in-flight gauge");
}

#[tokio::test]
async fn a_stream_over_its_limit_waits_rather_than_fails() {
    let frames = FrameLimits { per_stream: 1, ..FrameLimits::default() };
    let (_core, servers) = serve(frames, TransportConfig::default()).await;
    let mut client = own_connection(&servers).await;
    let ids: Vec<String> = (0..12).map(|i| format!("w{i}")).collect();
    let frames: Vec<_> = ids.iter().map(|id| cheap_frame(id)).collect();
    let mut out = client.densify_stream(futures::stream::iter(frames)).await.unwrap().into_inner();
    let mut got = Vec::new();
    while let Some(r) = out.next().await {
        let r = r.unwrap();
        assert!(matches!(r.outcome, Some(Outcome::Result(_))), "{:?}", r.outcome);
        got.push(r.frame_id);
    }
    assert_eq!(got, ids, "all served, in order");
}

/// Sends `bytes` on a new connection to `addr` and reads until the server
/// closes it ([`read_until_closed`]).
async fn send_raw(addr: SocketAddr, bytes: &[u8]) -> String {
    let mut conn = tokio::net::TcpStream::connect(addr).await.unwrap();
    conn.write_all(bytes).await.unwrap();
    read_until_closed(&mut conn).await
}

/// Reads until the server closes the connection (EOF or reset), at most
/// `PATIENCE`; what it sent first.
async fn read_until_closed(conn: &mut tokio::net::TcpStream) -> String {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match tokio::time::timeout(PATIENCE, conn.read(&mut buf)).await {
            Err(_) => panic!("the server kept the connection open for {PATIENCE:?}"),
            Ok(Ok(0)) | Ok(Err(_)) => return String::from_utf8_lossy(&out).into_owned(),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
        }
    }
}

#[tokio::test]
async fn slow_http_clients_are_cut_off() {
    let transport = TransportConfig {
        header_read_timeout: Some(Duration::from_millis(300)),
        body_read_timeout: Some(Duration::from_millis(300)),
        ..TransportConfig::default()
    };
    let (_core, servers) = serve(FrameLimits::default(), transport).await;
    let addr: SocketAddr = servers.http;

    // Silent: connects and sends nothing.
    send_raw(addr, b"").await;

    // Slow headers: the request line and one header, then nothing.
    let said = send_raw(addr, b"POST /v1/densify HTTP/1.1\r\nHost: x\r\n").await;
    assert!(!said.contains(" 200 "), "{said}");

    // Slow body: the head and 10 of the 1000 bytes it announces.
    let said = send_raw(
        addr,
        b"POST /v1/densify HTTP/1.1\r\nHost: x\r\ncontent-type: application/x-protobuf\r\ncontent-length: 1000\r\n\r\n0123456789",
    )
    .await;
    assert!(said.starts_with("HTTP/1.1 408"), "{said}");
    assert!(said.contains("BODY_READ_TIMEOUT"), "{said}");

    // An idle keep-alive connection: answered, then closed after the same timeout.
    let said = send_raw(addr, b"GET /health/live HTTP/1.1\r\nHost: x\r\n\r\n").await;
    assert!(said.starts_with("HTTP/1.1 200"), "{said}");

    // A client that sends at once is served as usual.
    let resp = reqwest::get(http_url(&servers, "/health/live")).await.unwrap();
    assert_eq!(resp.status(), 200);
}

/// A channel whose connector counts the TCP connections it opens.
async fn counting_channel(addr: SocketAddr, connects: Arc<AtomicUsize>) -> DensifierClient<Channel> {
    let connector = tower::service_fn(move |_: tonic::transport::Uri| {
        let connects = connects.clone();
        async move {
            connects.fetch_add(1, Ordering::SeqCst);
            let tcp = tokio::net::TcpStream::connect(addr).await?;
            Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(tcp))
        }
    });
    let channel =
        Endpoint::from_shared(format!("http://{addr}")).unwrap().connect_with_connector(connector).await.unwrap();
    DensifierClient::new(channel).max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
}

#[tokio::test]
async fn an_old_connection_is_closed_and_the_client_reconnects() {
    let transport =
        TransportConfig { max_connection_age: Some(Duration::from_millis(300)), ..TransportConfig::default() };
    let (_core, servers) = serve(FrameLimits::default(), transport).await;
    let connects = Arc::new(AtomicUsize::new(0));
    let mut client = counting_channel(servers.grpc, connects.clone()).await;

    // A stream opened on the first connection outlives the connection's age:
    // GOAWAY stops new calls on it, not the calls in progress.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut stream =
        client.clone().densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();

    // Unary frames, one after another, until one is served on a later
    // connection than the first. A frame sent just as its connection goes
    // away may fail CANCELLED or UNAVAILABLE, never sent (hyper's client
    // does not resend it while a stream holds the old connection open):
    // the next one reconnects.
    let (mut served_after, mut lost) = (0, 0);
    for i in 0..MAX_ROUNDS * 10 {
        let reconnected = connects.load(Ordering::SeqCst) >= 2;
        match client.densify(cheap_frame(&format!("u{i}"))).await {
            Ok(_) if reconnected => served_after += 1,
            Ok(_) => {}
            Err(s) => {
                assert!(matches!(s.code(), tonic::Code::Cancelled | tonic::Code::Unavailable), "{s:?}");
                lost += 1;
            }
        }
        if served_after > 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(served_after > 0, "no frame was served on a new connection");
    println!("connections: {}, frames lost on the way: {lost}", connects.load(Ordering::SeqCst));

    // The stream is still served on its old connection.
    tx.send(cheap_frame("late")).await.unwrap();
    let r = tokio::time::timeout(PATIENCE, stream.next()).await.unwrap().unwrap().unwrap();
    assert_eq!(r.frame_id, "late");
    assert!(matches!(r.outcome, Some(Outcome::Result(_))), "{:?}", r.outcome);
}

/// A connection never holds every global slot while another client sends:
/// with the global limit at 3 (fixed here; an adaptive limit cut low by a
/// flood's late frames is the case this is for), a connection flooding
/// without pause holds all 3 until a second client's frame arrives; from
/// then on it is held to 2, and the second client's retry is served
/// (without the rule it was refused 40 times in a row). Every
/// frustum stage sleeps 500 ms, so the slots free up slowly and the flood
/// takes each freed one again within milliseconds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_connection_leaves_a_slot_for_another_client_however_low_the_global_limit() {
    let server = tokio::task::spawn_blocking(|| {
        let mut s = common::serve_process::ServeProcess::start(
            &["--cpu-threads", "2", "--max-in-flight-frames", "3", "--in-flight-limit", "fixed"],
            &[("WYSIWYD_FAULTS", "frustum:sleep=500@1+")],
        );
        s.wait_ready();
        s
    })
    .await
    .unwrap();
    let connect = || async {
        let ch = Channel::from_shared(server.grpc_url()).unwrap().connect().await.unwrap();
        DensifierClient::new(ch).max_decoding_message_size(proto::MAX_MESSAGE_BYTES)
    };
    let (flooder, mut other) = (connect().await, connect().await);
    let stop = Arc::new(AtomicBool::new(false));
    // Six senders on one connection, each sending again as soon as it is answered or refused.
    let flood: Vec<_> = (0..6)
        .map(|k| {
            let (mut c, stop) = (flooder.clone(), stop.clone());
            tokio::spawn(async move {
                let mut i = 0;
                while !stop.load(Ordering::SeqCst) {
                    if c.densify(cheap_frame(&format!("flood-{k}-{i}"))).await.is_err() {
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                    i += 1;
                }
            })
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(300)).await;
    // The second client, retrying after each refusal's hint, is served.
    let mut tries = 0;
    loop {
        tries += 1;
        match other.densify(cheap_frame(&format!("other-{tries}"))).await {
            Ok(_) => break,
            Err(s) => {
                assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{s:?}");
                assert!(tries < 40, "the second client was refused {tries} times in a row: {s:?}");
                tokio::time::sleep(s.get_details_retry_info().and_then(|r| r.retry_delay).unwrap_or_default()).await;
            }
        }
    }
    stop.store(true, Ordering::SeqCst);
    for f in flood {
        f.await.unwrap();
    }
}

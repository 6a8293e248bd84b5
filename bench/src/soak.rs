//! `wysiwyd-bench --soak SECONDS`: a long run at a fraction of saturation
//! over mixed transports, checking every answer and watching the server
//! process for leaks. `scripts/soak.sh` starts a release server and runs it.
//!
//! 1. References: each frame, and a bad frame, sent alone (gRPC unary) on
//!    the idle server: what every later answer must match.
//! 2. Saturation: a closed loop of 8 unary calls for `--soak-probe-s`.
//! 3. The soak: an open loop at `--soak-load-pct` of that throughput; the
//!    `k`-th arrival goes to gRPC unary, gRPC stream (one of
//!    [`STREAM_LANES`] long-lived streams) or HTTP JSON by `k mod 3`; every
//!    100th is a bad frame (its first mask outside the image), every 500th
//!    a client that disconnects mid-request.
//! 4. The server's RSS and open fds (`/proc/<pid>`) every `--soak-sample-s`.
//!
//! It fails (exit 1) on any wrong answer, lost frame or bad frame without
//! its error, RSS growth past `--soak-rss-growth-mib` after the warm-up
//! (the first tenth of the run), or open fds above the pre-run count once
//! the clients are gone.

use crate::args::BenchArgs;
use crate::soak_check::{compare, sample_proc, Counts, ProcSample, Refusal};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;
use wysiwyd::client::GrpcClient;
use wysiwyd_proto as proto;
use wysiwyd_proto::densify_stream_response::Outcome as StreamOutcome;

/// Long-lived streams the stream share of the load is spread over.
pub const STREAM_LANES: usize = 4;
/// Every this many arrivals, a bad frame...
pub const BAD_EVERY: u64 = 100;
/// ... and a client that disconnects mid-request.
pub const DISCONNECT_EVERY: u64 = 500;
/// How long a disconnecting client waits before it goes away.
const DISCONNECT_AFTER: Duration = Duration::from_millis(5);
/// Most requests in flight before an arrival counts as lost (client overload).
const MAX_IN_FLIGHT: usize = 512;
/// Open fds allowed above the pre-run count once every client is gone.
const FD_SLACK: usize = 2;

#[derive(clap::Args, Debug, Clone)]
pub struct SoakArgs {
    /// Soak instead of load levels: run this many seconds at a share of saturation (needs one grpc://
    /// and one http:// --target of the same server; see scripts/soak.sh).
    #[arg(long = "soak", env = "WYSIWYD_BENCH_SOAK", value_name = "SECONDS")]
    pub soak_s: Option<f64>,
    /// The server's process id, to sample its RSS and open file descriptors from /proc.
    #[arg(long, env = "WYSIWYD_BENCH_SOAK_PID")]
    pub soak_pid: Option<u32>,
    /// Soak load as a percentage of the saturation throughput measured first.
    #[arg(long, default_value_t = 80.0)]
    pub soak_load_pct: f64,
    /// Seconds of the saturation probe (closed loop, 8 unary calls in flight).
    #[arg(long, default_value_t = 10.0)]
    pub soak_probe_s: f64,
    /// Seconds between samples of the server's RSS and fds.
    #[arg(long, default_value_t = 5.0)]
    pub soak_sample_s: f64,
    /// RSS growth allowed from the end of the warm-up (the first tenth) to the end, MiB.
    #[arg(long, default_value_t = 64.0)]
    pub soak_rss_growth_mib: f64,
}

/// What the soak found (`--json` writes it).
#[derive(Debug, Serialize)]
pub struct SoakReport {
    pub duration_s: f64,
    pub saturation_fps: f64,
    pub rate_fps: f64,
    pub frames: String,
    pub by_transport: BTreeMap<&'static str, Counts>,
    pub total: Counts,
    /// Largest virtual point difference from the references among right answers (m).
    pub max_point_diff_m: f32,
    pub rss_start_mib: Option<f64>,
    pub rss_after_warmup_mib: Option<f64>,
    pub rss_end_mib: Option<f64>,
    pub rss_max_mib: Option<f64>,
    pub fds_start: Option<usize>,
    pub fds_end: Option<usize>,
    pub samples: Vec<ProcSample>,
    pub load_avg_start: Option<f64>,
    pub load_avg_end: Option<f64>,
    pub failures: Vec<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Good(usize),
    Bad,
    Disconnect(usize),
}

const TRANSPORTS: [&str; 3] = ["grpc-unary", "grpc-stream", "http-json"];

/// The inputs and the answers every transport checks against.
struct Expect {
    requests: Vec<proto::DensifyRequest>,
    json: Vec<bytes::Bytes>,
    answers: Vec<proto::DensifyResponse>,
    bad: proto::DensifyRequest,
    bad_json: bytes::Bytes,
    bad_error: Refusal,
}

#[derive(Default)]
struct Tally {
    counts: BTreeMap<&'static str, Counts>,
    worst: f32,
    examples: Vec<String>,
}

type SharedTally = Arc<Mutex<Tally>>;

/// How one request ended, as the client saw it.
enum Got {
    Answer(Box<proto::DensifyResponse>),
    Refused(Refusal),
    Lost(String),
}

fn record(t: &SharedTally, transport: &'static str, kind: Kind, got: Got, ex: &Expect) {
    let mut t = t.lock().unwrap_or_else(|p| p.into_inner());
    let mut note = None;
    let mut worst = None;
    let c = t.counts.entry(transport).or_default();
    match (kind, got) {
        (Kind::Disconnect(_), _) => c.disconnects += 1,
        (Kind::Bad, Got::Refused(r)) if r == ex.bad_error => c.bad_sent += 1,
        (Kind::Bad, other) => {
            c.bad_sent += 1;
            c.bad_wrong += 1;
            note = Some(match other {
                Got::Refused(r) => format!("{transport}: bad frame got {r:?}, expected {:?}", ex.bad_error),
                Got::Answer(_) => format!("{transport}: bad frame answered"),
                Got::Lost(why) => format!("{transport}: bad frame lost: {why}"),
            });
        }
        (Kind::Good(i), Got::Answer(resp)) => {
            c.sent += 1;
            c.answered += 1;
            match ex.answers.get(i).map(|want| compare(&resp, want)) {
                Some(Ok(d)) => worst = Some(d),
                Some(Err(why)) => {
                    c.wrong += 1;
                    note = Some(format!("{transport}: frame {i}: {why}"));
                }
                None => c.wrong += 1,
            }
        }
        (Kind::Good(_), Got::Refused(r)) => {
            c.sent += 1;
            *c.refused.entry(r.key()).or_default() += 1;
        }
        (Kind::Good(i), Got::Lost(why)) => {
            c.sent += 1;
            c.lost += 1;
            note = Some(format!("{transport}: frame {i} lost: {why}"));
        }
    }
    if let Some(d) = worst {
        t.worst = t.worst.max(d);
    }
    if let (Some(n), true) = (note, t.examples.len() < 20) {
        t.examples.push(n);
    }
}

/// The first mask moved outside the image: refused at decode, always the same way.
fn bad_frame(r: &proto::DensifyRequest) -> proto::DensifyRequest {
    let mut bad = r.clone();
    bad.frame_id = format!("{}-bad", r.frame_id);
    if let Some(i) = bad.instances.first_mut() {
        i.mask = Some(proto::Mask {
            kind: Some(proto::mask::Kind::Bitmap(proto::BitmapCrop {
                x: r.image_width + 10,
                y: 0,
                width: 2,
                height: 2,
                data: vec![0xff],
            })),
        });
    }
    bad
}

async fn unary(c: &mut GrpcClient, r: proto::DensifyRequest) -> Got {
    match c.densify(r).await {
        Ok(resp) => Got::Answer(Box::new(resp.into_inner())),
        // tonic keeps the transport error as the source of a status the server never sent.
        Err(s) if std::error::Error::source(&s).is_some() => Got::Lost(format!("{:?}: {}", s.code(), s.message())),
        Err(s) => Got::Refused(Refusal::of_status(&s)),
    }
}

async fn http(client: &reqwest::Client, url: &str, body: bytes::Bytes) -> Got {
    let sent = client.post(url).header(reqwest::header::CONTENT_TYPE, wysiwyd_server::http::JSON).body(body).send();
    let resp = match sent.await {
        Ok(r) => r,
        Err(e) => return Got::Lost(format!("{e}")),
    };
    let ok = resp.status().is_success();
    let bytes = match resp.bytes().await {
        Ok(b) => b,
        Err(e) => return Got::Lost(format!("reading the body: {e}")),
    };
    if ok {
        match serde_json::from_slice::<proto::DensifyResponse>(&bytes) {
            Ok(r) => Got::Answer(Box::new(r)),
            Err(e) => Got::Lost(format!("not a DensifyResponse: {e}")),
        }
    } else {
        match serde_json::from_slice::<serde_json::Value>(&bytes) {
            Ok(v) => Got::Refused(Refusal::of_json(&v)),
            Err(e) => Got::Lost(format!("not an error body: {e}")),
        }
    }
}

/// One long-lived stream: frames go in as they arrive, answers come back
/// in order. A stream that breaks loses what it had in flight and is
/// reopened for the next frame.
async fn stream_lane(
    client: GrpcClient,
    mut jobs: mpsc::Receiver<(Kind, proto::DensifyRequest)>,
    tally: SharedTally,
    ex: Arc<Expect>,
) {
    let mut open: Option<(mpsc::Sender<proto::DensifyRequest>, tonic::Streaming<proto::DensifyStreamResponse>)> = None;
    let mut outstanding: VecDeque<Kind> = VecDeque::new();
    let mut jobs_open = true;
    loop {
        if !jobs_open && outstanding.is_empty() {
            return;
        }
        tokio::select! {
            job = jobs.recv(), if jobs_open => {
                let Some((kind, req)) = job else { jobs_open = false; continue };
                if open.is_none() {
                    let (tx, rx) = mpsc::channel(64);
                    match client.clone().densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await {
                        Ok(r) => open = Some((tx, r.into_inner())),
                        Err(s) => {
                            record(&tally, "grpc-stream", kind, Got::Lost(format!("opening: {s}")), &ex);
                            continue;
                        }
                    }
                }
                let sent = match open.as_ref() {
                    Some((tx, _)) => tx.send(req).await.is_ok(),
                    None => false,
                };
                if sent {
                    outstanding.push_back(kind);
                } else {
                    record(&tally, "grpc-stream", kind, Got::Lost("stream closed".into()), &ex);
                    open = None;
                }
            }
            Some(answer) = async {
                match open.as_mut() {
                    Some((_, answers)) if !outstanding.is_empty() => Some(answers.message().await),
                    _ => std::future::pending().await,
                }
            } => {
                let kind = outstanding.pop_front().unwrap_or(Kind::Bad);
                let got = match answer {
                    Ok(Some(msg)) => match msg.outcome {
                        Some(StreamOutcome::Result(r)) => Got::Answer(Box::new(r)),
                        Some(StreamOutcome::Error(e)) => Got::Refused(Refusal::of_frame_error(&e)),
                        None => Got::Lost("empty stream message".into()),
                    },
                    other => {
                        let why = format!("stream ended: {other:?}");
                        for k in outstanding.drain(..) {
                            record(&tally, "grpc-stream", k, Got::Lost(why.clone()), &ex);
                        }
                        open = None;
                        Got::Lost(why)
                    }
                };
                record(&tally, "grpc-stream", kind, got, &ex);
            }
        }
    }
}

/// A client that sends a frame and goes away mid-request.
async fn disconnect(
    transport: usize,
    grpc: GrpcClient,
    http_client: reqwest::Client,
    url: String,
    ex: Arc<Expect>,
    i: usize,
) {
    let req = ex.requests[i].clone();
    match transport {
        0 => {
            let mut c = grpc;
            let _ = tokio::time::timeout(DISCONNECT_AFTER, c.densify(req)).await;
        }
        1 => {
            let (tx, rx) = mpsc::channel(1);
            let _ = tx.send(req).await;
            let mut c = grpc;
            let _ = tokio::time::timeout(DISCONNECT_AFTER, async {
                if let Ok(r) = c.densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await {
                    let _ = r.into_inner().message().await;
                }
            })
            .await;
        }
        _ => {
            let body = ex.json[i].clone();
            let _ = tokio::time::timeout(DISCONNECT_AFTER, http(&http_client, &url, body)).await;
        }
    }
}

fn targets(args: &BenchArgs) -> anyhow::Result<(String, String)> {
    let mut grpc = None;
    let mut http = None;
    for t in &args.targets {
        let t = crate::target::Target::parse(t)?;
        match t.scheme {
            crate::target::Scheme::Grpc => grpc = Some(format!("http://{}", t.authority)),
            crate::target::Scheme::Http => http = Some(format!("http://{}/v1/densify", t.authority)),
        }
    }
    match (grpc, http) {
        (Some(g), Some(h)) => Ok((g, h)),
        _ => anyhow::bail!("--soak needs a grpc://host:port and an http://host:port --target (one server)"),
    }
}

async fn references(c: &mut GrpcClient, requests: &[proto::DensifyRequest]) -> anyhow::Result<Expect> {
    let mut answers = Vec::new();
    for r in requests {
        answers.push(
            c.densify(r.clone()).await.map_err(|s| anyhow::anyhow!("reference {}: {s}", r.frame_id))?.into_inner(),
        );
    }
    let bad = bad_frame(&requests[0]);
    let bad_error = match c.densify(bad.clone()).await {
        Ok(_) => anyhow::bail!("the bad frame was answered"),
        Err(s) => Refusal::of_status(&s),
    };
    if bad_error.code != "INVALID_ARGUMENT" {
        anyhow::bail!("the bad frame got {bad_error:?}, expected INVALID_ARGUMENT");
    }
    let json = requests.iter().map(|r| bytes::Bytes::from(wysiwyd_server::json::request_to_json(r))).collect();
    let bad_json = bytes::Bytes::from(wysiwyd_server::json::request_to_json(&bad));
    Ok(Expect { requests: requests.to_vec(), json, answers, bad, bad_json, bad_error })
}

/// Closed loop of 8 unary calls for `secs`: answered frames per second.
async fn saturation(c: &GrpcClient, requests: &[proto::DensifyRequest], secs: f64) -> f64 {
    let until = Instant::now() + Duration::from_secs_f64(secs);
    let done = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut workers = tokio::task::JoinSet::new();
    for w in 0..8 {
        let (mut c, reqs, done) = (c.clone(), requests.to_vec(), done.clone());
        workers.spawn(async move {
            for k in w.. {
                if Instant::now() >= until {
                    return;
                }
                if c.densify(reqs[k % reqs.len()].clone()).await.is_ok() {
                    done.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                }
            }
        });
    }
    while workers.join_next().await.is_some() {}
    done.load(std::sync::atomic::Ordering::SeqCst) as f64 / secs.max(1e-9)
}

pub async fn run(args: BenchArgs) -> anyhow::Result<()> {
    let soak = args.soak.clone();
    let duration = soak.soak_s.unwrap_or(600.0);
    let (grpc_url, http_url) = targets(&args)?;
    let started = Instant::now();
    let t_s = move || started.elapsed().as_secs_f64();
    let before = soak.soak_pid.and_then(|p| sample_proc(p, 0.0));
    let load_avg_start = crate::report::load_avg();

    let frames = crate::inputs::load(&args)?;
    let describe = crate::inputs::describe(&args, &frames);
    let method = wysiwyd::cli::output_args::parse_method(&args.method)?;
    let requests = crate::inputs::requests(&frames, method, &args);
    let timeout = Duration::from_secs_f64(args.connect_timeout_s.max(0.0));
    let credentials = args.credentials.load()?;
    let mut client = wysiwyd::client::connect_grpc(&grpc_url, timeout, &credentials).await?;
    let ex = Arc::new(references(&mut client, &requests).await?);
    let sat = saturation(&client, &requests, soak.soak_probe_s).await;
    let rate = sat * soak.soak_load_pct / 100.0;
    if rate.is_nan() || rate <= 0.0 {
        anyhow::bail!("the saturation probe answered nothing");
    }
    println!("soak: {describe}; saturation {sat:.1} frames/s, soak at {rate:.1} frames/s for {duration:.0} s");

    let tally: SharedTally = Arc::default();
    let http_client = crate::conn::http_client()?;
    let samples: Arc<Mutex<Vec<ProcSample>>> = Arc::default();
    let stop = tokio_util::sync::CancellationToken::new();
    let sampler = soak.soak_pid.map(|pid| {
        let (samples, stop, every) =
            (samples.clone(), stop.clone(), Duration::from_secs_f64(soak.soak_sample_s.max(0.1)));
        tokio::spawn(async move {
            loop {
                if let Some(s) = sample_proc(pid, t_s()) {
                    samples.lock().unwrap_or_else(|p| p.into_inner()).push(s);
                }
                tokio::select! {
                    _ = stop.cancelled() => return,
                    _ = tokio::time::sleep(every) => {}
                }
            }
        })
    });

    let mut lanes = Vec::new();
    let mut tasks = tokio::task::JoinSet::new();
    for _ in 0..STREAM_LANES {
        let (tx, rx) = mpsc::channel(MAX_IN_FLIGHT);
        tasks.spawn(stream_lane(client.clone(), rx, tally.clone(), ex.clone()));
        lanes.push(tx);
    }
    let in_flight = Arc::new(tokio::sync::Semaphore::new(MAX_IN_FLIGHT));
    let soak_start = Instant::now();
    let period = Duration::from_secs_f64(1.0 / rate);
    let n = ex.requests.len();
    let mut next = soak_start;
    let mut k: u64 = 0;
    while next.duration_since(soak_start).as_secs_f64() < duration {
        tokio::time::sleep_until(next).await;
        let kind = if k % BAD_EVERY == BAD_EVERY - 1 {
            Kind::Bad
        } else if k % DISCONNECT_EVERY == DISCONNECT_EVERY / 2 {
            Kind::Disconnect(k as usize % n)
        } else {
            Kind::Good(k as usize % n)
        };
        let transport = (k % 3) as usize;
        let name = TRANSPORTS[transport];
        k += 1;
        next += period;
        let Ok(permit) = in_flight.clone().try_acquire_owned() else {
            record(&tally, name, kind, Got::Lost("client backlog: too many in flight".into()), &ex);
            continue;
        };
        let (ex, tally) = (ex.clone(), tally.clone());
        match (kind, transport) {
            (Kind::Disconnect(i), t) => {
                let (c, h, url) = (client.clone(), http_client.clone(), http_url.clone());
                tasks.spawn(async move {
                    disconnect(t, c, h, url, ex.clone(), i).await;
                    record(&tally, name, kind, Got::Lost(String::new()), &ex);
                    drop(permit);
                });
            }
            (_, 1) => {
                let req = match kind {
                    Kind::Good(i) => ex.requests[i].clone(),
                    _ => ex.bad.clone(),
                };
                // The lane answers it; the permit only paces the dispatch here.
                drop(permit);
                if let Some(lane) = lanes.get(k as usize % STREAM_LANES) {
                    let _ = lane.send((kind, req)).await;
                }
            }
            (_, 0) => {
                let mut c = client.clone();
                tasks.spawn(async move {
                    let req = match kind {
                        Kind::Good(i) => ex.requests[i].clone(),
                        _ => ex.bad.clone(),
                    };
                    let got = unary(&mut c, req).await;
                    record(&tally, name, kind, got, &ex);
                    drop(permit);
                });
            }
            _ => {
                let (h, url) = (http_client.clone(), http_url.clone());
                tasks.spawn(async move {
                    let body = match kind {
                        Kind::Good(i) => ex.json[i].clone(),
                        _ => ex.bad_json.clone(),
                    };
                    let got = http(&h, &url, body).await;
                    record(&tally, name, kind, got, &ex);
                    drop(permit);
                });
            }
        }
    }
    drop(lanes);
    while tasks.join_next().await.is_some() {}
    drop((client, http_client));
    // Let the server close the connections the clients just dropped.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let after = soak.soak_pid.and_then(|p| sample_proc(p, t_s()));
    stop.cancel();
    if let Some(s) = sampler {
        let _ = s.await;
    }

    let tally = std::mem::take(&mut *tally.lock().unwrap_or_else(|p| p.into_inner()));
    let samples = std::mem::take(&mut *samples.lock().unwrap_or_else(|p| p.into_inner()));
    let mut total = Counts::default();
    for c in tally.counts.values() {
        total.add(c);
    }
    let warm_until = soak_start.duration_since(started).as_secs_f64() + duration / 10.0;
    let rss = |s: Option<&ProcSample>| s.map(|s| s.rss_mib);
    let mut report = SoakReport {
        duration_s: duration,
        saturation_fps: sat,
        rate_fps: rate,
        frames: describe,
        by_transport: tally.counts,
        total,
        max_point_diff_m: tally.worst,
        rss_start_mib: rss(before.as_ref()),
        rss_after_warmup_mib: rss(samples.iter().find(|s| s.t_s >= warm_until)),
        rss_end_mib: rss(after.as_ref()),
        rss_max_mib: samples.iter().map(|s| s.rss_mib).reduce(f64::max),
        fds_start: before.map(|s| s.fds),
        fds_end: after.map(|s| s.fds),
        samples,
        load_avg_start,
        load_avg_end: crate::report::load_avg(),
        failures: tally.examples,
    };
    let t = &report.total;
    let mut failed = Vec::new();
    if t.wrong + t.lost + t.bad_wrong > 0 {
        failed.push(format!("{} wrong, {} lost, {} bad frames without their error", t.wrong, t.lost, t.bad_wrong));
    }
    if let (Some(w), Some(e)) = (report.rss_after_warmup_mib, report.rss_end_mib) {
        if e - w > soak.soak_rss_growth_mib {
            failed.push(format!("RSS grew {:.1} MiB after the warm-up (limit {})", e - w, soak.soak_rss_growth_mib));
        }
    }
    if let (Some(s), Some(e)) = (report.fds_start, report.fds_end) {
        if e > s + FD_SLACK {
            failed.push(format!("{e} open fds at the end, {s} before"));
        }
    }
    let examples = std::mem::take(&mut report.failures);
    report.failures = failed.iter().cloned().chain(examples).collect();
    print(&report);
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_vec_pretty(&report)?)?;
        println!("wrote {}", p.display());
    }
    if !failed.is_empty() {
        anyhow::bail!("soak failed: {}", failed.join("; "));
    }
    Ok(())
}

fn print(r: &SoakReport) {
    println!("\ntransport      sent  answered  wrong  refused   lost  bad(sent/wrong)  disconnects");
    let row = |name: &str, c: &Counts| {
        println!(
            "{name:<12} {:>6} {:>9} {:>6} {:>8} {:>6} {:>9}/{:<6} {:>11}",
            c.sent,
            c.answered,
            c.wrong,
            c.refused_total(),
            c.lost,
            c.bad_sent,
            c.bad_wrong,
            c.disconnects
        );
    };
    for (name, c) in &r.by_transport {
        row(name, c);
    }
    row("all", &r.total);
    if !r.total.refused.is_empty() {
        println!("refused by reason: {:?}", r.total.refused);
    }
    let mib = |v: Option<f64>| v.map_or("?".into(), |v| format!("{v:.1}"));
    println!(
        "server RSS MiB: start {}, after warm-up {}, end {}, max {}; open fds: start {}, end {}",
        mib(r.rss_start_mib),
        mib(r.rss_after_warmup_mib),
        mib(r.rss_end_mib),
        mib(r.rss_max_mib),
        r.fds_start.map_or("?".into(), |v| v.to_string()),
        r.fds_end.map_or("?".into(), |v| v.to_string()),
    );
    println!("largest virtual point difference from the references: {} m", r.max_point_diff_m);
    for f in &r.failures {
        println!("FAIL: {f}");
    }
}

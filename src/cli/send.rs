//! `wysiwyd send`: a small gRPC client that sends frames to a running
//! service and prints what came back (the README's demo uses it).

use crate::client::{connect_grpc, percentile, CredentialArgs, SourceArgs};
use clap::Args;
use std::time::{Duration, Instant};
use wysiwyd_core::frame::Method;
use wysiwyd_proto as proto;
use wysiwyd_server::proto_map::{method_to_proto, timings_from_proto};

#[derive(Args, Debug)]
pub struct SendArgs {
    /// The service's gRPC address.
    #[arg(long, env = "WYSIWYD_GRPC_URL", default_value = "http://127.0.0.1:50051")]
    pub grpc: String,

    #[command(flatten)]
    pub source: SourceArgs,

    /// Method: wysiwyd (IFST + MDCNet), nearest or ipbasic.
    #[arg(long, env = "WYSIWYD_METHOD", default_value = Method::default().name())]
    pub method: String,

    /// Ask for this min_confidence (0 = never abstain; default: the server's --min-confidence).
    #[arg(long, env = "WYSIWYD_SEND_MIN_CONFIDENCE", value_parser = super::core_args::unit_interval)]
    pub min_confidence: Option<f32>,

    /// Ask for this edge_trim_px (0 = keep the points at the mask's edge; default: the server's --edge-trim-px).
    #[arg(long, env = "WYSIWYD_SEND_EDGE_TRIM_PX",
          value_parser = super::core_args::edge_trim_px())]
    pub edge_trim_px: Option<u32>,

    /// Send the frame this many times (unary calls one after another, or one stream).
    #[arg(long, env = "WYSIWYD_COUNT", default_value_t = 1)]
    pub count: usize,

    /// Unary calls in flight at once (each worker sends count / concurrency frames).
    #[arg(long, env = "WYSIWYD_CONCURRENCY", default_value_t = 1)]
    pub concurrency: usize,

    /// Use the bidirectional DensifyStream instead of unary calls.
    #[arg(long, env = "WYSIWYD_STREAM")]
    pub stream: bool,

    /// Wait up to this many seconds for the service to become reachable.
    #[arg(long, env = "WYSIWYD_CONNECT_TIMEOUT_S", default_value_t = 60.0)]
    pub connect_timeout_s: f64,

    /// TLS and the bearer token of a server that needs them.
    #[command(flatten)]
    pub credentials: CredentialArgs,
}

pub async fn run(args: SendArgs) -> anyhow::Result<()> {
    let method = super::output_args::parse_method(&args.method)?;
    let source = args.source.load()?;
    let options = proto::Options {
        method: method_to_proto(method) as i32,
        min_confidence: args.min_confidence,
        edge_trim_px: args.edge_trim_px,
        ..proto::Options::default()
    };
    let request = source.to_request(options);
    let credentials = args.credentials.load()?;
    let timeout = Duration::from_secs_f64(args.connect_timeout_s.max(0.0));
    let mut client = connect_grpc(&args.grpc, timeout, &credentials).await?;
    println!(
        "sending frame {} ({} points, {} instances) to {} x{} ({})",
        source.id,
        source.points.len(),
        source.instances.len(),
        args.grpc,
        args.count.max(1),
        if args.stream { "stream" } else { "unary" }
    );
    let mut responses = Vec::new();
    let mut latencies = Vec::new();
    if args.stream {
        let frames: Vec<_> = (0..args.count.max(1)).map(|_| request.clone()).collect();
        let started = Instant::now();
        let mut stream = client.densify_stream(tokio_stream::iter(frames)).await?.into_inner();
        while let Some(msg) = stream.message().await? {
            match msg.outcome {
                Some(proto::densify_stream_response::Outcome::Result(r)) => responses.push(r),
                Some(proto::densify_stream_response::Outcome::Error(e)) => {
                    anyhow::bail!("frame {}: {} {}: {}", msg.frame_id, e.code, e.field, e.message)
                }
                None => anyhow::bail!("frame {}: empty stream message", msg.frame_id),
            }
        }
        latencies.push(started.elapsed() / (responses.len().max(1) as u32));
    } else {
        let workers = args.concurrency.clamp(1, args.count.max(1));
        let started = Instant::now();
        let mut tasks = Vec::new();
        for w in 0..workers {
            let n = args.count.max(1) / workers + usize::from(w < args.count.max(1) % workers);
            let (mut client, request) = (client.clone(), request.clone());
            tasks.push(tokio::spawn(async move {
                let mut out = Vec::new();
                for _ in 0..n {
                    let t = Instant::now();
                    let r = client.densify(request.clone()).await;
                    out.push(r.map(|r| (t.elapsed(), r.into_inner())));
                }
                out
            }));
        }
        for task in tasks {
            for r in task.await? {
                let (latency, response) = r.map_err(|s| anyhow::anyhow!("{:?}: {}", s.code(), s.message()))?;
                latencies.push(latency);
                responses.push(response);
            }
        }
        let wall = started.elapsed().as_secs_f64();
        println!(
            "{} frames in {:.2} s with {} in flight: {:.1} frames/s",
            responses.len(),
            wall,
            workers,
            responses.len() as f64 / wall.max(1e-9)
        );
    }
    let Some(last) = responses.last() else { anyhow::bail!("no response") };
    print_response(last);
    let timings: Vec<_> = responses.iter().filter_map(|r| r.timings).map(timings_from_proto).collect();
    super::report::print_timings(&timings);
    let mut ms: Vec<f64> = latencies.iter().map(|d| d.as_secs_f64() * 1000.0).collect();
    ms.sort_unstable_by(f64::total_cmp);
    let pct = |q: f64| percentile(&ms, q).unwrap_or(f64::NAN);
    println!("client round trip: p50 {:.2} ms, p90 {:.2} ms, max {:.2} ms", pct(0.5), pct(0.9), pct(1.0));
    Ok(())
}

fn print_response(r: &proto::DensifyResponse) {
    println!("frame {} served by {}", r.frame_id, r.contract);
    println!(
        "{:>4}  {:<12} {:>8} {:>6} {:>8} {:>5}  {:<8} note",
        "id", "class", "frustum", "kept", "virtual", "conf", "method"
    );
    let mut total = 0;
    for i in &r.instances {
        let method = proto::Method::try_from(i.method).map(|m| m.as_str_name()).unwrap_or("?");
        println!(
            "{:>4}  {:<12} {:>8} {:>6} {:>8} {:>5}  {:<8} {}",
            i.id,
            i.class_name,
            i.frustum_count,
            i.kept_count,
            i.virtual_count,
            super::report::confidence_cell(i.confidence),
            method.trim_start_matches("METHOD_").to_lowercase(),
            i.fallback_reason
        );
        total += i.virtual_count;
        if let Some(p) = i.virtual_points.chunks_exact(16).next() {
            let f =
                |k: usize| p.get(k * 4..k * 4 + 4).and_then(|b| b.try_into().ok()).map_or(f32::NAN, f32::from_le_bytes);
            println!("      first virtual point: x {:.2} y {:.2} z {:.2} (lidar frame)", f(0), f(1), f(2));
        }
    }
    println!("{total} virtual points in all");
}

//! The `wysiwyd-bench` command line. Every flag can also be set by an
//! environment variable (`WYSIWYD_BENCH_*`, plus the service's own
//! `WYSIWYD_*` for the input and core flags it shares with `wysiwyd`).

use crate::schedule::Arrivals;
use crate::target::{Body, GrpcMode};
use clap::Parser;
use std::path::PathBuf;
use wysiwyd::cli::core_args::CoreArgs;
use wysiwyd::client::SourceArgs;
use wysiwyd_data::synth::Split;

/// Load generator for the wysiwyd service: latency, throughput, errors and
/// the server's stage breakdown per load level, and the service overhead
/// over the same models run in-process.
#[derive(Parser, Debug, Clone)]
#[command(name = "wysiwyd-bench", version, about, long_about = None)]
pub struct BenchArgs {
    /// Service to load: grpc://host:port or http://host:port. Repeat (or
    /// comma-separate) to measure several in one run.
    #[arg(long = "target", env = "WYSIWYD_BENCH_TARGET", value_delimiter = ',')]
    pub targets: Vec<String>,

    /// gRPC targets: one bidirectional DensifyStream per worker instead of unary calls.
    #[arg(long, env = "WYSIWYD_BENCH_STREAM")]
    pub stream: bool,

    /// gRPC targets: measure each of these call kinds in turn (overrides --stream).
    #[arg(long, env = "WYSIWYD_BENCH_GRPC_MODES", value_enum, value_delimiter = ',')]
    pub grpc_modes: Vec<GrpcMode>,

    /// HTTP targets: request body (comma-separate to measure both).
    #[arg(long, env = "WYSIWYD_BENCH_BODY", value_enum, value_delimiter = ',', default_value = "protobuf")]
    pub body: Vec<Body>,

    /// Start the service in this process, listening on the targets'
    /// addresses (port 0 = any free port), so one command gives the whole
    /// report. The core flags (--models, --ifst-queue, ...) configure it.
    #[arg(long, env = "WYSIWYD_BENCH_SPAWN_SERVER")]
    pub spawn_server: bool,

    #[command(flatten)]
    pub source: SourceArgs,

    /// Use N synthetic frames made in-process by `wysiwyd synth`'s generator.
    #[arg(long, env = "WYSIWYD_BENCH_SYNTHETIC", conflicts_with_all = ["reference", "kitti"])]
    pub synthetic: Option<u32>,

    /// Seed of the synthetic frames (with --split, as `wysiwyd synth --seed`).
    #[arg(long, env = "WYSIWYD_BENCH_SEED", default_value_t = 0)]
    pub seed: u64,

    /// Seed stream of the synthetic frames (as `wysiwyd synth --split`).
    #[arg(long, env = "WYSIWYD_BENCH_SPLIT", value_enum, default_value_t = Split::Train)]
    pub split: Split,

    /// Method requested: wysiwyd (IFST + MDCNet), nearest or ipbasic.
    #[arg(long, env = "WYSIWYD_BENCH_METHOD", default_value = "wysiwyd")]
    pub method: String,

    /// `options.deadline_ms` of every request (0 = none).
    #[arg(long, env = "WYSIWYD_BENCH_DEADLINE_MS", default_value_t = 0)]
    pub deadline_ms: u32,

    /// Unary gRPC: also set `--deadline-ms` as each call's deadline
    /// (`grpc-timeout`), as a gRPC client's deadline does: the server may then
    /// refuse a call at its headers, unread, and the client gives up on a
    /// call at its deadline (counted as DEADLINE_EXCEEDED_AT_CLIENT).
    #[arg(long, env = "WYSIWYD_BENCH_GRPC_TIMEOUT")]
    pub grpc_timeout: bool,

    /// `options.pixel_stride` of every request.
    #[command(flatten)]
    pub stride: wysiwyd::cli::output_args::PixelStride,

    /// Closed loop: requests in flight, one level per value (default 1).
    #[arg(long, env = "WYSIWYD_BENCH_CONCURRENCY", value_delimiter = ',', conflicts_with = "rate")]
    pub concurrency: Vec<usize>,

    /// Open loop: requests per second, one level per value.
    #[arg(long, env = "WYSIWYD_BENCH_RATE", value_delimiter = ',')]
    pub rate: Vec<f64>,

    /// Open loop: arrival process.
    #[arg(long, env = "WYSIWYD_BENCH_ARRIVALS", value_enum, default_value_t = Arrivals::Constant)]
    pub arrivals: Arrivals,

    /// Open loop: seed of the Poisson arrivals.
    #[arg(long, env = "WYSIWYD_BENCH_ARRIVAL_SEED", default_value_t = 1)]
    pub arrival_seed: u64,

    /// Open loop: most requests in flight; an arrival beyond it is counted as a CLIENT_BACKLOG error.
    #[arg(long, env = "WYSIWYD_BENCH_MAX_IN_FLIGHT", default_value_t = 256)]
    pub max_in_flight: usize,

    /// Length of one measurement window, seconds.
    #[arg(long, env = "WYSIWYD_BENCH_DURATION", default_value_t = 3.0)]
    pub duration: f64,

    /// Length of one measurement window in completed requests (replaces --duration).
    #[arg(long, env = "WYSIWYD_BENCH_REQUESTS")]
    pub requests: Option<usize>,

    /// Warm-up before the first window of every level, seconds (its requests are not counted).
    #[arg(long, env = "WYSIWYD_BENCH_WARMUP", default_value_t = 1.0)]
    pub warmup: f64,

    /// Windows are repeated until the last three agree within this percentage
    /// (throughput and p50 latency), as perf_analyzer does.
    #[arg(long, env = "WYSIWYD_BENCH_STABILITY_PCT", default_value_t = 10.0)]
    pub stability_pct: f64,

    /// Give up on stability after this many windows (the level is then marked unstable).
    #[arg(long, env = "WYSIWYD_BENCH_MAX_WINDOWS", default_value_t = 10)]
    pub max_windows: usize,

    /// Write the report as JSON: `levels` has one record per load level.
    #[arg(long, env = "WYSIWYD_BENCH_JSON")]
    pub json: Option<PathBuf>,

    /// Write one CSV row per load level.
    #[arg(long, env = "WYSIWYD_BENCH_CSV")]
    pub csv: Option<PathBuf>,

    /// Draw latency against throughput and the stage breakdown against the paper's 58 ms (PNG).
    #[arg(long, env = "WYSIWYD_BENCH_PLOT")]
    pub plot: Option<PathBuf>,

    /// Only time IFST and MDCNet in-process (the service's sessions and batchers), no service.
    #[arg(long, env = "WYSIWYD_BENCH_MODEL_ONLY")]
    pub model_only: bool,

    /// After the load levels, also run the model-only mode on the same frames
    /// and report the service overhead (end-to-end p50 over pure model compute).
    #[arg(long, env = "WYSIWYD_BENCH_OVERHEAD")]
    pub overhead: bool,

    /// Model-only mode: passes over the frames.
    #[arg(long, env = "WYSIWYD_BENCH_MODEL_REPEATS", default_value_t = 21)]
    pub model_repeats: usize,

    /// Also time one batch of each model at these batch sizes (real instances of the frames).
    #[arg(long, env = "WYSIWYD_BENCH_BATCH_SIZES", value_delimiter = ',')]
    pub batch_sizes: Vec<usize>,

    /// Runs per batch size (the median is reported).
    #[arg(long, env = "WYSIWYD_BENCH_BATCH_REPEATS", default_value_t = 11)]
    pub batch_repeats: usize,

    /// Profile both models with ONNX Runtime's per-node profiler on the frames' real batches
    /// (as batched at one frame in flight) and report time per op type and a roofline estimate;
    /// the raw Chrome-trace profiles are written to this folder.
    #[arg(long, env = "WYSIWYD_BENCH_PROFILE_OPS")]
    pub profile_ops: Option<PathBuf>,

    /// Passes over the frames' batches for --profile-ops.
    #[arg(long, env = "WYSIWYD_BENCH_PROFILE_PASSES", default_value_t = 5)]
    pub profile_passes: usize,

    /// Wait up to this many seconds for an external target to become reachable.
    #[arg(long, env = "WYSIWYD_BENCH_CONNECT_TIMEOUT_S", default_value_t = 60.0)]
    pub connect_timeout_s: f64,

    /// TLS and the bearer token of an external target (gRPC transports only).
    #[command(flatten)]
    pub credentials: wysiwyd::client::CredentialArgs,

    #[command(flatten)]
    pub soak: crate::soak::SoakArgs,

    #[command(flatten)]
    pub core: CoreArgs,
}

//! `wysiwyd serve`: the gRPC + HTTP service on the given (default: bundled) models.
//!
//! The listeners are bound first, so from the first moment `/health/live`
//! answers 200 and readiness answers "loading" (HTTP 503, gRPC
//! NOT_SERVING); the models are then loaded, checked and warmed, and the
//! service turns ready. A model that fails its checks stops the process.

use super::core_args::{positive_ms, CoreArgs, Density};
use clap::{Args, ValueEnum};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::core::ms;
use wysiwyd_core::Core;
use wysiwyd_server::{FrameLimits, ServeConfig, TlsPaths, TransportConfig};

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Address of the gRPC server (Densifier, health checking, reflection).
    #[arg(long, env = "WYSIWYD_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,

    /// Address of the HTTP server (/v1/densify, /health/live, /health/ready, /metrics, /v1/info).
    #[arg(long, env = "WYSIWYD_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,

    /// Serve /metrics on this address instead of the HTTP port (e.g. 0.0.0.0:9090, kept off the API port).
    #[arg(long, env = "WYSIWYD_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,

    /// Seconds in-flight frames may take to finish after SIGTERM or ctrl-c.
    #[arg(long, env = "WYSIWYD_DRAIN_TIMEOUT_S", default_value_t = CoreConfig::default().drain_timeout.as_secs_f64())]
    pub drain_timeout_s: f64,

    /// PEM certificate chain (leaf first): serve TLS on every port (with --tls-key). Plain TCP without it.
    #[arg(long, env = "WYSIWYD_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,

    /// PEM private key of --tls-cert.
    #[arg(long, env = "WYSIWYD_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,

    /// PEM CA(s): require client certificates signed by it (mTLS; needs --tls-cert).
    #[arg(long, env = "WYSIWYD_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,

    /// File of accepted bearer tokens, one per line (blank lines and # comments skipped): every call must
    /// send `authorization: Bearer <token>`, else UNAUTHENTICATED / 401.
    #[arg(long, env = "WYSIWYD_AUTH_TOKEN_FILE")]
    pub auth_token_file: Option<PathBuf>,

    /// Health checks (gRPC health, /health/live, /health/ready) need no token (for probes that send none).
    #[arg(long, env = "WYSIWYD_AUTH_EXEMPT_HEALTH", requires = "auth_token_file")]
    pub auth_exempt_health: bool,

    /// Most frames in flight over every transport together; over the limit in force a frame is refused at
    /// once (RESOURCE_EXHAUSTED / 429, reason TOO_MANY_FRAMES, with a retry hint).
    #[arg(long, env = "WYSIWYD_MAX_IN_FLIGHT_FRAMES", value_parser = at_least_one(),
          default_value_t = FrameLimits::default().max_in_flight as u64)]
    pub max_in_flight_frames: u64,

    /// The global frame limit: `adaptive` starts at 16 and moves between --min-in-flight-frames and
    /// --max-in-flight-frames (cut by a tenth when frames miss their deadlines, grown while they are answered
    /// in time); `fixed` is --max-in-flight-frames.
    #[arg(long, env = "WYSIWYD_IN_FLIGHT_LIMIT", value_enum, default_value_t = LimitMode::Adaptive)]
    pub in_flight_limit: LimitMode,

    /// The least the adaptive frame limit falls to.
    #[arg(long, env = "WYSIWYD_MIN_IN_FLIGHT_FRAMES", value_parser = at_least_one(),
          default_value_t = FrameLimits::default().min_in_flight as u64)]
    pub min_in_flight_frames: u64,

    /// Most frames in flight from one client connection (HTTP/2: all its calls and streams); over it a
    /// frame is refused at once (RESOURCE_EXHAUSTED / 429, reason TOO_MANY_FRAMES_ON_CONNECTION).
    #[arg(long, env = "WYSIWYD_MAX_FRAMES_PER_CONNECTION", value_parser = at_least_one(),
          default_value_t = FrameLimits::default().per_connection as u64)]
    pub max_frames_per_connection: u64,

    /// Frames of one DensifyStream processed at once; the stream reads no more until one is answered
    /// (backpressure, not an error).
    #[arg(long, env = "WYSIWYD_MAX_FRAMES_PER_STREAM", value_parser = at_least_one(),
          default_value_t = FrameLimits::default().per_stream as u64)]
    pub max_frames_per_stream: u64,

    /// HTTP/1: ms a client has to send a request's head (also: a new connection's first bytes, an idle
    /// keep-alive connection's next request) before its connection is closed; 0 = no limit.
    #[arg(long, env = "WYSIWYD_HTTP_HEADER_TIMEOUT_MS", default_value_t = millis(TransportConfig::default().header_read_timeout))]
    pub http_header_timeout_ms: u64,

    /// HTTP: ms a request's body may take to arrive after its head, else 408 (BODY_READ_TIMEOUT); 0 = no limit.
    #[arg(long, env = "WYSIWYD_HTTP_BODY_TIMEOUT_MS", default_value_t = millis(TransportConfig::default().body_read_timeout))]
    pub http_body_timeout_ms: u64,

    /// HTTP/2 (gRPC and HTTP ports): most concurrent streams (calls) per connection.
    #[arg(long, env = "WYSIWYD_HTTP2_MAX_CONCURRENT_STREAMS",
          default_value_t = TransportConfig::default().http2_max_concurrent_streams)]
    pub http2_max_concurrent_streams: u32,

    /// HTTP/2: flow-control window of a call's request body, bytes (a reference frame's request is ~2 MB).
    #[arg(long, env = "WYSIWYD_HTTP2_STREAM_WINDOW_BYTES", value_parser = window_bytes(),
          default_value_t = TransportConfig::default().http2_stream_window)]
    pub http2_stream_window_bytes: u32,

    /// HTTP/2: flow-control window of a connection, shared by all its calls' request bodies, bytes.
    #[arg(long, env = "WYSIWYD_HTTP2_CONNECTION_WINDOW_BYTES", value_parser = window_bytes(),
          default_value_t = TransportConfig::default().http2_connection_window)]
    pub http2_connection_window_bytes: u32,

    /// HTTP/2: the largest frame a client may send, bytes (16384 .. 16777215).
    #[arg(long, env = "WYSIWYD_HTTP2_MAX_FRAME_BYTES",
          value_parser = clap::value_parser!(u32).range(16_384..=16_777_215),
          default_value_t = TransportConfig::default().http2_max_frame)]
    pub http2_max_frame_bytes: u32,

    /// HTTP/2: seconds between keepalive PINGs on a connection; 0 = none.
    #[arg(long, env = "WYSIWYD_HTTP2_KEEPALIVE_INTERVAL_S",
          default_value_t = secs(TransportConfig::default().http2_keepalive_interval))]
    pub http2_keepalive_interval_s: f64,

    /// HTTP/2: seconds a keepalive PING may go unanswered before the connection is closed.
    #[arg(long, env = "WYSIWYD_HTTP2_KEEPALIVE_TIMEOUT_S",
          default_value_t = TransportConfig::default().http2_keepalive_timeout.as_secs_f64())]
    pub http2_keepalive_timeout_s: f64,

    /// TCP keepalive: seconds idle before the first probe, on every accepted connection; 0 = off.
    #[arg(long, env = "WYSIWYD_TCP_KEEPALIVE_S", default_value_t = secs(TransportConfig::default().tcp_keepalive))]
    pub tcp_keepalive_s: f64,

    /// Seconds after which a connection is closed gracefully (HTTP/2 GOAWAY: calls in progress finish),
    /// so clients reconnect and spread over replicas; 0 = no maximum.
    #[arg(long, env = "WYSIWYD_MAX_CONNECTION_AGE_S", default_value_t = secs(TransportConfig::default().max_connection_age))]
    pub max_connection_age_s: f64,

    #[command(flatten)]
    pub core: CoreArgs,
}

/// `--in-flight-limit`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LimitMode {
    Adaptive,
    Fixed,
}

fn at_least_one() -> clap::builder::RangedU64ValueParser<u64> {
    clap::value_parser!(u64).range(1..)
}

/// An HTTP/2 flow-control window: 64 KiB (the protocol's default) .. 2^31 - 1.
fn window_bytes() -> clap::builder::RangedI64ValueParser<u32> {
    clap::value_parser!(u32).range(65_535..=2_147_483_647)
}

fn millis(d: Option<Duration>) -> u64 {
    d.map_or(0, ms)
}

fn secs(d: Option<Duration>) -> f64 {
    d.map_or(0.0, |d| d.as_secs_f64())
}

/// (An absurd value, too large for a Duration, is no limit either.)
fn positive_s(s: f64) -> Option<Duration> {
    Duration::try_from_secs_f64(s).ok().filter(|d| !d.is_zero())
}

impl ServeArgs {
    fn frames(&self) -> FrameLimits {
        let n = |v: u64| usize::try_from(v).unwrap_or(usize::MAX);
        FrameLimits {
            max_in_flight: n(self.max_in_flight_frames),
            min_in_flight: n(self.min_in_flight_frames),
            adaptive: self.in_flight_limit == LimitMode::Adaptive,
            per_connection: n(self.max_frames_per_connection),
            per_stream: n(self.max_frames_per_stream),
        }
    }

    fn transport(&self) -> TransportConfig {
        TransportConfig {
            header_read_timeout: positive_ms(self.http_header_timeout_ms),
            body_read_timeout: positive_ms(self.http_body_timeout_ms),
            http2_max_concurrent_streams: self.http2_max_concurrent_streams.max(1),
            http2_stream_window: self.http2_stream_window_bytes,
            http2_connection_window: self.http2_connection_window_bytes,
            http2_max_frame: self.http2_max_frame_bytes,
            http2_keepalive_interval: positive_s(self.http2_keepalive_interval_s),
            http2_keepalive_timeout: Duration::try_from_secs_f64(self.http2_keepalive_timeout_s)
                .unwrap_or(TransportConfig::default().http2_keepalive_timeout),
            tcp_keepalive: positive_s(self.tcp_keepalive_s),
            max_connection_age: positive_s(self.max_connection_age_s),
        }
    }
}

pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = args.core.to_config(Density::Service);
    config.drain_timeout = Duration::from_secs_f64(args.drain_timeout_s.max(0.0));
    let (frames, transport) = (args.frames(), args.transport());
    let tls = match (args.tls_cert, args.tls_key) {
        (Some(cert), Some(key)) => Some(TlsPaths { cert, key, client_ca: args.tls_client_ca }),
        _ => None,
    };
    let serve = ServeConfig {
        metrics_addr: args.metrics_addr,
        frames,
        transport,
        tls,
        auth_token_file: args.auth_token_file,
        auth_exempt_health: args.auth_exempt_health,
        ..ServeConfig::for_core(&config, args.grpc_addr, args.http_addr)
    };
    let servers = wysiwyd_server::bind(serve).await?;
    tracing::info!(models = %config.models_dir.display(), "listening (not ready); loading models");
    servers.run_loading(Core::start(config), shutdown_signal()).await
}

/// Resolves on SIGTERM (Kubernetes) or ctrl-c.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown requested: draining");
}

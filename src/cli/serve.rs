//! `wysiwyd serve`: the gRPC + HTTP service on the given (default: bundled) models.
//!
//! The listeners are bound first, so from the first moment `/health/live`
//! answers 200 and readiness answers "loading" (HTTP 503, gRPC
//! NOT_SERVING); the models are then loaded, checked and warmed, and the
//! service turns ready. A model that fails its checks stops the process.

use super::core_args::CoreArgs;
use clap::Args;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::Core;
use wysiwyd_server::{ServeConfig, TlsPaths};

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

    #[command(flatten)]
    pub core: CoreArgs,
}

pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = args.core.to_config();
    config.drain_timeout = Duration::from_secs_f64(args.drain_timeout_s.max(0.0));
    let tls = match (args.tls_cert, args.tls_key) {
        (Some(cert), Some(key)) => Some(TlsPaths { cert, key, client_ca: args.tls_client_ca }),
        _ => None,
    };
    let serve = ServeConfig {
        metrics_addr: args.metrics_addr,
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

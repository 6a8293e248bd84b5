//! `wysiwyd serve`: the gRPC + HTTP service on the given (default: bundled) models.

use super::core_args::CoreArgs;
use clap::Args;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use wysiwyd_core::Core;

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Address of the gRPC server (Densifier, health checking, reflection).
    #[arg(long, env = "WYSIWYD_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,

    /// Address of the HTTP server (/v1/densify, /health/live, /health/ready, /metrics, /v1/info).
    #[arg(long, env = "WYSIWYD_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,

    /// Seconds in-flight frames may take to finish after SIGTERM or ctrl-c.
    #[arg(long, env = "WYSIWYD_DRAIN_TIMEOUT_S", default_value_t = 10.0)]
    pub drain_timeout_s: f64,

    #[command(flatten)]
    pub core: CoreArgs,
}

pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = args.core.to_config();
    config.drain_timeout = Duration::from_secs_f64(args.drain_timeout_s.max(0.0));
    let _ = wysiwyd_server::exporter::install();
    tracing::info!(models = %config.models_dir.display(), "loading models");
    let core = Arc::new(Core::start(config).await.map_err(|e| anyhow::anyhow!("{e}"))?);
    tracing::info!(grpc = %args.grpc_addr, http = %args.http_addr, "serving");
    wysiwyd_server::serve(core, args.grpc_addr, args.http_addr, shutdown_signal()).await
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

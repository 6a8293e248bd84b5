//! Both servers over one core: binding, health, reflection, and the
//! graceful drain.
//!
//! Drain order, so load balancers stop sending before anything is refused:
//! 1. readiness false (`/health/ready` 503, gRPC health NOT_SERVING);
//! 2. stop accepting connections; open gRPC streams stop reading new
//!    frames, finish the ones in flight and end with UNAVAILABLE;
//! 3. in-flight requests get `config.drain_timeout` to finish; whatever
//!    is still running then is abandoned;
//! 4. the core's batchers stop (`Core::shutdown`).

use super::grpc::DensifierService;
use super::http;
use super::process::Shared;
use crate::proto;
use crate::proto::densifier_server::DensifierServer;
use anyhow::Context as _;
use std::future::{Future, IntoFuture};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tonic::transport::server::TcpIncoming;
use tonic_health::server::HealthReporter;
use tonic_health::ServingStatus;
use wysiwyd_core::config::Limits;
use wysiwyd_core::Core;

/// How often readiness is copied from the core to the gRPC health service.
const READINESS_POLL: Duration = Duration::from_millis(50);

/// Largest request body, gRPC message or HTTP body: the points of a
/// `max_points` frame as base64 (JSON is the larger form) plus room for
/// masks, which as bitmaps or uncompressed runs can be several MiB.
pub fn max_request_bytes(limits: &Limits) -> usize {
    limits.max_points.saturating_mul(16).saturating_mul(4) / 3 + (24 << 20)
}

/// The running servers and what is needed to drain them.
pub struct Servers {
    /// Bound gRPC address (learn the port after binding port 0).
    pub grpc: SocketAddr,
    /// Bound HTTP address.
    pub http: SocketAddr,
    core: Arc<Core>,
    health: HealthReporter,
    stop: CancellationToken,
    grpc_task: JoinHandle<Result<(), tonic::transport::Error>>,
    http_task: JoinHandle<std::io::Result<()>>,
}

/// Serves until `shutdown` resolves, then drains (see the module docs).
pub async fn serve(
    core: Arc<Core>,
    grpc_addr: SocketAddr,
    http_addr: SocketAddr,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    start(core, grpc_addr, http_addr).await?.run_until(shutdown).await
}

async fn set_health(reporter: &HealthReporter, serving: bool) {
    let status = if serving { ServingStatus::Serving } else { ServingStatus::NotServing };
    reporter.set_service_status("", status).await;
    reporter.set_service_status(proto::densifier_server::SERVICE_NAME, status).await;
}

/// Mirrors the core's readiness into gRPC health until the drain starts.
async fn watch_readiness(core: Arc<Core>, health: HealthReporter, stop: CancellationToken) {
    let mut serving = false;
    loop {
        let ready = core.is_ready() && !stop.is_cancelled();
        if ready != serving {
            set_health(&health, ready).await;
            serving = ready;
        }
        tokio::select! {
            _ = stop.cancelled() => break,
            _ = tokio::time::sleep(READINESS_POLL) => {}
        }
    }
    set_health(&health, false).await;
}

/// Binds both addresses (port 0 picks a free port; see [`Servers`] for the
/// result) and starts serving. Health reports NOT_SERVING until the core is
/// ready.
pub async fn start(core: Arc<Core>, grpc_addr: SocketAddr, http_addr: SocketAddr) -> anyhow::Result<Servers> {
    let metrics = crate::exporter::install();
    let shared = Arc::new(Shared::new(core.clone()));
    let stop = CancellationToken::new();
    let grpc_listener = TcpListener::bind(grpc_addr).await.with_context(|| format!("binding gRPC on {grpc_addr}"))?;
    let http_listener = TcpListener::bind(http_addr).await.with_context(|| format!("binding HTTP on {http_addr}"))?;
    let grpc = grpc_listener.local_addr()?;
    let http = http_listener.local_addr()?;

    let (health, health_service) = tonic_health::server::health_reporter();
    set_health(&health, false).await;
    tokio::spawn(watch_readiness(core.clone(), health.clone(), stop.clone()));

    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .context("building the gRPC reflection service")?;
    let request_limit = max_request_bytes(core.limits());
    let densifier = DensifierServer::new(DensifierService::new(shared.clone(), stop.clone()))
        .max_decoding_message_size(request_limit)
        .max_encoding_message_size(proto::MAX_MESSAGE_BYTES);
    let grpc_future = tonic::transport::Server::builder()
        .add_service(health_service)
        .add_service(reflection)
        .add_service(densifier)
        .serve_with_incoming_shutdown(
            TcpIncoming::from(grpc_listener).with_nodelay(Some(true)),
            stop.clone().cancelled_owned(),
        );
    let grpc_task = tokio::spawn(grpc_future);

    let app = http::router(shared, metrics, request_limit);
    let http_future =
        axum::serve(http_listener, app).with_graceful_shutdown(stop.clone().cancelled_owned()).into_future();
    let http_task = tokio::spawn(http_future);

    tracing::info!(%grpc, %http, "listening");
    Ok(Servers { grpc, http, core, health, stop, grpc_task, http_task })
}

impl Servers {
    /// Serves until `signal` resolves, then drains. A server that fails on
    /// its own ends this early with its error (after stopping the other).
    pub async fn run_until(mut self, signal: impl Future<Output = ()>) -> anyhow::Result<()> {
        let failed = tokio::select! {
            _ = signal => None,
            r = &mut self.grpc_task => Some(("gRPC", flatten(r.map(|r| r.map_err(anyhow::Error::from))))),
            r = &mut self.http_task => Some(("HTTP", flatten(r.map(|r| r.map_err(anyhow::Error::from))))),
        };
        match failed {
            None => self.shutdown().await,
            Some((which, result)) => {
                self.core.set_draining();
                self.stop.cancel();
                self.grpc_task.abort();
                self.http_task.abort();
                match result {
                    Ok(()) => anyhow::bail!("the {which} server stopped on its own"),
                    Err(e) => Err(e.context(format!("the {which} server failed"))),
                }
            }
        }
    }

    /// Drains and stops both servers (see the module docs for the order).
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        let drain_timeout = self.core.config().drain_timeout;
        self.core.set_draining();
        set_health(&self.health, false).await;
        tracing::info!(?drain_timeout, "draining: not ready, no new connections");
        self.stop.cancel();
        let both = async { tokio::join!(&mut self.grpc_task, &mut self.http_task) };
        match tokio::time::timeout(drain_timeout, both).await {
            Ok((g, h)) => {
                let g = flatten(g.map(|r| r.map_err(anyhow::Error::from)));
                let h = flatten(h.map(|r| r.map_err(anyhow::Error::from)));
                self.core.shutdown().await;
                g.context("the gRPC server failed while draining")?;
                h.context("the HTTP server failed while draining")?;
                tracing::info!("drained");
                Ok(())
            }
            Err(_) => {
                tracing::warn!(?drain_timeout, "drain timeout passed; abandoning the requests still in flight");
                self.grpc_task.abort();
                self.http_task.abort();
                self.core.shutdown().await;
                Ok(())
            }
        }
    }
}

fn flatten(r: Result<anyhow::Result<()>, tokio::task::JoinError>) -> anyhow::Result<()> {
    r.map_err(|e| anyhow::anyhow!("server task ended abnormally: {e}"))?
}

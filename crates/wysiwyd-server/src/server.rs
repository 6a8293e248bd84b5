//! Both servers over one core: binding, health, reflection, and the
//! graceful drain.
//!
//! Startup order, so orchestrators see the truth from the first moment:
//! 1. [`bind`] binds every listener and serves at once: `/health/live`
//!    200, `/health/ready` 503 and gRPC health NOT_SERVING, frames
//!    UNAVAILABLE ("the models are still loading");
//! 2. the caller loads the core (`Core::start`: load, check, warm up) and
//!    [`Servers::attach`]es it; readiness then follows the core, which is
//!    false again if a model loses its last worker.
//!
//! Drain order, so load balancers stop sending before anything is refused,
//! and every frame is either answered or plainly refused before it was
//! taken (see `drain` for why the transports are stopped last):
//! 1. readiness false (`/health/ready` 503, gRPC health NOT_SERVING);
//! 2. the listeners close (new connections are refused); a new frame on an
//!    open connection is answered UNAVAILABLE with reason `DRAINING`
//!    (HTTP responses also say `Connection: close`); open gRPC streams stop
//!    reading new frames, answer the ones in flight and end with
//!    UNAVAILABLE `DRAINING`;
//! 3. the frames in flight get the drain timeout to be answered;
//! 4. after [`DRAIN_LINGER`] more of in-band refusals (a client answered
//!    a moment ago learns DRAINING from its next frame), the servers close
//!    their (now idle) connections: HTTP/2 GOAWAY,
//!    HTTP/1 close; responses still being written get what is left of the
//!    drain timeout (at least [`TRANSPORT_GRACE`]);
//! 5. the core's batchers stop (`Core::shutdown`).
//!
//! A drain that runs out of time abandons what is left, logs how many
//! frames that was, and returns an error (so `wysiwyd serve` exits 1).
//!
//! TLS (optionally mutual) and bearer tokens are set in [`ServeConfig`] and
//! apply to every port alike (see [`crate::tls`] and [`crate::auth`]); the
//! drain is the same with them. The files are read and checked before
//! anything is bound, so a bad certificate, key or token file stops the
//! start with a message naming the file.
//!
//! Limits and connection settings (see [`crate::limits`] and
//! [`crate::transport`]) are also in [`ServeConfig`]: frames in flight in
//! all, per connection and per stream; slow HTTP clients (header and body
//! read timeouts); HTTP/2 concurrent streams and keepalive pings; TCP
//! keepalive; and a maximum connection age. [`grpc_builder`] and
//! [`spawn_http`] apply them, the same to both servers where both have
//! the setting.

use super::admit_on_arrival::AdmitOnArrival;
use super::auth::{self, Auth};
use super::drain::{AcceptUntilDraining, ListenUntilDraining};
use super::grpc::DensifierService;
use super::http;
use super::limits::FrameLimits;
use super::process::{Readiness, Shared};
use super::tls::{Tls, TlsPaths};
use super::transport::{self, TransportConfig};
use crate::proto;
use crate::proto::densifier_server::DensifierServer;
use anyhow::Context as _;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;
use tonic_health::server::HealthReporter;
use tonic_health::ServingStatus;
use wysiwyd_core::config::{CoreConfig, Limits};
use wysiwyd_core::Core;

/// How often readiness is copied from the core to the gRPC health service.
const READINESS_POLL: Duration = Duration::from_millis(50);

/// How long new frames keep getting DRAINING in-band once nothing is in
/// flight, before the servers close their connections.
pub const DRAIN_LINGER: Duration = Duration::from_millis(100);

/// Least time the servers get to write the last responses and close their
/// connections once nothing is in flight, even when the drain timeout is
/// (nearly) spent.
pub const TRANSPORT_GRACE: Duration = Duration::from_millis(500);

/// Largest request body, gRPC message or HTTP body: the points of a
/// `max_points` frame as base64 (JSON is the larger form) plus room for
/// masks, which as bitmaps or uncompressed runs can be several MiB.
pub fn max_request_bytes(limits: &Limits) -> usize {
    limits.max_points.saturating_mul(16).saturating_mul(4) / 3 + (24 << 20)
}

/// Where and how to serve. The transport settings (connection limits,
/// timeouts, keep-alive) belong here, applied in [`grpc_builder`] and
/// [`spawn_http`], the one place each server is built.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    pub grpc_addr: SocketAddr,
    pub http_addr: SocketAddr,
    /// `/metrics` on a port of its own; None = on the HTTP port.
    pub metrics_addr: Option<SocketAddr>,
    /// The limits the core will have (they size the request caps at bind).
    pub limits: Limits,
    /// How long in-flight frames may take to finish once draining starts.
    pub drain_timeout: Duration,
    /// TLS on every port (mTLS with a client CA); None = plain TCP.
    pub tls: Option<TlsPaths>,
    /// Bearer tokens every call must send (see [`crate::auth`]); None = no authentication.
    pub auth_token_file: Option<PathBuf>,
    /// Health checks (gRPC health, `/health/*`) need no token.
    pub auth_exempt_health: bool,
    /// Frames in flight: in all, per connection, per stream.
    pub frames: FrameLimits,
    /// Timeouts, keepalive, HTTP/2 streams and connection age.
    pub transport: TransportConfig,
}

impl ServeConfig {
    /// Serves `core`'s limits and drain timeout on these addresses.
    pub fn for_core(config: &CoreConfig, grpc_addr: SocketAddr, http_addr: SocketAddr) -> ServeConfig {
        ServeConfig {
            grpc_addr,
            http_addr,
            metrics_addr: None,
            limits: config.limits.clone(),
            drain_timeout: config.drain_timeout,
            tls: None,
            auth_token_file: None,
            auth_exempt_health: false,
            frames: FrameLimits::default(),
            transport: TransportConfig::default(),
        }
    }
}

/// The running servers and what is needed to drain them.
pub struct Servers {
    /// Bound gRPC address (learn the port after binding port 0).
    pub grpc: SocketAddr,
    /// Bound HTTP address.
    pub http: SocketAddr,
    /// Bound metrics address, when `/metrics` has a port of its own.
    pub metrics: Option<SocketAddr>,
    shared: Arc<Shared>,
    drain_timeout: Duration,
    health: HealthReporter,
    /// Drain step 2: listeners close, new frames DRAINING, streams stop reading.
    draining: CancellationToken,
    /// Drain step 4: the servers close their connections.
    stop: CancellationToken,
    grpc_task: JoinHandle<Result<(), tonic::transport::Error>>,
    http_task: JoinHandle<std::io::Result<()>>,
    metrics_task: Option<JoinHandle<std::io::Result<()>>>,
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

/// Mirrors readiness into gRPC health until the drain starts, and logs
/// each change (loading -> ready, ready -> no model worker, ...).
async fn watch_readiness(shared: Arc<Shared>, health: HealthReporter, stop: CancellationToken) {
    let mut last = Readiness::Loading;
    let mut serving = false;
    loop {
        let now = if stop.is_cancelled() { Readiness::Draining } else { shared.readiness() };
        if now != last {
            match now {
                Readiness::Ready => tracing::info!("ready"),
                other => tracing::warn!(state = other.state(), reason = %other.reason(), "not ready"),
            }
            last = now;
        }
        if now.is_ready() != serving {
            serving = now.is_ready();
            set_health(&health, serving).await;
        }
        tokio::select! {
            _ = stop.cancelled() => break,
            _ = tokio::time::sleep(READINESS_POLL) => {}
        }
    }
    set_health(&health, false).await;
}

/// Binds both addresses (port 0 picks a free port; see [`Servers`] for the
/// result), starts serving and attaches `core`. Health reports NOT_SERVING
/// until the core is ready.
pub async fn start(core: Arc<Core>, grpc_addr: SocketAddr, http_addr: SocketAddr) -> anyhow::Result<Servers> {
    let servers = bind(ServeConfig::for_core(core.config(), grpc_addr, http_addr)).await?;
    servers.attach(core);
    Ok(servers)
}

/// The gRPC server builder: transport-level settings go here (TCP
/// keepalive is set on the accepted sockets, [`bind`]'s `TcpIncoming`:
/// tonic applies its own only to the listeners it binds itself).
fn grpc_builder(cfg: &ServeConfig, tls: Option<&Tls>) -> anyhow::Result<tonic::transport::Server> {
    let t = &cfg.transport;
    let mut builder = tonic::transport::Server::builder()
        .max_concurrent_streams(t.http2_max_concurrent_streams)
        .initial_stream_window_size(t.http2_stream_window)
        .initial_connection_window_size(t.http2_connection_window)
        .max_frame_size(t.http2_max_frame)
        .http2_keepalive_interval(t.http2_keepalive_interval)
        .http2_keepalive_timeout(Some(t.http2_keepalive_timeout));
    if let Some(age) = t.max_connection_age {
        // No `max_connection_age_grace`: calls in progress (a long stream) run to their end.
        builder = builder.max_connection_age(age);
    }
    match tls {
        Some(tls) => builder.tls_config(tls.grpc_config()).context("setting up gRPC TLS"),
        None => Ok(builder),
    }
}

/// Serves `app` on `listener` until `stop`, over TLS when given: the one
/// place an HTTP server is built (the API port and the metrics port), with
/// the connection settings of [`transport::serve_http`]. The listener
/// closes at `accept_until` (the drain's first step on the API port) while
/// open connections are served on until `stop`.
fn spawn_http(
    cfg: &ServeConfig,
    tls: Option<&Tls>,
    listener: TcpListener,
    app: axum::Router,
    accept_until: &CancellationToken,
    stop: &CancellationToken,
) -> std::io::Result<JoinHandle<std::io::Result<()>>> {
    let (settings, stop) = (cfg.transport, stop.clone());
    Ok(match tls {
        Some(tls) => spawn_serve_http(tls.listen(listener, accept_until)?, app, settings, stop),
        None => spawn_serve_http(ListenUntilDraining::new(listener, accept_until)?, app, settings, stop),
    })
}

/// [`transport::serve_http`] on a task of its own, whatever the listener.
fn spawn_serve_http<L>(
    listener: L,
    app: axum::Router,
    settings: TransportConfig,
    stop: CancellationToken,
) -> JoinHandle<std::io::Result<()>>
where
    L: axum::serve::Listener<Addr = SocketAddr>,
    L::Io: transport::TcpSocket,
{
    tokio::spawn(async move {
        transport::serve_http(listener, app, settings, stop).await;
        Ok(())
    })
}

/// What the start-up log says about TLS and authentication (never a token).
fn security_summary(tls: Option<&Tls>, auth: Option<&Auth>) -> (&'static str, String) {
    let tls = match tls {
        None => "off",
        Some(t) if t.is_mutual() => "on, client certificates required (mTLS)",
        Some(_) => "on",
    };
    let auth = match auth {
        None => "off".to_string(),
        Some(a) => format!(
            "bearer token ({} accepted){}",
            a.token_count(),
            if a.covers_health() { "" } else { ", health checks exempt" }
        ),
    };
    (tls, auth)
}

async fn listen(addr: SocketAddr, what: &str) -> anyhow::Result<TcpListener> {
    TcpListener::bind(addr).await.with_context(|| format!("binding {what} on {addr}"))
}

/// Binds every listener and serves with no core yet: live, not ready,
/// frames UNAVAILABLE until [`Servers::attach`] (see the module docs).
pub async fn bind(cfg: ServeConfig) -> anyhow::Result<Servers> {
    let tls = cfg.tls.as_ref().map(Tls::load).transpose()?;
    let auth = cfg.auth_token_file.as_deref().map(|p| Auth::load(p, cfg.auth_exempt_health)).transpose()?;
    let metrics = crate::exporter::install();
    let shared = Arc::new(Shared::new(cfg.limits.clone(), cfg.frames));
    let stop = CancellationToken::new();
    let draining = CancellationToken::new();
    let grpc_listener = listen(cfg.grpc_addr, "gRPC").await?;
    let http_listener = listen(cfg.http_addr, "HTTP").await?;
    let metrics_listener = match cfg.metrics_addr {
        Some(addr) => Some(listen(addr, "metrics").await?),
        None => None,
    };
    let grpc = grpc_listener.local_addr()?;
    let http = http_listener.local_addr()?;

    let (health, health_service) = tonic_health::server::health_reporter();
    set_health(&health, false).await;
    tokio::spawn(watch_readiness(shared.clone(), health.clone(), draining.clone()));

    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .context("building the gRPC reflection service")?;
    let request_limit = max_request_bytes(&cfg.limits);
    let densifier = DensifierServer::new(DensifierService::new(shared.clone(), draining.clone()))
        .max_decoding_message_size(request_limit)
        .max_encoding_message_size(proto::MAX_MESSAGE_BYTES);
    let guard = |health: bool| auth::interceptor(auth.as_ref(), health);
    let grpc_future = grpc_builder(&cfg, tls.as_ref())?
        .layer(tower::util::MapRequestLayer::new(crate::grpc::stamp_arrival::<tonic::body::Body>))
        .add_service(InterceptedService::new(health_service, guard(true)))
        .add_service(InterceptedService::new(reflection, guard(false)))
        .add_service(InterceptedService::new(AdmitOnArrival::new(densifier, shared.clone()), guard(false)))
        .serve_with_incoming_shutdown(
            AcceptUntilDraining::new(
                TcpIncoming::from(grpc_listener).with_nodelay(Some(true)).with_keepalive(cfg.transport.tcp_keepalive),
                &draining,
            ),
            stop.clone().cancelled_owned(),
        );
    let grpc_task = tokio::spawn(grpc_future);

    let app = http::router(
        shared.clone(),
        metrics.clone(),
        metrics_listener.is_none(),
        request_limit,
        cfg.transport.body_read_timeout,
        auth.as_ref(),
    );
    let http_task = spawn_http(&cfg, tls.as_ref(), http_listener, app, &draining, &stop)?;
    let (metrics_addr, metrics_task) = match metrics_listener {
        // Scraping goes on while the API drains: this one stops with `stop`.
        Some(l) => {
            let app = http::metrics_router(metrics, auth.as_ref());
            (Some(l.local_addr()?), Some(spawn_http(&cfg, tls.as_ref(), l, app, &stop, &stop)?))
        }
        None => (None, None),
    };

    let (tls_state, auth_state) = security_summary(tls.as_ref(), auth.as_ref());
    tracing::info!(%grpc, %http, metrics = ?metrics_addr, tls = tls_state, auth = %auth_state, "listening");
    Ok(Servers {
        grpc,
        http,
        metrics: metrics_addr,
        shared,
        drain_timeout: cfg.drain_timeout,
        health,
        draining,
        stop,
        grpc_task,
        http_task,
        metrics_task,
    })
}

impl Servers {
    /// Starts serving frames on `core` (readiness follows it from now on).
    /// A second core is ignored: the first stays.
    pub fn attach(&self, core: Arc<Core>) {
        if !self.shared.attach(core) {
            tracing::warn!("a core was already attached; keeping the first");
        }
    }

    /// Frames accepted and not yet answered, over every transport.
    pub fn in_flight(&self) -> usize {
        self.shared.in_flight()
    }

    /// Serves while `load` loads the core, attaches it, then serves until
    /// `signal`. A signal during loading drains at once; a load that fails
    /// stops the servers and returns its error.
    pub async fn run_loading<E: std::fmt::Display>(
        self,
        load: impl Future<Output = Result<Core, E>>,
        signal: impl Future<Output = ()>,
    ) -> anyhow::Result<()> {
        tokio::pin!(signal);
        tokio::select! {
            core = load => match core {
                Ok(core) => self.attach(Arc::new(core)),
                Err(e) => {
                    self.stop_now();
                    anyhow::bail!("{e}");
                }
            },
            _ = &mut signal => return self.shutdown().await,
        }
        self.run_until(signal).await
    }

    /// Serves until `signal` resolves, then drains. A server that fails on
    /// its own ends this early with its error (after stopping the other).
    pub async fn run_until(mut self, signal: impl Future<Output = ()>) -> anyhow::Result<()> {
        let metrics_task = async {
            match &mut self.metrics_task {
                Some(t) => t.await,
                None => std::future::pending().await,
            }
        };
        let failed = tokio::select! {
            _ = signal => None,
            r = &mut self.grpc_task => Some(("gRPC", flatten(r.map(|r| r.map_err(anyhow::Error::from))))),
            r = &mut self.http_task => Some(("HTTP", flatten(r.map(|r| r.map_err(anyhow::Error::from))))),
            r = metrics_task => Some(("metrics", flatten(r.map(|r| r.map_err(anyhow::Error::from))))),
        };
        match failed {
            None => self.shutdown().await,
            Some((which, result)) => {
                self.stop_now();
                match result {
                    Ok(()) => anyhow::bail!("the {which} server stopped on its own"),
                    Err(e) => Err(e.context(format!("the {which} server failed"))),
                }
            }
        }
    }

    /// Stops everything at once, without a drain.
    fn stop_now(&self) {
        self.shared.set_draining();
        self.draining.cancel();
        self.stop.cancel();
        self.grpc_task.abort();
        self.http_task.abort();
        if let Some(t) = &self.metrics_task {
            t.abort();
        }
    }

    /// Drains and stops the servers (see the module docs for the order).
    /// `Err` when the drain timeout passed with frames (or responses) left.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        let drain_timeout = self.drain_timeout;
        let started = tokio::time::Instant::now();
        self.shared.set_draining();
        self.draining.cancel();
        set_health(&self.health, false).await;
        let in_flight = self.shared.in_flight();
        tracing::info!(?drain_timeout, in_flight, "draining: not ready, no new connections or frames");
        let abandoned = self.shared.wait_idle(drain_timeout).await;
        if abandoned == 0 {
            // A client answered just now may be sending its next frame:
            // let it get DRAINING in-band rather than meet a closing connection.
            tokio::time::sleep(DRAIN_LINGER.min(drain_timeout.saturating_sub(started.elapsed()))).await;
        }
        self.stop.cancel();
        let left = drain_timeout.saturating_sub(started.elapsed()).max(TRANSPORT_GRACE);
        let both = async { tokio::join!(&mut self.grpc_task, &mut self.http_task) };
        let closed = tokio::time::timeout(left, both).await;
        if let Some(t) = self.metrics_task.take() {
            t.abort();
        }
        let servers = match closed {
            Ok((g, h)) => {
                let g = flatten(g.map(|r| r.map_err(anyhow::Error::from)));
                let h = flatten(h.map(|r| r.map_err(anyhow::Error::from)));
                g.context("the gRPC server failed while draining")
                    .and_then(|()| h.context("the HTTP server failed while draining"))
            }
            Err(_) => {
                self.grpc_task.abort();
                self.http_task.abort();
                Err(anyhow::anyhow!("the servers did not close their connections in time"))
            }
        };
        if let Some(core) = self.shared.core().cloned() {
            if abandoned == 0 {
                core.shutdown().await;
            } else if tokio::time::timeout(TRANSPORT_GRACE, core.shutdown()).await.is_err() {
                // The abandoned frames' batches are still running; the process ends anyway.
                tracing::warn!("the model batchers did not stop in time");
            }
        }
        if abandoned > 0 {
            tracing::error!(?drain_timeout, abandoned, "drain timeout passed; abandoned the frames still in flight");
            anyhow::bail!(
                "drain timeout ({drain_timeout:?}) passed with {abandoned} frame(s) still in flight: abandoned"
            );
        }
        servers?;
        tracing::info!(took = ?started.elapsed(), "drained: every accepted frame was answered");
        Ok(())
    }
}

fn flatten(r: Result<anyhow::Result<()>, tokio::task::JoinError>) -> anyhow::Result<()> {
    r.map_err(|e| anyhow::anyhow!("server task ended abnormally: {e}"))?
}

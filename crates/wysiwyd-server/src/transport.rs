//! Connection settings of both servers (slow clients, dead peers, how long
//! a connection may live) and the HTTP server's accept loop that applies
//! them.
//!
//! `axum::serve` builds its hyper connection builder inside and exposes
//! none of these settings (no timer, so not even hyper's default header
//! read timeout), so the HTTP port is served here, on hyper-util's
//! HTTP/1 + HTTP/2 builder, the way `axum::serve` does it otherwise: the
//! same listeners (plain and TLS), the same graceful shutdown at `stop`
//! (see the drain in `server`), which then waits for every connection to
//! close. gRPC gets the same settings from tonic's own builder
//! (`server::grpc_builder`).

use axum::extract::ConnectInfo;
use axum::http::Request;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use hyper_util::service::TowerToHyperService;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::net::TcpStream;
use tokio_util::sync::CancellationToken;
use tower::ServiceExt as _;

/// The connection settings (each a `serve` flag; README "Configuration").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TransportConfig {
    /// HTTP/1: a request's head (and, on a new connection, its first bytes)
    /// must arrive within this, else the connection is closed; it also
    /// closes a keep-alive connection idle that long. None = no limit.
    pub header_read_timeout: Option<Duration>,
    /// HTTP: a request's whole body must arrive within this after its head,
    /// else 408 with reason `BODY_READ_TIMEOUT`. None = no limit.
    pub body_read_timeout: Option<Duration>,
    /// HTTP/2 (gRPC and HTTP): SETTINGS_MAX_CONCURRENT_STREAMS per connection.
    pub http2_max_concurrent_streams: u32,
    /// HTTP/2: the flow-control window a call's request body starts with,
    /// bytes. A reference frame's request is ~2 MB: within hyper's default
    /// of 1 MiB its body stops half-way for a window update.
    pub http2_stream_window: u32,
    /// HTTP/2: the flow-control window of a connection, bytes, shared by
    /// the bodies of all its calls (hyper's default: 1 MiB, half of one
    /// reference request).
    pub http2_connection_window: u32,
    /// HTTP/2: the largest frame a client may send, bytes (16 KiB, the
    /// protocol's default, .. 16 MiB - 1): a 2 MB body in 16 KiB frames is
    /// 128 frames for the server to take in one by one.
    pub http2_max_frame: u32,
    /// HTTP/2: PING an idle connection this often; None = never.
    pub http2_keepalive_interval: Option<Duration>,
    /// HTTP/2: a PING not answered within this closes the connection.
    pub http2_keepalive_timeout: Duration,
    /// TCP keepalive probes after this long idle; None = off.
    pub tcp_keepalive: Option<Duration>,
    /// Connections older than this are closed gracefully (HTTP/2 GOAWAY:
    /// calls in progress, streams included, run to their end; HTTP/1:
    /// closed after the current response), so clients reconnect and spread
    /// over the replicas again. None = connections live as long as the client keeps them.
    pub max_connection_age: Option<Duration>,
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig {
            header_read_timeout: Some(Duration::from_secs(30)),
            body_read_timeout: Some(Duration::from_secs(30)),
            http2_max_concurrent_streams: 256,
            http2_stream_window: 4 << 20,
            http2_connection_window: 16 << 20,
            http2_max_frame: 1 << 20,
            http2_keepalive_interval: Some(Duration::from_secs(60)),
            http2_keepalive_timeout: Duration::from_secs(20),
            tcp_keepalive: Some(Duration::from_secs(60)),
            max_connection_age: None,
        }
    }
}

/// The TCP socket under a connection, plain or TLS (for its keepalive).
pub trait TcpSocket {
    fn tcp(&self) -> &TcpStream;
}

impl TcpSocket for TcpStream {
    fn tcp(&self) -> &TcpStream {
        self
    }
}

impl TcpSocket for tokio_rustls::server::TlsStream<TcpStream> {
    fn tcp(&self) -> &TcpStream {
        self.get_ref().0
    }
}

/// Sets TCP keepalive on an accepted socket (a failure is logged: the
/// connection is served anyway).
pub fn set_tcp_keepalive(tcp: &TcpStream, idle: Option<Duration>) {
    let Some(idle) = idle else { return };
    let keepalive = socket2::TcpKeepalive::new().with_time(idle);
    if let Err(e) = socket2::SockRef::from(tcp).set_tcp_keepalive(&keepalive) {
        tracing::debug!(error = %e, "could not set TCP keepalive");
    }
}

fn http_builder(cfg: &TransportConfig) -> auto::Builder<TokioExecutor> {
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder.http1().timer(TokioTimer::new()).header_read_timeout(cfg.header_read_timeout);
    builder
        .http2()
        .timer(TokioTimer::new())
        .max_concurrent_streams(cfg.http2_max_concurrent_streams)
        .initial_stream_window_size(cfg.http2_stream_window)
        .initial_connection_window_size(cfg.http2_connection_window)
        .max_frame_size(cfg.http2_max_frame)
        .keep_alive_interval(cfg.http2_keepalive_interval)
        .keep_alive_timeout(cfg.http2_keepalive_timeout);
    builder
}

/// Serves `app` on the connections `listener` accepts until `stop`, then
/// closes them gracefully and returns once every one has closed. Each
/// request carries its peer address as [`ConnectInfo`] (the per-connection
/// frame limit's key).
pub async fn serve_http<L>(mut listener: L, app: axum::Router, cfg: TransportConfig, stop: CancellationToken)
where
    L: axum::serve::Listener<Addr = SocketAddr>,
    L::Io: TcpSocket,
{
    let builder = http_builder(&cfg);
    // Every connection task holds a receiver: `closed()` resolves once all are gone.
    let (open_tx, open_rx) = tokio::sync::watch::channel(());
    loop {
        let (io, peer) = tokio::select! {
            conn = listener.accept() => conn,
            _ = stop.cancelled() => break,
        };
        set_tcp_keepalive(io.tcp(), cfg.tcp_keepalive);
        let service = app.clone().map_request(move |mut req: Request<Incoming>| {
            req.extensions_mut().insert(ConnectInfo(peer));
            req
        });
        let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), TowerToHyperService::new(service));
        let conn = conn.into_owned();
        let (stop, open) = (stop.clone(), open_rx.clone());
        tokio::spawn(async move {
            let mut conn = std::pin::pin!(conn);
            let mut age = std::pin::pin!(sleep_or_never(cfg.max_connection_age));
            let mut closing = false;
            loop {
                tokio::select! {
                    result = conn.as_mut() => {
                        if let Err(e) = result {
                            tracing::debug!(%peer, error = %e, "HTTP connection ended with an error");
                        }
                        break;
                    }
                    _ = stop.cancelled(), if !closing => {
                        closing = true;
                        conn.as_mut().graceful_shutdown();
                    }
                    _ = &mut age, if !closing => {
                        tracing::debug!(%peer, "HTTP connection reached its maximum age: closing it");
                        closing = true;
                        conn.as_mut().graceful_shutdown();
                    }
                }
            }
            drop(open);
        });
    }
    drop(open_rx);
    drop(listener);
    open_tx.closed().await;
}

async fn sleep_or_never(d: Option<Duration>) {
    match d {
        Some(d) => tokio::time::sleep(d).await,
        None => std::future::pending().await,
    }
}

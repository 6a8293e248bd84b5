//! The pieces of the graceful drain that sit between the listeners and the
//! servers (the order is in `server`'s module docs).
//!
//! Why the drain has two steps instead of handing the shutdown signal to
//! tonic and axum at once: their graceful shutdown stops accepting
//! connections *and* starts closing the open ones in the same moment
//! (HTTP/2 GOAWAY, HTTP/1 keep-alive off). A client that has just been
//! answered and is sending its next frame on such a connection then sees
//! its request cancelled or its connection broken, with no way to tell
//! whether the server took the frame (measured before this: 2 of 8 unary
//! frames CANCELLED, 5-7 stream frames on broken connections). So:
//!
//! 1. *draining*: the listeners close (new connections are refused before
//!    any request is sent), every new frame on an open connection is
//!    answered UNAVAILABLE with reason `DRAINING` (a clear "not taken, send
//!    it elsewhere"), streams stop reading, and every frame already taken
//!    runs to its answer;
//! 2. *stop*: once nothing is in flight, tonic and axum close the now idle
//!    connections.

use futures::Stream;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{Context, Poll};
use tokio::net::{TcpListener, TcpStream};
use tokio_util::sync::{CancellationToken, WaitForCancellationFutureOwned};

/// An accept stream (tonic's incoming) that ends accepting when `draining`
/// is cancelled: it drops the listener, so the port refuses connections at
/// once, and then stays pending, so tonic keeps serving the connections it
/// has until its own shutdown signal.
pub struct AcceptUntilDraining<S> {
    inner: Option<S>,
    draining: Pin<Box<WaitForCancellationFutureOwned>>,
}

impl<S> AcceptUntilDraining<S> {
    pub fn new(inner: S, draining: &CancellationToken) -> Self {
        AcceptUntilDraining { inner: Some(inner), draining: Box::pin(draining.clone().cancelled_owned()) }
    }
}

impl<S: Stream + Unpin> Stream for AcceptUntilDraining<S> {
    type Item = S::Item;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<S::Item>> {
        let this = &mut *self;
        if this.inner.is_some() && this.draining.as_mut().poll(cx).is_ready() {
            this.inner = None;
        }
        match &mut this.inner {
            Some(inner) => Pin::new(inner).poll_next(cx),
            // No waker needed: tonic polls its shutdown signal alongside.
            None => Poll::Pending,
        }
    }
}

/// An axum listener that stops accepting (and closes its socket) when
/// `draining` is cancelled, while axum serves its open connections on.
pub struct ListenUntilDraining {
    inner: Option<TcpListener>,
    addr: SocketAddr,
    draining: CancellationToken,
}

impl ListenUntilDraining {
    pub fn new(listener: TcpListener, draining: &CancellationToken) -> std::io::Result<Self> {
        let addr = listener.local_addr()?;
        Ok(ListenUntilDraining { inner: Some(listener), addr, draining: draining.clone() })
    }
}

impl axum::serve::Listener for ListenUntilDraining {
    type Io = TcpStream;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (TcpStream, SocketAddr) {
        if let Some(listener) = &mut self.inner {
            tokio::select! {
                conn = axum::serve::Listener::accept(listener) => return conn,
                _ = self.draining.cancelled() => {}
            }
        }
        self.inner = None;
        std::future::pending().await
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        Ok(self.addr)
    }
}

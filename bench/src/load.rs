//! The two load modes.
//!
//! - Closed loop: `concurrency` workers, each sending its next frame as soon
//!   as the previous one is answered (unary calls over one shared HTTP/2
//!   channel, one bidirectional stream per worker, or HTTP requests from one
//!   connection pool).
//! - Open loop: requests leave at scheduled moments whatever the service
//!   does (constant or Poisson arrivals); latency runs from the scheduled
//!   moment, so a service falling behind shows its queueing instead of
//!   slowing the client down (no coordinated omission). gRPC stream mode
//!   sends every arrival on one stream, whose answers come back in order.
//!
//! Frames are taken round-robin from the payloads. Workers run until the
//! level's windows are done (see [`crate::window`]); then they are dropped,
//! which cancels their requests in flight.

use crate::conn::{self, Conn, Outcome, Payloads, Sample};
use crate::schedule::{Arrivals, Schedule};
use crate::target::{Endpoint, Transport};
use crate::window::{measure, Measured, Plan};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, Semaphore};
use tokio::task::JoinSet;
use tokio::time::Instant;
use wysiwyd::client::{Credentials, GrpcClient};
use wysiwyd_proto::DensifyRequest;

/// What every level of one endpoint shares.
pub struct Driver {
    pub endpoint: Endpoint,
    pub payloads: Arc<Payloads>,
    pub grpc: Option<GrpcClient>,
    pub http: reqwest::Client,
}

/// How a driver connects: the wait for the service, TLS and the token.
#[derive(Clone, Copy)]
pub struct Connect<'a> {
    pub timeout: Duration,
    pub credentials: &'a Credentials,
}

impl Driver {
    /// Connects (gRPC: waits up to `connect.timeout` for the service).
    pub async fn new(endpoint: Endpoint, payloads: Arc<Payloads>, connect: Connect<'_>) -> anyhow::Result<Driver> {
        let grpc = match endpoint.transport {
            Transport::GrpcUnary | Transport::GrpcStream => {
                Some(conn::grpc_client(&endpoint, connect.timeout, connect.credentials).await?)
            }
            Transport::HttpJson | Transport::HttpProtobuf => None,
        };
        Ok(Driver { endpoint, payloads, grpc, http: conn::http_client()? })
    }

    /// One closed-loop level.
    pub async fn closed_loop(&self, concurrency: usize, plan: &Plan) -> Measured {
        let (tx, mut rx) = mpsc::unbounded_channel();
        let mut workers = JoinSet::new();
        let n = self.payloads.len().max(1);
        for w in 0..concurrency.max(1) {
            let mut conn = Conn::new(&self.endpoint, self.grpc.as_ref(), &self.http);
            let (tx, payloads) = (tx.clone(), self.payloads.clone());
            workers.spawn(async move {
                // Workers start on different frames so a level of several
                // frames has them all in flight.
                for k in w.. {
                    let sent = Instant::now();
                    let outcome = conn.send(&payloads, k % n).await;
                    let done = Instant::now();
                    if tx.send(Sample { done, latency: done - sent, outcome }).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let measured = measure(&mut rx, plan).await;
        workers.shutdown().await;
        measured
    }

    /// One open-loop level at `rate` requests per second.
    pub async fn open_loop(
        &self,
        rate: f64,
        arrivals: Arrivals,
        seed: u64,
        max_in_flight: usize,
        plan: &Plan,
    ) -> anyhow::Result<Measured> {
        let schedule = Schedule::new(arrivals, rate, seed)?;
        let (tx, mut rx) = mpsc::unbounded_channel();
        let mut tasks = JoinSet::new();
        let dispatcher = if self.endpoint.transport == Transport::GrpcStream {
            let client = self.grpc.clone().ok_or_else(|| anyhow::anyhow!("no gRPC channel"))?;
            let lane = stream_lane(client, tx.clone(), max_in_flight, &mut tasks);
            tasks.spawn(dispatch_stream(schedule, self.payloads.clone(), lane, tx.clone()))
        } else {
            let conn = Conn::new(&self.endpoint, self.grpc.as_ref(), &self.http);
            let template = ConnTemplate(conn);
            tasks.spawn(dispatch(schedule, self.payloads.clone(), template, max_in_flight, tx.clone()))
        };
        drop(tx);
        let measured = measure(&mut rx, plan).await;
        dispatcher.abort();
        tasks.shutdown().await;
        Ok(measured)
    }
}

/// A connection that open-loop requests clone (unary and HTTP only).
struct ConnTemplate(Conn);

impl ConnTemplate {
    fn fresh(&self) -> Option<Conn> {
        match &self.0 {
            Conn::Unary(c) => Some(Conn::Unary(c.clone())),
            Conn::Http { client, url, json } => {
                Some(Conn::Http { client: client.clone(), url: url.clone(), json: *json })
            }
            Conn::Stream(_) => None,
        }
    }
}

fn backlog(at: Instant) -> Sample {
    Sample { done: at, latency: Duration::ZERO, outcome: Outcome::Err("CLIENT_BACKLOG".into()) }
}

/// Sends each arrival as its own request; past `max_in_flight` unanswered
/// ones an arrival is counted as CLIENT_BACKLOG instead of being sent.
async fn dispatch(
    schedule: Schedule,
    payloads: Arc<Payloads>,
    template: ConnTemplate,
    max_in_flight: usize,
    tx: mpsc::UnboundedSender<Sample>,
) {
    let start = Instant::now();
    let permits = Arc::new(Semaphore::new(max_in_flight.max(1)));
    let n = payloads.len().max(1);
    let mut in_flight = JoinSet::new();
    for (k, offset) in schedule.enumerate() {
        let at = start + offset;
        tokio::time::sleep_until(at).await;
        while in_flight.try_join_next().is_some() {}
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            if tx.send(backlog(at)).is_err() {
                return;
            }
            continue;
        };
        let Some(mut conn) = template.fresh() else { return };
        let (sink, payloads) = (tx.clone(), payloads.clone());
        in_flight.spawn(async move {
            let outcome = conn.send(&payloads, k % n).await;
            let done = Instant::now();
            let _ = sink.send(Sample { done, latency: done - at, outcome });
            drop(permit);
        });
        if tx.is_closed() {
            return;
        }
    }
}

/// The sending half of one open-loop stream: frames go in with their
/// scheduled moment; the reader matches answers to moments in order.
struct Lane {
    requests: mpsc::Sender<DensifyRequest>,
    scheduled: Arc<Mutex<VecDeque<Instant>>>,
}

fn stream_lane(
    mut client: GrpcClient,
    tx: mpsc::UnboundedSender<Sample>,
    max_in_flight: usize,
    tasks: &mut JoinSet<()>,
) -> Lane {
    let (requests, rx) = mpsc::channel(max_in_flight.max(1));
    let scheduled: Arc<Mutex<VecDeque<Instant>>> = Arc::default();
    let queue = scheduled.clone();
    tasks.spawn(async move {
        let mut stream = match client.densify_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await {
            Ok(r) => r.into_inner(),
            Err(s) => {
                let _ = tx.send(Sample {
                    done: Instant::now(),
                    latency: Duration::ZERO,
                    outcome: Outcome::Err(conn::status_name(&s)),
                });
                return;
            }
        };
        loop {
            let (outcome, ended) = match stream.message().await {
                Ok(Some(msg)) => (conn::stream_outcome(msg), false),
                Ok(None) => (Outcome::Err("STREAM_ENDED".into()), true),
                Err(s) => (Outcome::Err(conn::status_name(&s)), true),
            };
            let at = queue.lock().unwrap_or_else(|p| p.into_inner()).pop_front();
            let done = Instant::now();
            let latency = at.map_or(Duration::ZERO, |at| done - at);
            if tx.send(Sample { done, latency, outcome }).is_err() || ended {
                return;
            }
        }
    });
    Lane { requests, scheduled }
}

async fn dispatch_stream(schedule: Schedule, payloads: Arc<Payloads>, lane: Lane, tx: mpsc::UnboundedSender<Sample>) {
    let start = Instant::now();
    let n = payloads.len().max(1);
    for (k, offset) in schedule.enumerate() {
        let at = start + offset;
        tokio::time::sleep_until(at).await;
        let Some(request) = payloads.requests.get(k % n).cloned() else { return };
        // Pushed before sending, so the reader never sees an answer without its moment.
        lane.scheduled.lock().unwrap_or_else(|p| p.into_inner()).push_back(at);
        match lane.requests.try_send(request) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                lane.scheduled.lock().unwrap_or_else(|p| p.into_inner()).pop_back();
                if tx.send(backlog(at)).is_err() {
                    return;
                }
            }
            Err(mpsc::error::TrySendError::Closed(_)) => return,
        }
    }
}

//! One frame through the service, the same for every transport: parse,
//! decode + validate, `Core::densify`, encode; with the frame's span,
//! its metrics, the in-flight count and its outcome.
//!
//! The servers bind before the models load (so liveness and a truthful
//! "not ready" answer from the first moment); [`Shared`] holds the core
//! once it is attached, and a frame that arrives before is UNAVAILABLE.
//!
//! The frame limits (global and per connection, see [`crate::limits`]) are
//! checked here ([`Shared::admit`]), first of all, so every transport
//! refuses alike; a unary gRPC call is admitted at its headers
//! ([`crate::admit_on_arrival`]) and brings its slots along, and may be
//! refused there by its deadline too ([`crate::refuse_unread`]).

use super::in_flight_limit::{InFlightLimit, Outcome};
use super::limits::{self, ConnectionSlots, FrameLimits};
use super::refuse_unread::UnreadRefusals;
use super::request_context::RequestContext;
use super::{decode, encode};
use crate::proto;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tracing::field::Empty;
use tracing::Instrument as _;
use wysiwyd_core::config::Limits;
use wysiwyd_core::core::us;
use wysiwyd_core::error::{Error, ErrorKind, Result};
use wysiwyd_core::frame::FrameLike;
use wysiwyd_core::frame::StageTimings;
use wysiwyd_core::infer::WorkerCounts;
use wysiwyd_core::{Core, RequestTiming};

/// The `transport` label of the metrics and spans: unary and streaming
/// gRPC apart, since they load the service differently.
pub const GRPC_UNARY: &str = "grpc_unary";
pub const GRPC_STREAM: &str = "grpc_stream";
pub const HTTP: &str = "http";

/// The `reason` label of `wysiwyd_refusals_total` for a call refused at its
/// headers ([`crate::refuse_unread`]); the client sees `DEADLINE_UNREACHABLE`,
/// as for the same refusal made once the body is read.
pub const UNREAD_REASON: &str = "DEADLINE_UNREACHABLE_AT_HEADERS";

/// How often the drain looks at the in-flight count.
const IDLE_POLL: Duration = Duration::from_millis(5);

/// How long a client is told to wait before retrying while the models load.
const LOADING_RETRY: Duration = Duration::from_secs(1);

/// The core and the contract string stamped on every response (computed
/// once: the models do not change while serving).
struct Attached {
    core: Arc<Core>,
    contract: String,
}

/// Whether the service takes frames, and if not, why (`/health/ready`'s body).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Readiness {
    /// Listening; the models are loading and warming up.
    Loading,
    Ready,
    /// Shutting down: finishing what is in flight.
    Draining,
    /// A model has no live worker: its instances panicked or stalled and
    /// are being rebuilt, could not be rebuilt, or are stuck.
    NoWorker(&'static str, WorkerCounts),
}

impl Readiness {
    pub fn is_ready(self) -> bool {
        self == Readiness::Ready
    }

    pub fn state(self) -> &'static str {
        match self {
            Readiness::Loading => "loading",
            Readiness::Ready => "ready",
            Readiness::Draining => "draining",
            Readiness::NoWorker(..) => "no_model_worker",
        }
    }

    pub fn reason(self) -> String {
        match self {
            Readiness::Loading => "the models are loading and warming up".into(),
            Readiness::Ready => String::new(),
            Readiness::Draining => "the server is draining".into(),
            Readiness::NoWorker(model, w) if w.rebuilding > 0 => {
                format!("{model}: no live model worker; {} being rebuilt after a panic or a stall", w.rebuilding)
            }
            Readiness::NoWorker(model, w) if w.stuck > 0 => {
                format!("{model}: no live model worker; {} stuck in a stalled batch, and no more are rebuilt", w.stuck)
            }
            Readiness::NoWorker(model, _) => {
                format!("{model}: no model worker is left (it could not be rebuilt; see the log for why)")
            }
        }
    }
}

/// What the transports share.
pub struct Shared {
    attached: OnceLock<Attached>,
    limits: Limits,
    frame_limits: FrameLimits,
    draining: AtomicBool,
    /// Frames accepted and not yet answered: the drain waits for it to be
    /// 0, and it is the global frame limit's count.
    in_flight: Arc<AtomicUsize>,
    /// The global frame limit in force (adaptive or `--max-in-flight-frames`).
    in_flight_limit: InFlightLimit,
    /// Frames in flight per client connection.
    connections: Arc<ConnectionSlots>,
    /// Each connection's last unary frame, to refuse its next calls unread.
    unread: UnreadRefusals,
}

/// Counts one frame in flight for as long as it lives (a dropped frame,
/// client gone, counts out too).
struct InFlight {
    count: Arc<AtomicUsize>,
    /// When the frame took its slot, and the frames in flight then (itself included).
    entered: Instant,
    held: usize,
}

impl InFlight {
    /// Counts one more frame, unless `max` are in flight already (then
    /// nothing is counted: the frame is refused, not held).
    fn try_enter(n: &Arc<AtomicUsize>, max: usize) -> Option<Self> {
        let before = n.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |k| (k < max).then_some(k + 1)).ok()?;
        wysiwyd_core::metrics::add_in_flight(1.0);
        Some(InFlight { count: n.clone(), entered: Instant::now(), held: before + 1 })
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.count.fetch_sub(1, Ordering::SeqCst);
        wysiwyd_core::metrics::add_in_flight(-1.0);
    }
}

/// A frame's slots in the frame limits, held until it is answered (or
/// dropped: a client gone counts out too).
pub struct Admitted {
    in_flight: InFlight,
    /// Its slot on the client's connection (none when the peer is unknown).
    connection: Option<limits::ConnectionSlot>,
}

impl Shared {
    /// Before the core: every frame is UNAVAILABLE until [`Shared::attach`].
    /// `limits` are the ones the core will have (the request size caps are
    /// set when the servers bind); `frame_limits` bound the frames in flight.
    pub fn new(limits: Limits, frame_limits: FrameLimits) -> Shared {
        Shared {
            attached: OnceLock::new(),
            limits,
            frame_limits,
            draining: AtomicBool::new(false),
            in_flight: Arc::default(),
            in_flight_limit: InFlightLimit::new(
                frame_limits.min_in_flight,
                frame_limits.max_in_flight,
                frame_limits.adaptive,
            ),
            connections: Arc::default(),
            unread: UnreadRefusals::default(),
        }
    }

    /// Starts serving frames on `core`; false if a core was attached already.
    pub fn attach(&self, core: Arc<Core>) -> bool {
        let contract = core.served_by();
        self.attached.set(Attached { core, contract }).is_ok()
    }

    pub fn core(&self) -> Option<&Arc<Core>> {
        self.attached.get().map(|a| &a.core)
    }

    /// The core, or UNAVAILABLE while the models load.
    pub fn core_or_unavailable(&self) -> Result<&Arc<Core>> {
        self.core().ok_or_else(loading_error)
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    pub fn frame_limits(&self) -> &FrameLimits {
        &self.frame_limits
    }

    /// Frames accepted and not yet answered, over every transport.
    pub fn in_flight(&self) -> usize {
        self.in_flight.load(Ordering::SeqCst)
    }

    /// True from the start of the drain: new frames are refused (DRAINING).
    pub fn is_draining(&self) -> bool {
        self.draining.load(Ordering::SeqCst)
    }

    /// Waits until no frame is in flight, or `timeout` passes; returns the
    /// frames still in flight then (0 = every accepted frame was answered).
    pub async fn wait_idle(&self, timeout: Duration) -> usize {
        let until = tokio::time::Instant::now() + timeout;
        loop {
            let n = self.in_flight();
            if n == 0 || tokio::time::Instant::now() >= until {
                return n;
            }
            tokio::time::sleep(IDLE_POLL.min(until.saturating_duration_since(tokio::time::Instant::now()))).await;
        }
    }

    pub fn set_draining(&self) {
        self.draining.store(true, Ordering::SeqCst);
        if let Some(core) = self.core() {
            core.set_draining();
        }
    }

    pub fn readiness(&self) -> Readiness {
        if self.draining.load(Ordering::SeqCst) {
            return Readiness::Draining;
        }
        let Some(core) = self.core() else { return Readiness::Loading };
        if core.is_ready() {
            return Readiness::Ready;
        }
        if core.ifst_batcher().alive_workers() == 0 {
            Readiness::NoWorker(core.ifst_batcher().name(), core.ifst_batcher().worker_counts())
        } else if core.mdcnet_batcher().alive_workers() == 0 {
            Readiness::NoWorker(core.mdcnet_batcher().name(), core.mdcnet_batcher().worker_counts())
        } else {
            Readiness::Draining
        }
    }

    /// Runs one request. `parse` turns the wire form into the proto message
    /// (identity for gRPC, where tonic already decoded it); its time counts
    /// as decode time. `received` is when the request reached the service:
    /// the start of `total_us` and the anchor of `deadline_ms`. `peer`: the
    /// client connection's address (the per-connection limit's key; None =
    /// unknown, limited globally only).
    pub async fn densify(
        &self,
        transport: &'static str,
        peer: Option<SocketAddr>,
        ctx: &RequestContext,
        received: Instant,
        parse: impl FnOnce() -> Result<proto::DensifyRequest>,
    ) -> Result<proto::DensifyResponse> {
        let admitted = self.admit(transport, peer)?;
        self.densify_admitted(admitted, transport, ctx, received, parse).await
    }

    /// The frame limits, first of all: a slot in the global limit and one on
    /// the client's connection, or the refusal (TOO_MANY_FRAMES,
    /// TOO_MANY_FRAMES_ON_CONNECTION, DRAINING), counted as such. Unary gRPC
    /// calls take it at their headers ([`crate::admit_on_arrival`]) and HTTP
    /// requests at their head (`http::densify`), both before the body is
    /// read; stream frames just before parse.
    pub fn admit(&self, transport: &'static str, peer: Option<SocketAddr>) -> Result<Admitted> {
        // Noted before any limit, so a client the global limit refuses still
        // makes the service count as shared (`limits::connection_cap`).
        let shared = peer.is_some_and(|p| self.connections.note(p));
        // Counted before the draining check, so a frame that passes it is
        // seen by the drain's wait for zero (both sides are SeqCst). A frame
        // over the global limit is not counted: it is refused at once.
        let limit = self.in_flight_limit.current();
        let Some(in_flight) = InFlight::try_enter(&self.in_flight, limit) else {
            if self.is_draining() {
                return Err(refuse(transport, draining_error()));
            }
            self.note_limit_refusal("refuse_too_many_frames", self.in_flight.load(Ordering::SeqCst));
            return Err(refuse(transport, limits::too_many_frames(limit, self.in_flight_limit.is_adaptive())));
        };
        if self.is_draining() {
            return Err(refuse(transport, draining_error()));
        }
        let per_connection = self.frame_limits.per_connection;
        let cap = limits::connection_cap(per_connection, limit, shared);
        let connection = match peer {
            Some(peer) => match self.connections.try_take(peer, cap) {
                Some(slot) => Some(slot),
                None => {
                    // This frame's own slot in the global count is not one ahead of it.
                    self.note_limit_refusal("refuse_too_many_on_connection", in_flight.held.saturating_sub(1));
                    return Err(refuse(transport, limits::too_many_on_connection(cap, per_connection)));
                }
            },
            None => None,
        };
        Ok(Admitted { in_flight, connection })
    }

    /// The admission event of a frame the limits refused (with the
    /// admission events on, and once the models are loaded).
    fn note_limit_refusal(&self, decision: &'static str, frames_in_flight: usize) {
        if let Some(core) = self.core() {
            core.note_limit_refusal(decision, frames_in_flight);
        }
    }

    /// The refusal of a unary call on `peer` whose headers arrived at
    /// `arrived` with `grpc-timeout` `timeout`, before its body is read
    /// ([`crate::refuse_unread`]), counted as such; `None` to read it.
    pub fn refuse_unread(
        &self,
        peer: Option<SocketAddr>,
        arrived: Instant,
        timeout: Option<Duration>,
    ) -> Option<Error> {
        let (peer, timeout, core) = (peer?, timeout?, self.core()?);
        if self.is_draining() {
            return None;
        }
        let err = self.unread.check_on(core, peer, arrived, timeout)?;
        wysiwyd_core::metrics::record_request(GRPC_UNARY, err.kind.code_name());
        wysiwyd_core::metrics::record_refusal(UNREAD_REASON);
        tracing::debug!(transport = GRPC_UNARY, reason = UNREAD_REASON, "frame refused before it was read");
        Some(err)
    }

    /// [`Self::densify`] for a frame that [`Self::admit`] let in.
    pub async fn densify_admitted(
        &self,
        admitted: Admitted,
        transport: &'static str,
        ctx: &RequestContext,
        received: Instant,
        parse: impl FnOnce() -> Result<proto::DensifyRequest>,
    ) -> Result<proto::DensifyResponse> {
        let in_flight = &admitted.in_flight;
        let span = frame_span(transport, ctx);
        crate::otlp::link(&span, ctx);
        let mut watch = DeadlineWatch::default();
        let remember = admitted.connection.as_ref().map(|c| c.peer()).filter(|_| transport == GRPC_UNARY);
        let outcome = self.run(received, parse, remember, &span, &mut watch.deadline).instrument(span.clone()).await;
        let answered = Instant::now();
        watch.answered(answered, &outcome);
        let deadline = watch.deadline;
        let load = match &outcome {
            Ok(_) if deadline.is_some_and(|d| answered > d) => Outcome::Late,
            Ok(_) => Outcome::OnTime,
            Err(e) if e.kind == ErrorKind::DeadlineExceeded => Outcome::Late,
            Err(_) => Outcome::Neutral,
        };
        self.in_flight_limit.finished(in_flight.entered, in_flight.held, load);
        match &outcome {
            Ok((_, timings, served)) => {
                wysiwyd_core::metrics::record_request(transport, "ok");
                wysiwyd_core::metrics::record_frame(transport, timings);
                for m in &served.methods {
                    wysiwyd_core::metrics::record_instance(m);
                }
                wysiwyd_core::metrics::record_abstained(served.abstained);
                wysiwyd_core::metrics::record_released(served.released);
                span.record("outcome", "ok");
                record_timings(&span, timings);
                crate::otlp::stage_spans(&span, received, timings);
                span.in_scope(|| tracing::debug!(total_us = timings.total_us, "frame served"));
            }
            Err(e) => {
                wysiwyd_core::metrics::record_request(transport, e.kind.code_name());
                span.record("outcome", e.kind.code_name());
                span.in_scope(|| tracing::info!(field = %e.field, error = %e.message, "frame refused"));
            }
        }
        outcome.map(|(resp, _, _)| resp)
    }

    /// `deadline` is set to the frame's deadline once it is decoded.
    async fn run(
        &self,
        received: Instant,
        parse: impl FnOnce() -> Result<proto::DensifyRequest>,
        remember: Option<SocketAddr>,
        span: &tracing::Span,
        deadline: &mut Option<Instant>,
    ) -> Result<(proto::DensifyResponse, StageTimings, Served)> {
        let Attached { core, contract } = self.attached.get().ok_or_else(loading_error)?;
        let decode_start = Instant::now();
        let receive_us = us(decode_start.saturating_duration_since(received));
        let req = parse()?;
        span.record("frame_id", req.frame_id.as_str());
        let frame = decode::decode_request(req, core.limits(), core.config().caps.mdc_vertices, received)?;
        *deadline = frame.options.deadline;
        if let Some(peer) = remember {
            self.unread.remember(peer, FrameLike::of(&frame));
        }
        let decode_us = us(decode_start.elapsed());
        span.record("method", frame.options.method.name());
        span.record("instances", frame.instances.len());
        span.record("points", frame.points.len());
        let result = core.densify(frame, RequestTiming { received, receive_us, decode_us }).await?;
        let served = Served {
            late_in_pipeline: deadline.is_some_and(|d| Instant::now() > d),
            methods: result.instances.iter().filter(|i| !i.abstained).map(|i| i.method.name()).collect(),
            abstained: result.instances.iter().filter(|i| i.abstained).count(),
            released: result.instances.iter().map(|i| i.released).sum(),
        };
        let (resp, timings) = encode::encode_response(result, contract, received);
        Ok((resp, timings, served))
    }
}

/// What a served frame counts for in the metrics.
struct Served {
    /// Its deadline had passed when the core handed the result back.
    late_in_pipeline: bool,
    /// The method that served each instance that was not abstained.
    methods: Vec<&'static str>,
    abstained: usize,
    /// Kept points left to another instance's surface, over all instances.
    released: usize,
}

/// Where a frame with a deadline ended up: on time, stopped, or late and
/// where (`metrics::DEADLINE_OUTCOMES_TOTAL`), so the service's share of
/// the lateness a client sees can be told from the wire's. A frame whose
/// call is dropped before it is answered (the client went away, or its
/// `grpc-timeout` fired in tonic) counts as `cancelled`.
#[derive(Default)]
struct DeadlineWatch {
    /// Set once the frame is decoded, if it has a deadline.
    deadline: Option<Instant>,
    recorded: bool,
}

impl DeadlineWatch {
    fn answered(&mut self, answered: Instant, outcome: &Result<(proto::DensifyResponse, StageTimings, Served)>) {
        self.recorded = true;
        let Some(deadline) = self.deadline else { return };
        let label = match outcome {
            Ok((_, _, served)) if answered > deadline => {
                wysiwyd_core::metrics::record_late_by(answered - deadline);
                if served.late_in_pipeline {
                    "late_in_pipeline"
                } else {
                    "late_in_encode"
                }
            }
            Ok(_) => "on_time",
            Err(e) if e.kind == ErrorKind::DeadlineExceeded => "stopped",
            // Refused (admission, limits, bad input): not a frame that ran.
            Err(_) => return,
        };
        wysiwyd_core::metrics::record_deadline_outcome(label);
    }
}

impl Drop for DeadlineWatch {
    fn drop(&mut self) {
        if !self.recorded && self.deadline.is_some() {
            wysiwyd_core::metrics::record_deadline_outcome("cancelled");
        }
    }
}

/// Counts a frame refused before it was taken (draining, a frame limit).
fn refuse(transport: &'static str, err: Error) -> Error {
    wysiwyd_core::metrics::record_request(transport, err.kind.code_name());
    wysiwyd_core::metrics::record_refusal(err.reason());
    tracing::debug!(transport, reason = err.reason(), "frame refused before it was taken");
    err
}

/// A frame that arrives once the drain has begun: not taken, so the
/// client may send it elsewhere without fear of doing it twice.
pub fn draining_error() -> Error {
    Error::unavailable(
        "the server is draining: this frame was not accepted; send it again to another replica (or after the restart)",
    )
    .with_reason("DRAINING")
}

fn loading_error() -> Error {
    Error::unavailable(
        "the models are still loading and warming up: the service is not ready yet \
         (GET /health/ready or gRPC health turn ready when it is); retry shortly",
    )
    .with_reason("MODELS_LOADING")
    .with_retry_after(LOADING_RETRY)
}

/// The frame's span, with a field per stage of the stage table
/// (`wysiwyd_core::with_stages!`) and its recorder.
macro_rules! frame_span {
    ($($variant:ident $field:ident $name:literal,)*) => {
        fn frame_span(transport: &'static str, ctx: &RequestContext) -> tracing::Span {
            tracing::info_span!(
                "frame",
                transport,
                request_id = ctx.request_id.as_str(),
                trace_id = ctx.trace_id_hex(),
                parent_span_id = ctx.parent_span_hex(),
                frame_id = Empty,
                method = Empty,
                instances = Empty,
                points = Empty,
                outcome = Empty,
                $($field = Empty,)*
            )
        }

        fn record_timings(span: &tracing::Span, t: &StageTimings) {
            $(span.record(stringify!($field), t.$field);)*
        }
    };
}

wysiwyd_core::with_stages!(frame_span);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_in_flight_count_stops_at_its_limit_and_refusals_are_not_counted() {
        let n = Arc::new(AtomicUsize::new(0));
        let a = InFlight::try_enter(&n, 2).unwrap();
        let b = InFlight::try_enter(&n, 2).unwrap();
        assert!(InFlight::try_enter(&n, 2).is_none());
        assert_eq!(n.load(Ordering::SeqCst), 2, "the refused frame left no count behind");
        drop(a);
        let c = InFlight::try_enter(&n, 2).expect("a slot freed is taken again");
        drop((b, c));
        assert_eq!(n.load(Ordering::SeqCst), 0);
    }
}

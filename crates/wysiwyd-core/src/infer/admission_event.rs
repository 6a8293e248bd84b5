//! One debug event per learned-path frame that reached admission (target
//! `wysiwyd::admission`; `RUST_LOG=info,wysiwyd::admission=debug`): what the
//! forecast saw, what the frame got, and how it ended. Calls refused before
//! their body was read leave one too: by admission at their headers
//! (`Core::refuse_unread`) and by the server's frame limits, which price
//! nothing (`Core::note_limit_refusal`). With
//! `--log-format json` the events are one JSON object a line, which
//! `scripts/admission_report.py` turns into the forecast's error by the load
//! around each frame (README "Under load").
//!
//! Why an event per frame and not only metrics: `wysiwyd_prediction_ratio`
//! says how wrong the forecast is, not when. Whether a frame ran late
//! because of the frames ahead of it or the ones admitted after it is
//! only visible frame by frame, and that is what decides what admission
//! should model next.
//!
//! The event goes out when the record is dropped, so a frame whose caller
//! went away (its future dropped mid-pipeline) is logged too, as
//! `cancelled`. With the target off nothing is recorded.

use super::admission::Forecast;
use super::ahead::Units;
use std::time::{Duration, Instant};

pub const TARGET: &str = "wysiwyd::admission";

/// The pipeline ahead of a frame when it was admitted (besides its
/// forecast). Durations and units are what admission priced, `None` where
/// no batch was measured yet (logged as -1).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Seen {
    /// Model work of the frames in flight not yet submitted (`infer::ahead`).
    pub ahead: Units,
    /// The frame's own expected units.
    pub own: Units,
    /// Admitted frames in flight, this one not included.
    pub frames_ahead: usize,
    /// Each batcher's prediction for its backlog, the work ahead and this
    /// frame's own work (parts of the raw forecast).
    pub ifst: Option<Duration>,
    pub mdcnet: Option<Duration>,
}

/// How the frame ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Refused,
    Served {
        late_instances: usize,
    },
    /// DEADLINE_EXCEEDED at a stage boundary or a model's latest start.
    Stopped,
    /// Any other error after admission.
    Failed,
    /// Its future was dropped before it ended (the caller went away).
    Cancelled,
}

impl Outcome {
    fn name(self) -> &'static str {
        match self {
            Outcome::Refused => "refused",
            Outcome::Served { .. } => "served",
            Outcome::Stopped => "stopped",
            Outcome::Failed => "failed",
            Outcome::Cancelled => "cancelled",
        }
    }
}

/// One frame's record, logged on drop.
#[derive(Debug)]
pub struct AdmissionEvent {
    frame_id: String,
    instances: usize,
    decision: &'static str,
    forecast: Forecast,
    seen: Seen,
    /// Milliseconds from `epoch` (the core's start) to the admission.
    admitted_at_ms: f64,
    admitted: Instant,
    outcome: Outcome,
}

fn ms(d: Duration) -> f64 {
    // Two decimals: 10 us is below any stage's resolution here.
    (d.as_secs_f64() * 1e5).round() / 100.0
}

impl AdmissionEvent {
    /// A record for one frame, `None` when the target is off.
    pub fn new(
        frame_id: &str,
        instances: usize,
        decision: &'static str,
        forecast: Forecast,
        seen: Seen,
        epoch: Instant,
    ) -> Option<AdmissionEvent> {
        if !tracing::enabled!(target: TARGET, tracing::Level::DEBUG) {
            return None;
        }
        let admitted = Instant::now();
        Some(AdmissionEvent {
            frame_id: frame_id.to_string(),
            instances,
            decision,
            forecast,
            seen,
            admitted_at_ms: ms(admitted.saturating_duration_since(epoch)),
            admitted,
            outcome: Outcome::Cancelled,
        })
    }

    /// Logs at once the record of a frame refused where it stands (with
    /// the target on): the refusals made before a body was read, which
    /// have no run to wait for.
    pub fn refused(
        frame_id: &str,
        instances: usize,
        decision: &'static str,
        forecast: Forecast,
        seen: Seen,
        epoch: Instant,
    ) {
        if let Some(mut e) = Self::new(frame_id, instances, decision, forecast, seen, epoch) {
            e.end(Outcome::Refused);
        }
    }

    pub fn end(&mut self, outcome: Outcome) {
        self.outcome = outcome;
    }
}

impl Drop for AdmissionEvent {
    fn drop(&mut self) {
        let f = &self.forecast;
        let s = &self.seen;
        let opt = |d: Option<Duration>| d.map_or(-1.0, ms);
        let elapsed = if self.outcome == Outcome::Refused { 0.0 } else { ms(self.admitted.elapsed()) };
        let late_instances = match self.outcome {
            Outcome::Served { late_instances } => late_instances,
            _ => 0,
        };
        tracing::debug!(
            target: TARGET,
            frame_id = %self.frame_id,
            instances = self.instances,
            decision = self.decision,
            outcome = self.outcome.name(),
            admitted_at_ms = self.admitted_at_ms,
            elapsed_ms = elapsed,
            remaining_ms = opt(f.remaining),
            forecast_ms = opt(f.learned),
            raw_ms = opt(f.raw_learned),
            cheap_ms = ms(f.cheap),
            ifst_ms = opt(s.ifst),
            mdcnet_ms = opt(s.mdcnet),
            frames_ahead = s.frames_ahead,
            ahead_ifst_units = s.ahead.ifst,
            ahead_mdcnet_units = s.ahead.mdcnet,
            own_ifst_units = s.own.ifst,
            own_mdcnet_units = s.own.mdcnet,
            late_instances,
            "frame admission"
        );
    }
}

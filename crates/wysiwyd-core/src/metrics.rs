//! Metric names and the recording calls, through the `metrics` facade:
//! names and labels are part of the public interface (README "Metrics");
//! every histogram is in seconds. The exporter (Prometheus text on
//! `/metrics`) is installed by the server crate; without one these calls
//! cost nothing.

use crate::frame::{Stage, StageTimings};

pub const STAGE_DURATION: &str = "wysiwyd_stage_duration_seconds";
pub const FRAME_DURATION: &str = "wysiwyd_frame_duration_seconds";
pub const BATCH_SIZE: &str = "wysiwyd_batch_size";
pub const QUEUE_DEPTH: &str = "wysiwyd_queue_depth";
pub const REQUESTS_TOTAL: &str = "wysiwyd_requests_total";
pub const INSTANCES_TOTAL: &str = "wysiwyd_instances_total";
/// Frames (or queued instances) refused or stopped for overload or time, by `reason`.
pub const REFUSALS_TOTAL: &str = "wysiwyd_refusals_total";
/// Instances served by a cheaper method to hold the deadline, by `reason`.
pub const DEGRADED_INSTANCES_TOTAL: &str = "wysiwyd_degraded_instances_total";
/// Learned-path instances answered empty for too little lidar evidence
/// (`frame::Confidence` below the request's `min_confidence`).
pub const ABSTAINED_INSTANCES_TOTAL: &str = "wysiwyd_abstained_instances_total";
/// Points IFST kept for one instance and left to another whose surface they
/// lie on (`pipeline::claims`).
pub const RELEASED_POINTS_TOTAL: &str = "wysiwyd_released_points_total";
/// Frames served with a density budget, by the lattice cap they got
/// (`vertices`; `infer::density`).
pub const DENSITY_FRAMES_TOTAL: &str = "wysiwyd_density_frames_total";
/// Per item, submit to the start of its batch, by `model` (seconds).
pub const QUEUE_WAIT: &str = "wysiwyd_queue_wait_seconds";
/// Admitted frames: the completion predicted at admission (seconds).
pub const PREDICTED_DURATION: &str = "wysiwyd_predicted_frame_duration_seconds";
/// Admitted frames: actual over predicted duration (1 = exact; unitless).
pub const PREDICTION_RATIO: &str = "wysiwyd_prediction_ratio";
/// Frames that carried a deadline and were decoded, by `outcome`:
/// `on_time`, `stopped` (DEADLINE_EXCEEDED), or served late, split by where
/// the deadline passed (`late_in_pipeline`: before the core handed the
/// result back; `late_in_encode`: while the response was built), or
/// `cancelled` (the call was dropped unanswered). A frame on time here but
/// late at the client lost its time on the wire or in the client.
pub const DEADLINE_OUTCOMES_TOTAL: &str = "wysiwyd_deadline_outcomes_total";
/// Served frames answered after their deadline: by how much (seconds).
pub const LATE_BY: &str = "wysiwyd_late_by_seconds";
/// Frames accepted and not yet answered, every transport together (the
/// autoscaler's signal: unlike a rate it counts work the service holds).
pub const IN_FLIGHT_FRAMES: &str = "wysiwyd_in_flight_frames";
/// The frame limit in force now (`--in-flight-limit adaptive` moves it).
pub const IN_FLIGHT_LIMIT: &str = "wysiwyd_in_flight_limit";
/// Always 1; its labels say what is running (version, contract, git sha).
pub const BUILD_INFO: &str = "wysiwyd_build_info";

/// Records a served frame: every stage and the whole, per transport.
pub fn record_frame(transport: &'static str, t: &StageTimings) {
    for (stage, us) in t.stages().filter(|(s, _)| *s != Stage::Total) {
        metrics::histogram!(STAGE_DURATION, "stage" => stage.name()).record(us as f64 / 1e6);
    }
    metrics::histogram!(FRAME_DURATION, "transport" => transport).record(t.total_us as f64 / 1e6);
}

/// Counts a request by transport and outcome (`ok` or a gRPC code name).
pub fn record_request(transport: &'static str, outcome: &'static str) {
    metrics::counter!(REQUESTS_TOTAL, "transport" => transport, "outcome" => outcome).increment(1);
}

pub fn record_instance(method: &'static str) {
    metrics::counter!(INSTANCES_TOTAL, "method" => method).increment(1);
}

pub fn record_abstained(instances: usize) {
    metrics::counter!(ABSTAINED_INSTANCES_TOTAL).increment(instances as u64);
}

pub fn record_released(points: usize) {
    metrics::counter!(RELEASED_POINTS_TOTAL).increment(points as u64);
}

pub fn record_lattice_cap(vertices: usize) {
    metrics::counter!(DENSITY_FRAMES_TOTAL, "vertices" => vertices.to_string()).increment(1);
}

pub fn record_batch(model: &'static str, size: usize) {
    metrics::histogram!(BATCH_SIZE, "model" => model).record(size as f64);
}

pub fn set_queue_depth(model: &'static str, depth: usize) {
    metrics::gauge!(QUEUE_DEPTH, "model" => model).set(depth as f64);
}

pub fn record_refusal(reason: &'static str) {
    record_refusals(reason, 1);
}

/// `n` refusals at once (a group of instances refused together).
pub fn record_refusals(reason: &'static str, n: usize) {
    metrics::counter!(REFUSALS_TOTAL, "reason" => reason).increment(n as u64);
}

pub fn record_degraded(reason: &'static str, instances: usize) {
    metrics::counter!(DEGRADED_INSTANCES_TOTAL, "reason" => reason).increment(instances as u64);
}

pub fn record_queue_wait(model: &'static str, wait: std::time::Duration) {
    metrics::histogram!(QUEUE_WAIT, "model" => model).record(wait.as_secs_f64());
}

/// An admitted frame's predicted and actual duration (receipt to answer).
pub fn record_prediction(predicted: std::time::Duration, actual: std::time::Duration) {
    metrics::histogram!(PREDICTED_DURATION).record(predicted.as_secs_f64());
    if !predicted.is_zero() {
        metrics::histogram!(PREDICTION_RATIO).record(actual.as_secs_f64() / predicted.as_secs_f64());
    }
}

/// Where a frame with a deadline ended up (see [`DEADLINE_OUTCOMES_TOTAL`]).
pub fn record_deadline_outcome(outcome: &'static str) {
    metrics::counter!(DEADLINE_OUTCOMES_TOTAL, "outcome" => outcome).increment(1);
}

/// A served frame's answer came `by` after its deadline.
pub fn record_late_by(by: std::time::Duration) {
    metrics::histogram!(LATE_BY).record(by.as_secs_f64());
}

/// One more (`+1`) or one fewer (`-1`) frame in flight.
pub fn add_in_flight(delta: f64) {
    metrics::gauge!(IN_FLIGHT_FRAMES).increment(delta);
}

/// The frame limit in force now (see [`IN_FLIGHT_LIMIT`]).
pub fn set_in_flight_limit(frames: usize) {
    metrics::gauge!(IN_FLIGHT_LIMIT).set(frames as f64);
}

pub fn set_build_info(version: &'static str, contract: &'static str, git_sha: &'static str) {
    metrics::gauge!(BUILD_INFO, "version" => version, "contract" => contract, "git_sha" => git_sha).set(1.0);
}

//! Prometheus metrics. Names and labels are part of the public interface
//! (README "Metrics"); every histogram is in seconds.

use crate::frame::StageTimings;
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;

pub const STAGE_DURATION: &str = "wysiwyd_stage_duration_seconds";
pub const FRAME_DURATION: &str = "wysiwyd_frame_duration_seconds";
pub const BATCH_SIZE: &str = "wysiwyd_batch_size";
pub const QUEUE_DEPTH: &str = "wysiwyd_queue_depth";
pub const REQUESTS_TOTAL: &str = "wysiwyd_requests_total";
pub const INSTANCES_TOTAL: &str = "wysiwyd_instances_total";

static HANDLE: OnceLock<Option<PrometheusHandle>> = OnceLock::new();

/// Installs the global recorder once per process and returns its handle
/// (None if another recorder was installed first, e.g. by an embedding app).
pub fn install() -> Option<PrometheusHandle> {
    HANDLE
        .get_or_init(|| {
            let seconds =
                [0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0];
            let sizes = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
            PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &seconds)
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(BATCH_SIZE.into()), &sizes))
                .ok()?
                .install_recorder()
                .ok()
        })
        .clone()
}

/// Records a served frame: every stage and the whole, per transport.
pub fn record_frame(transport: &'static str, t: &StageTimings) {
    for (stage, us) in t.stages() {
        if stage != "total" {
            metrics::histogram!(STAGE_DURATION, "stage" => stage).record(us as f64 / 1e6);
        }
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

pub fn record_batch(model: &'static str, size: usize) {
    metrics::histogram!(BATCH_SIZE, "model" => model).record(size as f64);
}

pub fn set_queue_depth(model: &'static str, depth: usize) {
    metrics::gauge!(QUEUE_DEPTH, "model" => model).set(depth as f64);
}

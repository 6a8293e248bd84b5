//! The Prometheus exporter behind `GET /metrics`: one global recorder for
//! the metrics the core and the transports record (`wysiwyd_core::metrics`).
//!
//! Buckets resolve the paper's 58 ms frame budget (about 60 ms is what a
//! frame takes at one in flight): the frame histogram has 58 ms as an edge
//! and steps of 10-15 ms around it, so "share of frames within budget" is
//! one bucket ratio. Stage histograms share those edges and add sub-ms ones
//! below, since most CPU stages take 0.02 to 5 ms (encode 20 us, unproject
//! 0.1 ms, decode 0.5 ms). Both go on to 2.5 s and 5 s so an overloaded
//! service's tail is not one `+Inf` bucket.

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;
use wysiwyd_core::metrics::{BATCH_SIZE, FRAME_DURATION, LATE_BY, PREDICTION_RATIO, QUEUE_WAIT, STAGE_DURATION};

static HANDLE: OnceLock<Option<PrometheusHandle>> = OnceLock::new();

/// Frame durations, seconds: 1 ms .. 1 s around the 58 ms budget, then the tail.
pub const FRAME_BUCKETS: [f64; 18] =
    [0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.058, 0.07, 0.085, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0];

/// Actual over predicted frame duration (1 = the admission forecast was exact).
pub const RATIO_BUCKETS: [f64; 10] = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0, 4.0, 8.0];

/// Stage durations, seconds: 50 us .. 0.5 ms, then the frame edges.
pub fn stage_buckets() -> Vec<f64> {
    let mut b = vec![0.00005, 0.0001, 0.00025, 0.0005];
    b.extend_from_slice(&FRAME_BUCKETS);
    b
}

/// The git commit baked in at build time (`WYSIWYD_GIT_SHA=$(git rev-parse
/// HEAD) cargo build`, as the container build does); `unknown` otherwise,
/// so a plain `cargo build` stays independent of git.
pub const GIT_SHA: &str = match option_env!("WYSIWYD_GIT_SHA") {
    Some(s) => s,
    None => "unknown",
};

/// Installs the global recorder once per process and returns its handle
/// (None if another recorder was installed first, e.g. by an embedding
/// app), and sets `wysiwyd_build_info`.
pub fn install() -> Option<PrometheusHandle> {
    HANDLE
        .get_or_init(|| {
            let sizes = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
            let handle = PrometheusBuilder::new()
                .set_buckets(&FRAME_BUCKETS)
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(FRAME_DURATION.into()), &FRAME_BUCKETS))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(STAGE_DURATION.into()), &stage_buckets()))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(QUEUE_WAIT.into()), &stage_buckets()))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(LATE_BY.into()), &stage_buckets()))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(PREDICTION_RATIO.into()), &RATIO_BUCKETS))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(BATCH_SIZE.into()), &sizes))
                .ok()?
                .install_recorder()
                .ok()?;
            wysiwyd_core::metrics::set_build_info(env!("CARGO_PKG_VERSION"), wysiwyd_core::contract::CONTRACT, GIT_SHA);
            Some(handle)
        })
        .clone()
}

//! One frame through the service, the same for every transport: parse,
//! decode + validate, `Core::densify`, encode; with the frame's span,
//! its metrics and its outcome.

use super::{decode, encode};
use crate::error::Result;
use crate::frame::StageTimings;
use crate::pipeline::{Core, RequestTiming};
use crate::proto;
use std::sync::Arc;
use std::time::Instant;
use tracing::field::Empty;
use tracing::Instrument as _;

/// What the transports share: the core and the contract string they stamp
/// on every response (computed once: the models do not change while serving).
pub struct Shared {
    pub core: Arc<Core>,
    pub contract: String,
}

impl Shared {
    pub fn new(core: Arc<Core>) -> Shared {
        let contract = core.served_by();
        Shared { core, contract }
    }

    /// Runs one request. `parse` turns the wire form into the proto message
    /// (identity for gRPC, where tonic already decoded it); its time counts
    /// as decode time. `received` is when the request reached the service:
    /// the start of `total_us` and the anchor of `deadline_ms`.
    pub async fn densify(
        &self,
        transport: &'static str,
        received: Instant,
        parse: impl FnOnce() -> Result<proto::DensifyRequest>,
    ) -> Result<proto::DensifyResponse> {
        let span = tracing::info_span!(
            "frame",
            transport,
            frame_id = Empty,
            method = Empty,
            instances = Empty,
            points = Empty,
            outcome = Empty,
            decode_us = Empty,
            frustum_us = Empty,
            split_us = Empty,
            ifst_queue_us = Empty,
            ifst_compute_us = Empty,
            mesh_us = Empty,
            mdcnet_queue_us = Empty,
            mdcnet_compute_us = Empty,
            unproject_us = Empty,
            encode_us = Empty,
            total_us = Empty,
        );
        let outcome = self.run(received, parse, &span).instrument(span.clone()).await;
        match &outcome {
            Ok((_, timings, methods)) => {
                crate::metrics::record_request(transport, "ok");
                crate::metrics::record_frame(transport, timings);
                for m in methods {
                    crate::metrics::record_instance(m);
                }
                span.record("outcome", "ok");
                record_timings(&span, timings);
                span.in_scope(|| tracing::debug!(total_us = timings.total_us, "frame served"));
            }
            Err(e) => {
                crate::metrics::record_request(transport, e.kind.code_name());
                span.record("outcome", e.kind.code_name());
                span.in_scope(|| tracing::info!(field = %e.field, error = %e.message, "frame refused"));
            }
        }
        outcome.map(|(resp, _, _)| resp)
    }

    async fn run(
        &self,
        received: Instant,
        parse: impl FnOnce() -> Result<proto::DensifyRequest>,
        span: &tracing::Span,
    ) -> Result<(proto::DensifyResponse, StageTimings, Vec<&'static str>)> {
        let decode_start = Instant::now();
        let req = parse()?;
        span.record("frame_id", req.frame_id.as_str());
        let frame = decode::decode_request(req, self.core.limits(), received)?;
        let decode_us = u64::try_from(decode_start.elapsed().as_micros()).unwrap_or(u64::MAX);
        span.record("method", frame.options.method.name());
        span.record("instances", frame.instances.len());
        span.record("points", frame.points.len());
        let mut result = self.core.densify(frame, RequestTiming { received, decode_us }).await?;
        result.timings.decode_us = decode_us;
        let methods: Vec<&'static str> = result.instances.iter().map(|i| i.method.name()).collect();
        let (resp, timings) = encode::encode_response(result, &self.contract, received);
        Ok((resp, timings, methods))
    }
}

fn record_timings(span: &tracing::Span, t: &StageTimings) {
    span.record("decode_us", t.decode_us);
    span.record("frustum_us", t.frustum_us);
    span.record("split_us", t.split_us);
    span.record("ifst_queue_us", t.ifst_queue_us);
    span.record("ifst_compute_us", t.ifst_compute_us);
    span.record("mesh_us", t.mesh_us);
    span.record("mdcnet_queue_us", t.mdcnet_queue_us);
    span.record("mdcnet_compute_us", t.mdcnet_compute_us);
    span.record("unproject_us", t.unproject_us);
    span.record("encode_us", t.encode_us);
    span.record("total_us", t.total_us);
}

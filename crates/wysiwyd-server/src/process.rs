//! One frame through the service, the same for every transport: parse,
//! decode + validate, `Core::densify`, encode; with the frame's span,
//! its metrics and its outcome.

use super::{decode, encode};
use crate::proto;
use std::sync::Arc;
use std::time::Instant;
use tracing::field::Empty;
use tracing::Instrument as _;
use wysiwyd_core::error::Result;
use wysiwyd_core::frame::StageTimings;
use wysiwyd_core::{Core, RequestTiming};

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
        let span = frame_span(transport);
        let outcome = self.run(received, parse, &span).instrument(span.clone()).await;
        match &outcome {
            Ok((_, timings, methods)) => {
                wysiwyd_core::metrics::record_request(transport, "ok");
                wysiwyd_core::metrics::record_frame(transport, timings);
                for m in methods {
                    wysiwyd_core::metrics::record_instance(m);
                }
                span.record("outcome", "ok");
                record_timings(&span, timings);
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
        let result = self.core.densify(frame, RequestTiming { received, decode_us }).await?;
        let methods: Vec<&'static str> = result.instances.iter().map(|i| i.method.name()).collect();
        let (resp, timings) = encode::encode_response(result, &self.contract, received);
        Ok((resp, timings, methods))
    }
}

/// The frame's span, with a field per stage of the stage table
/// (`wysiwyd_core::with_stages!`) and its recorder.
macro_rules! frame_span {
    ($($variant:ident $field:ident $name:literal,)*) => {
        fn frame_span(transport: &'static str) -> tracing::Span {
            tracing::info_span!(
                "frame",
                transport,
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

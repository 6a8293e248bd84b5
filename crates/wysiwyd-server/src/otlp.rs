//! OpenTelemetry trace hooks of the frame span (cargo feature `otlp`; the
//! exporter itself is installed by the CLI, `wysiwyd --otlp-endpoint`).
//! Without the feature both calls do nothing and the frame span still
//! carries the caller's `trace_id` and `parent_span_id` as plain fields.
//!
//! - [`link`] makes the frame span a child of the caller's `traceparent`.
//! - [`stage_spans`] adds one child span per stage of the stage table,
//!   built after the frame from its `StageTimings` and laid end to end from
//!   the frame's receipt (the stages run one after another within a frame;
//!   a model stage's `queue` then `compute`, whose split is the one the
//!   response reports). This keeps the core free of tracing exporters and
//!   the spans equal to the figures the client sees.

use super::request_context::RequestContext;
use std::time::Instant;
use wysiwyd_core::frame::StageTimings;

#[cfg(not(feature = "otlp"))]
pub fn link(_span: &tracing::Span, _ctx: &RequestContext) {}

#[cfg(not(feature = "otlp"))]
pub fn stage_spans(_span: &tracing::Span, _received: Instant, _t: &StageTimings) {}

#[cfg(feature = "otlp")]
pub fn link(span: &tracing::Span, ctx: &RequestContext) {
    use opentelemetry::trace::{SpanContext, SpanId, TraceContextExt as _, TraceFlags, TraceId, TraceState};
    use tracing_opentelemetry::OpenTelemetrySpanExt as _;
    let Some(t) = ctx.trace else { return };
    let remote = SpanContext::new(
        TraceId::from_bytes(t.trace_id),
        SpanId::from_bytes(t.parent_id),
        TraceFlags::new(t.flags),
        true,
        TraceState::default(),
    );
    let _ = span.set_parent(opentelemetry::Context::new().with_remote_span_context(remote));
}

#[cfg(feature = "otlp")]
pub fn stage_spans(span: &tracing::Span, received: Instant, t: &StageTimings) {
    use opentelemetry::trace::{Span as _, Tracer as _};
    use std::time::{Duration, SystemTime};
    use tracing_opentelemetry::OpenTelemetrySpanExt as _;
    use wysiwyd_core::frame::Stage;
    let parent = span.context();
    let tracer = opentelemetry::global::tracer("wysiwyd");
    let mut at = SystemTime::now().checked_sub(received.elapsed()).unwrap_or_else(SystemTime::now);
    for (stage, us) in t.stages().filter(|(s, _)| *s != Stage::Total) {
        let end = at + Duration::from_micros(us);
        let mut s = tracer.span_builder(stage.name()).with_start_time(at).start_with_context(&tracer, &parent);
        s.end_with_timestamp(end);
        at = end;
    }
}

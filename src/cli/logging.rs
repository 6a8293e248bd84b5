//! Logs (stderr, text or JSON lines) and, with the `otlp` cargo feature,
//! OpenTelemetry trace export: the flags every subcommand takes.
//!
//! JSON lines carry the current span's fields (a frame's `request_id`,
//! `trace_id`, `frame_id`, ...) so a log collector can index them.

use clap::{Args, ValueEnum};
use tracing_subscriber::layer::SubscriberExt as _;
use tracing_subscriber::util::SubscriberInitExt as _;
use tracing_subscriber::EnvFilter;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line, with the current span's fields.
    Json,
}

#[derive(Args, Debug, Clone, Default)]
pub struct LogArgs {
    /// Log line format on stderr (level: RUST_LOG, default info).
    #[arg(long, global = true, env = "WYSIWYD_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,

    /// Export traces (a span per frame and per stage) over OTLP/gRPC to this collector, e.g.
    /// http://otel-collector:4317. Needs a build with `--features otlp`.
    #[arg(long, global = true, env = "WYSIWYD_OTLP_ENDPOINT")]
    pub otlp_endpoint: Option<String>,
}

/// Flushes the trace exporter when dropped (inside the tokio runtime).
pub struct TracingGuard {
    #[cfg(feature = "otlp")]
    provider: Option<opentelemetry_sdk::trace::SdkTracerProvider>,
}

impl Drop for TracingGuard {
    fn drop(&mut self) {
        #[cfg(feature = "otlp")]
        if let Some(p) = self.provider.take() {
            if let Err(e) = p.shutdown() {
                eprintln!("warning: flushing the OTLP trace exporter: {e}");
            }
        }
    }
}

/// Installs the global subscriber: `default` level unless RUST_LOG says
/// otherwise. An already installed subscriber (an embedding process, a
/// test) is left in place.
pub fn init(args: &LogArgs, default: &str) -> anyhow::Result<TracingGuard> {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let text =
        (args.log_format == LogFormat::Text).then(|| tracing_subscriber::fmt::layer().with_writer(std::io::stderr));
    let json = (args.log_format == LogFormat::Json).then(|| {
        tracing_subscriber::fmt::layer()
            .json()
            .with_current_span(true)
            .with_span_list(false)
            .with_writer(std::io::stderr)
    });
    #[cfg(feature = "otlp")]
    let (otel, provider) = match &args.otlp_endpoint {
        Some(endpoint) => {
            let (layer, provider) = otlp::layer(endpoint)?;
            (Some(layer), Some(provider))
        }
        None => (None, None),
    };
    #[cfg(not(feature = "otlp"))]
    let otel: Option<tracing_subscriber::layer::Identity> = match &args.otlp_endpoint {
        Some(_) => anyhow::bail!("--otlp-endpoint: this build has no OTLP export; build with `--features otlp`"),
        None => None,
    };
    let _ = tracing_subscriber::registry().with(filter).with(text).with(json).with(otel).try_init();
    Ok(TracingGuard {
        #[cfg(feature = "otlp")]
        provider,
    })
}

/// Text logs at info (for embedders of the CLI's helpers).
pub fn init_tracing() {
    init_tracing_with("info");
}

/// Text logs to stderr at `default` unless RUST_LOG says otherwise (the
/// bench keeps the in-process service quiet with "warn").
pub fn init_tracing_with(default: &str) {
    if let Ok(guard) = init(&LogArgs::default(), default) {
        std::mem::forget(guard);
    }
}

#[cfg(feature = "otlp")]
mod otlp {
    use opentelemetry::trace::TracerProvider as _;
    use opentelemetry_otlp::WithExportConfig as _;
    use opentelemetry_sdk::trace::SdkTracerProvider;

    /// The tracing layer that exports spans to `endpoint`, and its provider
    /// (shut down at exit to flush). Also sets the global tracer provider,
    /// which the server's per-stage spans use.
    pub fn layer<S>(
        endpoint: &str,
    ) -> anyhow::Result<(
        tracing_opentelemetry::OpenTelemetryLayer<S, opentelemetry_sdk::trace::Tracer>,
        SdkTracerProvider,
    )>
    where
        S: tracing::Subscriber + for<'span> tracing_subscriber::registry::LookupSpan<'span>,
    {
        let exporter = opentelemetry_otlp::SpanExporter::builder()
            .with_tonic()
            .with_endpoint(endpoint)
            .build()
            .map_err(|e| anyhow::anyhow!("--otlp-endpoint {endpoint}: {e}"))?;
        let resource = opentelemetry_sdk::Resource::builder().with_service_name("wysiwyd").build();
        let provider = SdkTracerProvider::builder().with_batch_exporter(exporter).with_resource(resource).build();
        opentelemetry::global::set_tracer_provider(provider.clone());
        let tracer = provider.tracer("wysiwyd");
        Ok((tracing_opentelemetry::layer().with_tracer(tracer), provider))
    }
}

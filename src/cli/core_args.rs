//! Flags shared by every subcommand that runs the pipeline (`serve`,
//! `densify`): models, limits and batching. Each flag can also be set by an
//! environment variable, for containers.

use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::time::Duration;
use wysiwyd_core::config::{
    BatchConfig, CoreConfig, Limits, OverloadPolicy, MAX_EDGE_TRIM_PX, SERVICE_DENSITY_BUDGET, SERVICE_MDC_MAX_VERTICES,
};
use wysiwyd_core::contract::{Caps, IFST_MAX_POINTS, MDC_MAX_VERTICES};
use wysiwyd_core::core::ms;

#[derive(Args, Debug, Clone)]
pub struct CoreArgs {
    /// Folder with ifst.onnx and mdcnet.onnx (default: the bundled models in the repository's models/).
    #[arg(long, env = "WYSIWYD_MODELS")]
    pub models: Option<PathBuf>,

    /// Path of libonnxruntime.so (default: $ORT_DYLIB_PATH, else .ort/ from scripts/setup-ort.sh).
    #[arg(long, env = "WYSIWYD_ORT_LIB")]
    pub ort_lib: Option<PathBuf>,

    /// Most lidar points accepted in one frame.
    #[arg(long, env = "WYSIWYD_MAX_POINTS", default_value_t = Limits::default().max_points)]
    pub max_points: usize,

    /// Most instances accepted in one frame.
    #[arg(long, env = "WYSIWYD_MAX_INSTANCES", default_value_t = Limits::default().max_instances)]
    pub max_instances: usize,

    /// Most pixels accepted in one instance mask.
    #[arg(long, env = "WYSIWYD_MAX_MASK_PIXELS", default_value_t = Limits::default().max_mask_pixels)]
    pub max_mask_pixels: usize,

    /// Largest box (width x height pixels) of one instance mask.
    #[arg(long, env = "WYSIWYD_MAX_MASK_BOX_PIXELS", default_value_t = Limits::default().max_mask_box_pixels)]
    pub max_mask_box_pixels: u64,

    /// Most frustum-stage work in one frame (points x instances); a request above it is refused at decode.
    #[arg(long, env = "WYSIWYD_MAX_WORK", default_value_t = Limits::default().max_work)]
    pub max_work: u64,

    /// Largest response a request may ask for (bytes, estimated from pixel_stride, return_merged,
    /// return_kept before anything is computed).
    #[arg(long, env = "WYSIWYD_MAX_RESPONSE_BYTES", default_value_t = Limits::default().max_response_bytes)]
    pub max_response_bytes: u64,

    /// Deadline (ms from receipt) of a request that sets none; 0 = none.
    #[arg(long, env = "WYSIWYD_DEFAULT_DEADLINE_MS", default_value_t = default_deadline_ms())]
    pub default_deadline_ms: u64,

    /// A frame whose learned path cannot meet its deadline: refuse it at once (RESOURCE_EXHAUSTED,
    /// DEADLINE_UNREACHABLE, with a retry hint) unless it sets options.allow_degrade, or degrade it
    /// (some instances served by `nearest`).
    #[arg(long, env = "WYSIWYD_OVERLOAD_POLICY", value_enum, default_value_t = Policy::from(OverloadPolicy::default()))]
    pub overload_policy: Policy,

    /// IFST batcher: most padded points in one batch.
    #[arg(long, env = "WYSIWYD_IFST_MAX_BATCH_COST", default_value_t = BatchConfig::default().max_batch_cost)]
    pub ifst_max_batch_cost: usize,

    /// IFST batcher: longest wait (ms) of a batch's first instance for company.
    #[arg(long, env = "WYSIWYD_IFST_MAX_DELAY_MS", default_value_t = default_delay_ms())]
    pub ifst_max_delay_ms: f64,

    /// IFST batcher: waiting instances beyond which requests get RESOURCE_EXHAUSTED.
    #[arg(long, env = "WYSIWYD_IFST_QUEUE", default_value_t = BatchConfig::default().queue_capacity)]
    pub ifst_queue: usize,

    /// IFST: session worker threads (one ONNX session each).
    #[arg(long, env = "WYSIWYD_IFST_WORKERS", default_value_t = BatchConfig::default().workers)]
    pub ifst_workers: usize,

    /// IFST: ONNX Runtime intra-op threads per session.
    #[arg(long, env = "WYSIWYD_IFST_THREADS", default_value_t = BatchConfig::default().intra_threads)]
    pub ifst_threads: usize,

    /// MDCNet batcher: most padded vertices in one batch.
    #[arg(long, env = "WYSIWYD_MDCNET_MAX_BATCH_COST", default_value_t = BatchConfig::default().max_batch_cost)]
    pub mdcnet_max_batch_cost: usize,

    /// MDCNet batcher: longest wait (ms) of a batch's first instance for company.
    #[arg(long, env = "WYSIWYD_MDCNET_MAX_DELAY_MS", default_value_t = default_delay_ms())]
    pub mdcnet_max_delay_ms: f64,

    /// MDCNet batcher: waiting instances beyond which requests get RESOURCE_EXHAUSTED.
    #[arg(long, env = "WYSIWYD_MDCNET_QUEUE", default_value_t = BatchConfig::default().queue_capacity)]
    pub mdcnet_queue: usize,

    /// MDCNet: session worker threads (one ONNX session each).
    #[arg(long, env = "WYSIWYD_MDCNET_WORKERS", default_value_t = BatchConfig::default().workers)]
    pub mdcnet_workers: usize,

    /// MDCNet: ONNX Runtime intra-op threads per session.
    #[arg(long, env = "WYSIWYD_MDCNET_THREADS", default_value_t = BatchConfig::default().intra_threads)]
    pub mdcnet_threads: usize,

    /// A model batch running longer than this (ms) has stalled: its frames get UNAVAILABLE
    /// (MODEL_STALLED) and the worker is replaced; 0 = 50x the batch's predicted time, at least 5 s.
    #[arg(long, env = "WYSIWYD_BATCH_TIMEOUT_MS", default_value_t = 0.0)]
    pub batch_timeout_ms: f64,

    /// Intensity written on virtual points.
    #[arg(long, env = "WYSIWYD_VIRTUAL_INTENSITY", default_value_t = CoreConfig::default().virtual_intensity)]
    pub virtual_intensity: f32,

    /// Instances with fewer IFST-kept points fall back to the `nearest` method.
    #[arg(long, env = "WYSIWYD_MIN_KEPT_POINTS", default_value_t = CoreConfig::default().min_kept_points)]
    pub min_kept_points: usize,

    /// Learned-path instances whose confidence (IFST's kept points and their foreground probability,
    /// in [0, 1]) is below this are answered with no virtual points and flagged abstained, unless the
    /// request sets options.min_confidence; 0 = never abstain.
    #[arg(long, env = "WYSIWYD_MIN_CONFIDENCE", default_value_t = CoreConfig::default().min_confidence,
          value_parser = unit_interval)]
    pub min_confidence: f32,

    /// Virtual points within this many pixels of their instance mask's edge (where masks are least
    /// sure) are not returned, unless the request sets options.edge_trim_px; 0 = keep them all.
    #[arg(long, env = "WYSIWYD_EDGE_TRIM_PX", default_value_t = CoreConfig::default().edge_trim_px,
          value_parser = edge_trim_px())]
    pub edge_trim_px: u32,

    /// A point IFST kept for one instance that lies within this many metres (3D) of a point kept by
    /// an instance that kept more is left to that one (an occluder's returns inside a far object's
    /// mask); 0 = off.
    #[arg(long, env = "WYSIWYD_CLAIM_RADIUS_M", default_value_t = CoreConfig::default().claim_radius_m,
          value_parser = claim_radius_m)]
    pub claim_radius_m: f32,

    #[command(flatten)]
    pub caps: CapsArgs,

    /// Density by the time a frame has: serve each frame's MDCNet lattice at the largest size class
    /// up to --mdc-max-vertices whose forecast still finishes within this many ms of the frame's
    /// arrival (or by its deadline, if sooner), else at the trained 256; 0 = always at
    /// --mdc-max-vertices. Default: 58 (the paper's budget) for serve and the bench's server, so
    /// frames get up to 1024 vertices while the machine has time to spare and the trained 256 when
    /// it is busy; 0 for eval, densify and densify-dataset.
    #[arg(long, env = "WYSIWYD_DENSITY_BUDGET_MS")]
    pub density_budget_ms: Option<u64>,

    /// ms kept free before every deadline for the answer's way back (encode, the wire, the client):
    /// admission, degradation and the models' latest starts plan to finish this much earlier; the
    /// deadline itself still decides what is late.
    #[arg(long, env = "WYSIWYD_ANSWER_MARGIN_MS",
          default_value_t = ms(CoreConfig::default().answer_margin))]
    pub answer_margin_ms: u64,

    /// Threads for the CPU stages (frustum, split, mesh, fill, unproject), off the async runtime; 0 = one per core.
    #[arg(long, env = "WYSIWYD_CPU_THREADS", default_value_t = CoreConfig::default().cpu_threads)]
    pub cpu_threads: usize,
}

/// `--overload-policy` (the CLI spelling of [`OverloadPolicy`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Policy {
    Refuse,
    Degrade,
}

impl From<OverloadPolicy> for Policy {
    fn from(p: OverloadPolicy) -> Self {
        match p {
            OverloadPolicy::Refuse => Policy::Refuse,
            OverloadPolicy::Degrade => Policy::Degrade,
        }
    }
}

impl From<Policy> for OverloadPolicy {
    fn from(p: Policy) -> Self {
        match p {
            Policy::Refuse => OverloadPolicy::Refuse,
            Policy::Degrade => OverloadPolicy::Degrade,
        }
    }
}

/// A flag's "0 = none" duration.
pub fn positive_ms(ms: u64) -> Option<Duration> {
    (ms > 0).then(|| Duration::from_millis(ms))
}

fn default_deadline_ms() -> u64 {
    Limits::default().default_deadline.map_or(0, ms)
}

fn default_delay_ms() -> f64 {
    BatchConfig::default().max_queue_delay.as_secs_f64() * 1000.0
}

/// An edge trim width, 0 to `MAX_EDGE_TRIM_PX` pixels (the server's flag and `send`'s).
pub fn edge_trim_px() -> clap::builder::RangedI64ValueParser<u32> {
    clap::value_parser!(u32).range(0..=i64::from(MAX_EDGE_TRIM_PX))
}

/// A number in [0, 1].
pub fn unit_interval(s: &str) -> Result<f32, String> {
    number_in(s, 0.0, 1.0, "")
}

/// `s` as a number in `[lo, hi]`; `unit` follows the value in the error.
fn number_in(s: &str, lo: f32, hi: f32, unit: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|e| format!("{s:?}: {e}"))?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v}{unit} is not in [{lo}, {hi}]"))
    }
}

/// How large an instance is served (`contract::Caps`): density against
/// latency. Shared by the pipeline's subcommands and `export-samples`.
#[derive(Args, Debug, Clone, Copy)]
pub struct CapsArgs {
    /// IFST points per instance at most: larger frustums are subsampled with a fixed stride (the
    /// rest take the label of their nearest sampled point); 32 to 2048.
    #[arg(long, env = "WYSIWYD_IFST_MAX_POINTS", default_value_t = Caps::DEFAULT.ifst_points as u64,
          value_parser = clap::value_parser!(u64).range(32..=IFST_MAX_POINTS as u64))]
    pub ifst_max_points: u64,

    /// MDCNet lattice vertices per instance at most (one virtual point each at pixel_stride 0; the
    /// lattice's stride grows until the mask fits); 64 to 1024. Default: 1024 for serve and the
    /// bench's server (with the density budget choosing per frame), 256 (the trained cap) for eval,
    /// densify, densify-dataset and export-samples.
    #[arg(long, env = "WYSIWYD_MDC_MAX_VERTICES",
          value_parser = clap::value_parser!(u64).range(64..=MDC_MAX_VERTICES as u64))]
    pub mdc_max_vertices: Option<u64>,
}

/// The density a subcommand serves where `--mdc-max-vertices` and
/// `--density-budget-ms` are not given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Density {
    /// `serve` and the bench's in-process server: lattices up to
    /// `SERVICE_MDC_MAX_VERTICES` as each frame's time allows
    /// (`SERVICE_DENSITY_BUDGET`, `wysiwyd_core::config`).
    Service,
    /// The offline tools: the caps the weights were trained at, fixed, so
    /// that a figure does not depend on how busy the machine was.
    Trained,
}

impl CapsArgs {
    /// The parsers hold both within the contract's maxima, so they fit a usize.
    pub fn caps(&self, density: Density) -> Caps {
        let mdc_default = match density {
            Density::Service => SERVICE_MDC_MAX_VERTICES,
            Density::Trained => Caps::DEFAULT.mdc_vertices,
        };
        let mdc = self.mdc_max_vertices.map_or(mdc_default, |v| v as usize);
        Caps { ifst_points: self.ifst_max_points as usize, mdc_vertices: mdc }
    }
}

/// A claim radius: metres in [0, 5] (larger would join separate objects).
fn claim_radius_m(s: &str) -> Result<f32, String> {
    number_in(s, 0.0, 5.0, " m")
}

fn millis(ms: f64) -> Duration {
    Duration::from_secs_f64(ms.max(0.0) / 1000.0)
}

impl CoreArgs {
    pub fn to_config(&self, density: Density) -> CoreConfig {
        let budget = match (self.density_budget_ms, density) {
            (Some(ms), _) => positive_ms(ms),
            (None, Density::Service) => Some(SERVICE_DENSITY_BUDGET),
            (None, Density::Trained) => None,
        };
        let d = CoreConfig::default();
        let batch_timeout = (self.batch_timeout_ms > 0.0).then(|| millis(self.batch_timeout_ms));
        CoreConfig {
            models_dir: self.models.clone().unwrap_or(d.models_dir),
            ort_lib: self.ort_lib.clone(),
            limits: Limits {
                max_points: self.max_points,
                max_instances: self.max_instances,
                max_mask_pixels: self.max_mask_pixels,
                max_mask_box_pixels: self.max_mask_box_pixels,
                max_work: self.max_work,
                max_response_bytes: self.max_response_bytes,
                default_deadline: positive_ms(self.default_deadline_ms),
                ..d.limits
            },
            ifst: BatchConfig {
                max_batch_cost: self.ifst_max_batch_cost,
                max_queue_delay: millis(self.ifst_max_delay_ms),
                queue_capacity: self.ifst_queue,
                workers: self.ifst_workers.max(1),
                intra_threads: self.ifst_threads.max(1),
                batch_timeout,
            },
            mdcnet: BatchConfig {
                max_batch_cost: self.mdcnet_max_batch_cost,
                max_queue_delay: millis(self.mdcnet_max_delay_ms),
                queue_capacity: self.mdcnet_queue,
                workers: self.mdcnet_workers.max(1),
                intra_threads: self.mdcnet_threads.max(1),
                batch_timeout,
            },
            virtual_intensity: self.virtual_intensity,
            min_kept_points: self.min_kept_points,
            min_confidence: self.min_confidence,
            edge_trim_px: self.edge_trim_px,
            claim_radius_m: self.claim_radius_m,
            caps: self.caps.caps(density),
            density_budget: budget,
            drain_timeout: d.drain_timeout,
            overload_policy: self.overload_policy.into(),
            answer_margin: Duration::from_millis(self.answer_margin_ms),
            cpu_threads: self.cpu_threads,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        core: CoreArgs,
    }

    fn config(argv: &[&str], density: Density) -> CoreConfig {
        let mut all = vec!["x"];
        all.extend_from_slice(argv);
        Cli::try_parse_from(all).unwrap_or_else(|e| panic!("{e}")).core.to_config(density)
    }

    #[test]
    fn the_service_offers_raised_density_by_time_and_the_offline_tools_the_trained_caps() {
        let served = config(&[], Density::Service);
        assert_eq!(served.caps, Caps { ifst_points: Caps::DEFAULT.ifst_points, mdc_vertices: MDC_MAX_VERTICES });
        assert_eq!(served.density_budget, Some(Duration::from_millis(58)));
        let offline = config(&[], Density::Trained);
        assert_eq!((offline.caps, offline.density_budget), (Caps::DEFAULT, None));
        // Flags win over either default: a fixed raised cap, or the trained one on the service.
        let fixed = config(&["--mdc-max-vertices", "512", "--density-budget-ms", "0"], Density::Service);
        assert_eq!((fixed.caps.mdc_vertices, fixed.density_budget), (512, None));
        let trained = config(&["--mdc-max-vertices", "256"], Density::Service);
        assert_eq!(trained.caps.mdc_vertices, 256);
        let budgeted = config(&["--mdc-max-vertices", "1024", "--density-budget-ms", "40"], Density::Trained);
        assert_eq!((budgeted.caps.mdc_vertices, budgeted.density_budget), (1024, Some(Duration::from_millis(40))));
    }
}

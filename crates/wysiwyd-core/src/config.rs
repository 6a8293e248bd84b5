//! Service configuration shared by `serve`, `densify` and the tests: request
//! limits, batching knobs, worker pools. The CLI fills it from flags and
//! environment variables (see `main.rs`); `Default` is what `serve` uses,
//! but for its density (`SERVICE_MDC_MAX_VERTICES`, `SERVICE_DENSITY_BUDGET`).

use crate::contract::{Caps, MDC_MAX_VERTICES};
use std::path::PathBuf;
use std::time::Duration;

/// Bounds a request must respect; exceeding one is INVALID_ARGUMENT naming it.
#[derive(Clone, Debug)]
pub struct Limits {
    pub max_points: usize,
    pub max_instances: usize,
    /// Per instance, counted on the decoded mask.
    pub max_mask_pixels: usize,
    pub max_image_side: u32,
    /// Per instance, the area of the mask's box (the decoded crop is one
    /// byte per box pixel): checked before the crop is allocated, so a thin
    /// diagonal mask over a huge image cannot make a request allocate
    /// gigabytes.
    pub max_mask_box_pixels: u64,
    /// Most frustum-stage work in one frame, in point tests: points x
    /// instances (each instance's frustum may hold every point, so this
    /// also bounds what the frustum stage allocates). Refused at decode.
    pub max_work: u64,
    /// Largest response a request may ask for (virtual points from
    /// `pixel_stride`, `return_merged`, `return_kept`), estimated from the
    /// request before anything is computed.
    pub max_response_bytes: u64,
    /// The deadline of a request that sets none (`options.deadline_ms`, or
    /// on unary gRPC `grpc-timeout`); `None` = such a request has none.
    pub default_deadline: Option<Duration>,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_points: 400_000,
            max_instances: 64,
            max_mask_pixels: 200_000,
            max_image_side: 8192,
            max_mask_box_pixels: 1 << 21,
            // A KITTI frame (~120-130k points) with 64 masks is ~8.3M.
            max_work: 16_000_000,
            // The gRPC message cap (`wysiwyd_proto::MAX_MESSAGE_BYTES`) is
            // 256 MiB; a KITTI frame with 64 masks at pixel_stride 1 and
            // return_merged is well under 64 MiB.
            max_response_bytes: 64 << 20,
            default_deadline: None,
        }
    }
}

/// Knobs of one model's dynamic batcher.
#[derive(Clone, Debug)]
pub struct BatchConfig {
    /// Most padded units (points for IFST, vertices for MDCNet) in one batch.
    pub max_batch_cost: usize,
    /// Longest time the first item of a batch waits for company.
    pub max_queue_delay: Duration,
    /// Items waiting beyond this are refused at once (RESOURCE_EXHAUSTED).
    pub queue_capacity: usize,
    /// Session worker threads (one ONNX session each).
    pub workers: usize,
    /// ONNX Runtime intra-op threads per session.
    pub intra_threads: usize,
    /// A batch running longer than this has stalled (the model hangs): its
    /// items are answered UNAVAILABLE (`MODEL_STALLED`) and the worker is
    /// replaced. `None` = [`STALL_FACTOR`] times the batch's predicted
    /// compute time, at least [`STALL_FLOOR`].
    pub batch_timeout: Option<Duration>,
}

/// Without `batch_timeout`, a batch has stalled once it has run this many
/// times its predicted compute time...
pub const STALL_FACTOR: f64 = 50.0;
/// ... and at least this long: a busy shared machine may slow a batch
/// tenfold, and a false alarm costs a worker rebuild (seconds of load and
/// warm-up), so only a batch that is surely stuck counts.
pub const STALL_FLOOR: Duration = Duration::from_secs(5);

/// Both models batch alike by default: the costs are in each model's own
/// unit (points, vertices) and both buckets top out well below 8192.
/// Two sessions of one intra-op thread each, not one of two: at these
/// sizes a second ORT thread barely pays, while a second session runs a
/// frame's other size bucket (or another frame's batch) at the same time.
/// Measured on the 2-core machine, reference frame, one run after the other
/// (README "Performance"): p50 at one frame in flight 41.7 -> 32.0 ms,
/// 8 in flight 43.0 -> 50.7 frames/s.
impl Default for BatchConfig {
    fn default() -> Self {
        BatchConfig {
            max_batch_cost: 8192,
            max_queue_delay: Duration::from_millis(2),
            queue_capacity: 1024,
            workers: 2,
            intra_threads: 1,
            batch_timeout: None,
        }
    }
}

/// What a frame whose learned path cannot finish by its deadline gets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OverloadPolicy {
    /// RESOURCE_EXHAUSTED (reason `DEADLINE_UNREACHABLE`) with a retry hint,
    /// before any compute, unless the request sets `options.allow_degrade`.
    #[default]
    Refuse,
    /// Every request may be degraded: the instances the time left cannot
    /// carry through the models are served by `nearest` (the response names
    /// them and why); refused only when even that cannot finish in time.
    Degrade,
}

#[derive(Clone, Debug)]
pub struct CoreConfig {
    pub models_dir: PathBuf,
    /// libonnxruntime.so to load; None = $ORT_DYLIB_PATH, else the repository's .ort/.
    pub ort_lib: Option<PathBuf>,
    pub limits: Limits,
    pub ifst: BatchConfig,
    pub mdcnet: BatchConfig,
    /// Intensity written on virtual points (KITTI intensities are in [0, 1]).
    pub virtual_intensity: f32,
    /// Instances with fewer IFST-kept points than this use the fallback method.
    pub min_kept_points: usize,
    /// Learned-path instances whose confidence (`frame::Confidence`) is
    /// below this are answered empty and flagged abstained; a request's
    /// `options.min_confidence` overrides it; 0 = never abstain.
    pub min_confidence: f32,
    /// Virtual points within this many pixels of their mask's edge are not
    /// returned (`options.edge_trim_px` overrides it; 0 = keep them all).
    pub edge_trim_px: u32,
    /// A point IFST kept for one instance that lies this close (metres, 3D)
    /// to a point kept by an instance that kept more is left to that one
    /// (`pipeline::claims`: an occluder's returns in a far instance's
    /// frustum); 0 = off.
    pub claim_radius_m: f32,
    /// IFST points and MDCNet vertices per instance at most.
    pub caps: Caps,
    /// Density by the time a frame has (`infer::density`): each frame's
    /// MDCNet lattice is served at the largest size class up to
    /// `caps.mdc_vertices` whose forecast finishes within this long of the
    /// frame's arrival (or by its deadline, if sooner), and at the trained
    /// cap (`Caps::DEFAULT`) when no larger one fits. `None`: always at
    /// `caps.mdc_vertices`.
    pub density_budget: Option<Duration>,
    /// How long in-flight frames may take to finish after SIGTERM.
    pub drain_timeout: Duration,
    pub overload_policy: OverloadPolicy,
    /// Kept free before every deadline for what follows the core's last
    /// stage (encode, the wire, the client reading the answer): admission,
    /// degradation and the models' latest starts plan to finish this much
    /// earlier. The stops (DEADLINE_EXCEEDED) still use the deadline itself.
    /// 10 ms by default: at twice saturation under `degrade` it raised the
    /// share answered on time at the client from 89.6-90.4 % to 92.5-93.7 %
    /// (README "Under load").
    pub answer_margin: Duration,
    /// Threads of the CPU-stage pool (frustum, split, mesh, fill, unproject); 0 = one per core.
    pub cpu_threads: usize,
}

/// The density `wysiwyd serve` (and the bench's in-process server) offers
/// where its flags do not say: MDCNet lattices up to the contract's largest
/// size class, each frame's fitted to the paper's 58 ms (`density_budget`),
/// so an idle machine serves several times the trained density and a busy
/// one falls back to the trained cap at the trained cap's throughput (README,
/// *Density by default*). `CoreConfig::default()` keeps the trained caps and
/// no budget: what it answers does not depend on the machine's speed, which
/// the offline tools (eval, densify, export-samples) and the tests need.
pub const SERVICE_MDC_MAX_VERTICES: usize = MDC_MAX_VERTICES;
/// See [`SERVICE_MDC_MAX_VERTICES`].
pub const SERVICE_DENSITY_BUDGET: Duration = Duration::from_millis(58);

/// The widest `edge_trim_px` a server or request may ask for (the erosion
/// costs the mask's area times this).
pub const MAX_EDGE_TRIM_PX: u32 = 16;

impl Default for CoreConfig {
    fn default() -> Self {
        CoreConfig {
            models_dir: default_models_dir(),
            ort_lib: None,
            limits: Limits::default(),
            ifst: BatchConfig::default(),
            mdcnet: BatchConfig::default(),
            virtual_intensity: 0.0,
            min_kept_points: 3,
            min_confidence: 0.5,
            edge_trim_px: 1,
            claim_radius_m: 0.3,
            caps: Caps::DEFAULT,
            density_budget: None,
            drain_timeout: Duration::from_secs(10),
            overload_policy: OverloadPolicy::default(),
            answer_margin: Duration::from_millis(10),
            cpu_threads: 0,
        }
    }
}

/// The bundled models shipped in the repository.
pub fn default_models_dir() -> PathBuf {
    // This crate lives in crates/wysiwyd-core; the models at the repository root.
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models"))
}

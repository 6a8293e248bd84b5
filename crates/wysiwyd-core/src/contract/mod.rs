//! The constants of model contract `wysiwyd-v1` (docs/model-contract.md).
//! Rust preprocessing, the ONNX load checks and the exported samples all
//! read these, so the model is served exactly the features it learned on.
//! `items` holds the per-instance inputs built from them.

pub mod items;

pub const CONTRACT: &str = "wysiwyd-v1";

pub const KDE_BANDWIDTH_M: f32 = 0.3;

/// The most points an IFST item may hold: the top of [`IFST_BUCKETS`]. A
/// server subsamples each frustum to its own [`Caps::ifst_points`], at most this.
pub const IFST_MAX_POINTS: usize = 2048;
/// Size classes of `P`: only items of one class share a batch, which is
/// padded to its largest item. The last is `IFST_MAX_POINTS` (no item is
/// larger, so a larger bucket would only cost warm-up time and memory). Steps
/// of at most 2x, and 1.5x above 256, because a batch pads every item to its
/// largest: on the synthetic test split (seed 3, 400 instances) this ladder
/// pads 1.08x the real points against 1.36x for `[128, 256, 512, 1024]`
/// (1.56x when batches were padded to the bucket), at 6.3 batches per frame
/// instead of 3.6; most frustums are small (the 128 class averaged 33 points).
/// The model's output does not depend on the padding, so neither the
/// training nor the goldens depend on this list.
pub const IFST_BUCKETS: [usize; 10] = [32, 64, 128, 256, 384, 512, 768, 1024, 1536, 2048];
pub const IFST_XYZ_SCALE_M: f32 = 8.0;
pub const IFST_XYZ_CLIP: f32 = 2.0;
pub const IFST_BINS: usize = 8;
pub const IFST_NEIGHBOURS: usize = 16;
pub const IFST_THRESHOLD: f32 = 0.5;

pub const MDC_MAX_LIDAR: usize = 512;
/// The most lattice vertices an MDCNet item may hold: the top of
/// [`MDC_BUCKETS`]. A server thins each lattice to its own
/// [`Caps::mdc_vertices`], at most this.
pub const MDC_MAX_VERTICES: usize = 1024;
pub const MDC_DEPTH_SCALE_M: f32 = 2.0;
pub const MDC_DEPTH_CLIP: f32 = 4.0;
pub const MDC_KNN: usize = 16;
pub const MDC_NBR: usize = 8;
pub const MDC_UP: usize = 4;
/// Size classes of `V2` (a batch is padded to its largest item); the last
/// is `MDC_MAX_VERTICES`. 192 splits the class that holds most instances: on
/// the synthetic test split the 256 class padded 1.21x its real vertices.
pub const MDC_BUCKETS: [usize; 8] = [64, 128, 192, 256, 384, 512, 768, 1024];

/// How large an instance is served: its frustum subsampled to `ifst_points`
/// for IFST, its lattice thinned to at most `mdc_vertices` for MDCNet. The
/// graphs take any size up to the contract's maxima (they were exported
/// and checked for P up to 2048 and V2 up to 1024), so this is the server's
/// choice of density against latency, not part of a model pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Caps {
    pub ifst_points: usize,
    pub mdc_vertices: usize,
}

impl Caps {
    /// The service's default, and what the shipped weights were trained at
    /// (`train/run.sh` cuts its samples with these explicitly). Served at
    /// 2048 / 512 the same weights do better on the synthetic test split
    /// (per-pixel MAE 13-16 % lower) but take 1.3-1.4x the time at one
    /// frame in flight and 0.75-0.8x the frames per second at eight on the
    /// 2-core machine, past the 58 ms budget whenever the host is slow, so
    /// the larger caps are a flag, not the default (README "Raised caps").
    pub const DEFAULT: Caps = Caps { ifst_points: 1024, mdc_vertices: 256 };
}

impl Default for Caps {
    fn default() -> Self {
        Caps::DEFAULT
    }
}

/// The leading part of `buckets` that items of at most `cap` units can
/// use: every bucket below `cap` and the first at or above it (all of them
/// when `cap` is above the last). The batchers warm and run only these.
pub fn buckets_up_to(buckets: &'static [usize], cap: usize) -> &'static [usize] {
    let end = buckets.iter().position(|&b| b >= cap).map_or(buckets.len(), |i| i + 1);
    buckets.get(..end).unwrap_or(buckets)
}

// A bucket list must end exactly at its cap: smaller leaves items unbatchable,
// larger is never used.
const _: () = assert!(IFST_BUCKETS[IFST_BUCKETS.len() - 1] == IFST_MAX_POINTS);
const _: () = assert!(MDC_BUCKETS[MDC_BUCKETS.len() - 1] == MDC_MAX_VERTICES);
// The default caps are within what the buckets hold.
const _: () = assert!(Caps::DEFAULT.ifst_points <= IFST_MAX_POINTS && Caps::DEFAULT.mdc_vertices <= MDC_MAX_VERTICES);

/// Element type of a model input or output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F32,
    I64,
}

/// One named tensor of a model's signature, with its rank.
#[derive(Clone, Copy, Debug)]
pub struct TensorSpec {
    pub name: &'static str,
    pub dtype: Dtype,
    pub rank: usize,
}

const fn f32s(name: &'static str, rank: usize) -> TensorSpec {
    TensorSpec { name, dtype: Dtype::F32, rank }
}
const fn i64s(name: &'static str, rank: usize) -> TensorSpec {
    TensorSpec { name, dtype: Dtype::I64, rank }
}

/// Which of the two models a file is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKind {
    Ifst,
    Mdcnet,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Ifst => "ifst",
            ModelKind::Mdcnet => "mdcnet",
        }
    }
    pub fn file_name(self) -> &'static str {
        match self {
            ModelKind::Ifst => "ifst.onnx",
            ModelKind::Mdcnet => "mdcnet.onnx",
        }
    }
    pub fn inputs(self) -> &'static [TensorSpec] {
        match self {
            ModelKind::Ifst => IFST_INPUTS,
            ModelKind::Mdcnet => MDC_INPUTS,
        }
    }
    pub fn outputs(self) -> &'static [TensorSpec] {
        match self {
            ModelKind::Ifst => IFST_OUTPUTS,
            ModelKind::Mdcnet => MDC_OUTPUTS,
        }
    }
}

pub const IFST_INPUTS: &[TensorSpec] =
    &[f32s("xyz", 3), f32s("uv", 3), i64s("bin", 2), i64s("nbr", 3), f32s("valid", 2), f32s("prior", 2)];
pub const IFST_OUTPUTS: &[TensorSpec] = &[f32s("fg_logit", 2)];

pub const MDC_INPUTS: &[TensorSpec] = &[
    f32s("lidar_uv", 3),
    f32s("lidar_depth", 2),
    f32s("lidar_kde", 2),
    f32s("lidar_valid", 2),
    f32s("v0_uv", 3),
    f32s("v0_valid", 2),
    i64s("v0_knn", 3),
    i64s("v0_nbr", 3),
    f32s("v0_nbr_valid", 3),
    f32s("v1_uv", 3),
    f32s("v1_valid", 2),
    i64s("v1_knn", 3),
    i64s("v1_nbr", 3),
    f32s("v1_nbr_valid", 3),
    i64s("v1_up", 3),
    f32s("v1_up_w", 3),
    f32s("v2_uv", 3),
    f32s("v2_valid", 2),
    i64s("v2_knn", 3),
    i64s("v2_nbr", 3),
    f32s("v2_nbr_valid", 3),
    i64s("v2_up", 3),
    f32s("v2_up_w", 3),
];
pub const MDC_OUTPUTS: &[TensorSpec] = &[f32s("depth0", 2), f32s("depth1", 2), f32s("depth2", 2)];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_up_to_a_cap_keep_the_first_that_holds_it() {
        assert_eq!(buckets_up_to(&MDC_BUCKETS, 512), &[64, 128, 192, 256, 384, 512]);
        assert_eq!(buckets_up_to(&MDC_BUCKETS, 300), &[64, 128, 192, 256, 384]);
        assert_eq!(buckets_up_to(&MDC_BUCKETS, 1), &[64]);
        assert_eq!(buckets_up_to(&IFST_BUCKETS, IFST_MAX_POINTS), &IFST_BUCKETS);
        assert_eq!(buckets_up_to(&IFST_BUCKETS, 1 << 20), &IFST_BUCKETS);
    }
}

//! The per-instance items the two models consume (docs/model-contract.md):
//! the pipeline's `ifst_input` and `mesh` stages build them, `infer` pads
//! them into batch tensors and reads the outputs back. Defined here, beside
//! the contract's constants, so that neither side imports the other.

use super::{IFST_NEIGHBOURS, MDC_KNN, MDC_NBR, MDC_UP};

/// One instance's IFST rows, all of length `n`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IfstItem {
    /// Real points (`<= IFST_MAX_POINTS`).
    pub n: usize,
    /// `clip((cam - per-axis median of the frustum) / IFST_XYZ_SCALE_M, ±IFST_XYZ_CLIP)`.
    pub xyz: Vec<[f32; 3]>,
    /// `((u - cx) / (w/2), (v - cy) / (h/2))` against the mask's tight box.
    pub uv: Vec<[f32; 2]>,
    /// Algorithm 1 bin (computed on the full frustum).
    pub bin: Vec<i64>,
    /// Rows of the 16 nearest rows in 3D (camera frame, metres, before the
    /// normalisation), self first, then ascending with ties to the lower row;
    /// cycled through again when the instance has fewer than 16 rows.
    pub nbr: Vec<[i64; IFST_NEIGHBOURS]>,
    /// `ln(1 + mask_pixels) / 10, w / image_w, h / image_h, median_depth / 80`.
    pub prior: [f32; 4],
    /// Frustum index of each row.
    pub sampled: Vec<u32>,
}

/// One stage's vertex rows, all of length `v[k]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshStage {
    /// `((x + 0.5 - cx) / s, (y + 0.5 - cy) / s)`: the pixel centre, as `lidar_uv`.
    pub uv: Vec<[f32; 2]>,
    /// Lidar rows of the `MDC_KNN` nearest kept points (pixel distance from
    /// the vertex's pixel centre), ascending, ties to the lower row; cycled
    /// through again when there are fewer than `MDC_KNN` lidar rows.
    pub knn: Vec<[i64; MDC_KNN]>,
    /// Same-stage rows of the lattice neighbours; the vertex itself when
    /// missing. Slot order: `RING` (stages 2 and 0, offsets scaled by 1 and 2)
    /// or `QUINCUNX` (stage 1), both listed above in lattice units.
    pub nbr: Vec<[i64; MDC_NBR]>,
    pub nbr_valid: Vec<[f32; MDC_NBR]>,
    /// Rows of stage `k - 1` averaged to initialise the vertex (empty for
    /// stage 0): itself, or its lattice parents in `DIAGONAL` / `AXIAL` order;
    /// unused slots repeat the first parent with weight 0.
    pub up: Vec<[i64; MDC_UP]>,
    pub up_w: Vec<[f32; MDC_UP]>,
    /// Row in `V2` (and in `MeshItem::pixels`) of each vertex.
    pub v2_row: Vec<u32>,
}

/// One instance's MDCNet inputs plus what is needed to read its outputs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshItem {
    /// Lidar rows (`<= MDC_MAX_LIDAR`).
    pub t: usize,
    /// Vertices per stage.
    pub v: [usize; 3],
    /// `((u - cx) / s, (v - cy) / s)`, `s = max(w, h) / 2` of the mask's tight box.
    pub lidar_uv: Vec<[f32; 2]>,
    /// `clip((z - z_ref) / MDC_DEPTH_SCALE_M, ±MDC_DEPTH_CLIP)`.
    pub lidar_depth: Vec<f32>,
    /// KDE divided by the maximum over these rows, in `(0, 1]`.
    pub lidar_kde: Vec<f32>,
    pub stages: [MeshStage; 3],
    /// Median kept depth, metres.
    pub z_ref: f32,
    /// Grid stride `g`, pixels.
    pub stride: u32,
    /// `V2` as image pixels `(x, y)`, in row order.
    pub pixels: Vec<(u32, u32)>,
    /// Kept-point index of each lidar row.
    pub lidar_rows: Vec<u32>,
}

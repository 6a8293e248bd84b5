//! A gain table fitted on measured instances: the learned path's saving
//! over `nearest` per MDCNet vertex, by frustum depth and by a second
//! column: the vertex bucket (what `admission::expected_gain` is given,
//! depth and vertices), or the frustum's off-median share (what IFST is
//! there to clean up: `InstanceSize::off_share`, which
//! `admission::expected_gain_of` weighs).
//!
//! Fit it on the train or val split only: the test seeds the curve reports
//! must not have shaped the rule they score.

use super::CurveInstance;
use serde::Serialize;

/// Depth bin upper edges, metres (the last is open).
pub const DEPTH_EDGES: [f32; 6] = [10.0, 20.0, 30.0, 40.0, 50.0, f32::INFINITY];
/// Vertex bin upper edges (the last is the cap). Fixed here rather than taken
/// from the batcher's size classes: the fit needs a few well-filled bins.
pub const VERTEX_EDGES: [usize; 3] = [64, 128, wysiwyd_core::contract::MDC_MAX_VERTICES];
/// Off-median share bin upper edges (the last is open).
pub const OFF_EDGES: [f32; 4] = [0.05, 0.15, 0.35, f32::INFINITY];
/// A cell with fewer instances takes its depth row's pooled value.
pub const MIN_CELL_INSTANCES: usize = 8;

/// The table's second column.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Column {
    Vertices,
    OffShare,
}

impl Column {
    fn bins(self) -> usize {
        match self {
            Column::Vertices => VERTEX_EDGES.len(),
            Column::OffShare => OFF_EDGES.len(),
        }
    }

    fn bin(self, c: &CurveInstance) -> usize {
        match self {
            Column::Vertices => {
                VERTEX_EDGES.iter().position(|&e| c.mdc_vertices <= e).unwrap_or(VERTEX_EDGES.len() - 1)
            }
            Column::OffShare => OFF_EDGES.iter().position(|&e| c.off_share <= e).unwrap_or(OFF_EDGES.len() - 1),
        }
    }

    fn header(self) -> &'static str {
        match self {
            Column::Vertices => "vertices <=64, <=128, <=256",
            Column::OffShare => "off-median share <=0.05, <=0.15, <=0.35, more",
        }
    }
}

/// Saving per vertex, metres: `per_vertex[depth bin][column bin]`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GainTable {
    pub by: Column,
    pub per_vertex: Vec<Vec<f32>>,
    /// Instances behind each cell.
    pub instances: Vec<Vec<usize>>,
}

fn depth_bin(depth_m: f32) -> usize {
    DEPTH_EDGES.iter().position(|&e| depth_m < e).unwrap_or(DEPTH_EDGES.len() - 1)
}

impl GainTable {
    /// Pooled saving per vertex in each cell: the sum of the instances'
    /// savings over the sum of their vertices (so big instances weigh as
    /// much as they count in the MAE).
    pub fn fit(instances: &[CurveInstance], by: Column) -> GainTable {
        let (nd, nv) = (DEPTH_EDGES.len(), by.bins());
        let mut gain = vec![vec![0.0f64; nv]; nd];
        let mut verts = vec![vec![0usize; nv]; nd];
        let mut count = vec![vec![0usize; nv]; nd];
        for c in instances {
            let (d, v) = (depth_bin(c.depth_m), by.bin(c));
            if let (Some(g), Some(n), Some(k)) = (
                gain.get_mut(d).and_then(|r| r.get_mut(v)),
                verts.get_mut(d).and_then(|r| r.get_mut(v)),
                count.get_mut(d).and_then(|r| r.get_mut(v)),
            ) {
                *g += c.gain();
                *n += c.mdc_vertices;
                *k += 1;
            }
        }
        let per_vertex = gain
            .iter()
            .zip(&verts)
            .zip(&count)
            .map(|((g, n), k)| {
                let row = g.iter().sum::<f64>() / n.iter().sum::<usize>().max(1) as f64;
                g.iter()
                    .zip(n)
                    .zip(k)
                    .map(|((g, n), k)| (if *k >= MIN_CELL_INSTANCES { *g / (*n).max(1) as f64 } else { row }) as f32)
                    .collect()
            })
            .collect();
        GainTable { by, per_vertex, instances: count }
    }

    /// Expected saving of an instance, summed metres.
    pub fn gain(&self, c: &CurveInstance) -> f32 {
        let per = self.per_vertex.get(depth_bin(c.depth_m)).and_then(|r| r.get(self.by.bin(c)));
        per.copied().unwrap_or(0.0) * c.mdc_vertices as f32
    }

    /// The table as Rust source, for `admission.rs`.
    pub fn as_rust(&self) -> String {
        let rows: Vec<String> = self
            .per_vertex
            .iter()
            .map(|r| format!("[{}]", r.iter().map(|g| format!("{g:.3}")).collect::<Vec<_>>().join(", ")))
            .collect();
        format!("[{}]", rows.join(", "))
    }

    /// A printable table, one row per depth bin.
    pub fn text(&self) -> String {
        let mut s = format!("depth bin | per-vertex gain m (instances) by {}\n", self.by.header());
        let mut lo = 0.0f32;
        for ((hi, g), n) in DEPTH_EDGES.iter().zip(&self.per_vertex).zip(&self.instances) {
            let cells: Vec<String> = g.iter().zip(n).map(|(g, n)| format!("{g:.3} ({n})")).collect();
            s.push_str(&format!("{lo:>4.0}-{hi:<4.0} m | {}\n", cells.join(", ")));
            lo = *hi;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::degrade::Errors;

    fn inst(depth_m: f32, vertices: usize, saving: f64) -> CurveInstance {
        CurveInstance {
            frame: "f".into(),
            instance: 0,
            class: "Car".into(),
            depth_m,
            ifst_points: 100,
            mdc_vertices: vertices,
            off_share: 0.0,
            cost_ms: 1.0,
            learned: Errors { sum_abs: 1.0, count: vertices as u64 },
            nearest: Errors { sum_abs: 1.0 + saving, count: vertices as u64 },
        }
    }

    #[test]
    fn fits_pooled_per_vertex_savings_and_falls_back_to_the_row() {
        let mut v: Vec<CurveInstance> = (0..MIN_CELL_INSTANCES).map(|_| inst(5.0, 200, 20.0)).collect();
        v.extend((0..MIN_CELL_INSTANCES).map(|_| inst(5.0, 50, 25.0)));
        // Two instances only in the 20-30 m, <= 64 cell: the row's value.
        v.extend([inst(25.0, 40, 8.0), inst(25.0, 60, 2.0)]);
        let t = GainTable::fit(&v, Column::Vertices);
        assert!((t.per_vertex[0][2] - 0.1).abs() < 1e-6, "{:?}", t.per_vertex);
        assert!((t.per_vertex[0][0] - 0.5).abs() < 1e-6);
        // The 0-10 m, <= 128 cell is empty: the row's pooled value, 360 / 2000.
        assert!((t.per_vertex[0][1] - 0.18).abs() < 1e-6);
        assert!((t.per_vertex[2][0] - 0.1).abs() < 1e-6);
        assert_eq!(t.instances[0][2], MIN_CELL_INSTANCES);
        assert!((t.gain(&inst(5.0, 100, 0.0)) - 18.0).abs() < 1e-4);
        assert!((t.gain(&inst(7.0, 256, 0.0)) - 25.6).abs() < 1e-4);
        // An empty row gains nothing.
        assert_eq!(t.gain(&inst(80.0, 100, 0.0)), 0.0);
        assert!(t.as_rust().starts_with("[[0.500, 0.180, 0.100]"), "{}", t.as_rust());
        assert_eq!(t.text().lines().count(), 1 + DEPTH_EDGES.len());
        // By off-median share: clean frusta gain little, cluttered ones a lot.
        let mut v: Vec<CurveInstance> = Vec::new();
        for _ in 0..MIN_CELL_INSTANCES {
            v.push(CurveInstance { off_share: 0.01, ..inst(30.0, 100, 5.0) });
            v.push(CurveInstance { off_share: 0.5, ..inst(30.0, 100, 80.0) });
        }
        let t = GainTable::fit(&v, Column::OffShare);
        assert_eq!(t.per_vertex[3].len(), OFF_EDGES.len());
        assert!((t.per_vertex[3][0] - 0.05).abs() < 1e-6 && (t.per_vertex[3][3] - 0.8).abs() < 1e-6);
        assert!((t.gain(&CurveInstance { off_share: 0.4, ..inst(35.0, 50, 0.0) }) - 40.0).abs() < 1e-4);
    }
}

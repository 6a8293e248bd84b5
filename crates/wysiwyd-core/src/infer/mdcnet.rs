//! MDCNet behind the batcher: per-instance [`MeshItem`]s of one `V2` bucket,
//! each stage's vertices and the lidar rows padded to the largest in the
//! batch, depth per vertex of every stage back.

use super::batcher::BatchModel;
use super::pad;
use super::session::{ModelSession, TensorData};
use crate::contract::items::{MeshItem, MeshStage};
use crate::contract::{ModelKind, MDC_KNN, MDC_NBR, MDC_UP};
use crate::error::{Error, Result};
use std::path::Path;
use std::sync::Arc;

/// One MDCNet session, owned by one batcher worker.
#[derive(Debug)]
pub struct MdcnetModel {
    session: ModelSession,
}

/// Normalised depth per vertex of each stage (`z = z_ref + MDC_DEPTH_SCALE_M * d`);
/// `depth2` gives the virtual points, the coarser two are for inspection.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MdcnetOutput {
    pub depth0: Vec<f32>,
    pub depth1: Vec<f32>,
    pub depth2: Vec<f32>,
}

/// Input names per stage: uv, valid, knn, nbr, nbr_valid, up, up_w.
const STAGE_INPUTS: [[&str; 7]; 3] = [
    ["v0_uv", "v0_valid", "v0_knn", "v0_nbr", "v0_nbr_valid", "", ""],
    ["v1_uv", "v1_valid", "v1_knn", "v1_nbr", "v1_nbr_valid", "v1_up", "v1_up_w"],
    ["v2_uv", "v2_valid", "v2_knn", "v2_nbr", "v2_nbr_valid", "v2_up", "v2_up_w"],
];
const OUTPUTS: [&str; 3] = ["depth0", "depth1", "depth2"];

impl MdcnetModel {
    pub fn load(path: &Path, intra_threads: usize) -> Result<MdcnetModel> {
        Ok(MdcnetModel { session: ModelSession::load(path, ModelKind::Mdcnet, intra_threads)? })
    }

    /// Wraps a session already loaded (and contract-checked) as this model.
    pub fn from_session(session: ModelSession) -> Result<MdcnetModel> {
        if session.kind() != ModelKind::Mdcnet {
            return Err(crate::error::Error::internal(format!(
                "a {} session cannot serve as {}",
                session.kind().name(),
                ModelKind::Mdcnet.name()
            )));
        }
        Ok(MdcnetModel { session })
    }

    pub fn session_mut(&mut self) -> &mut ModelSession {
        &mut self.session
    }

    pub fn session(&self) -> &ModelSession {
        &self.session
    }

    /// A synthetic instance with `v2` vertices and `t` lidar rows (for warm-up
    /// and benchmarks): `V1` and `V0` are a half and a quarter of `V2`.
    pub fn dummy_item(v2: usize, t: usize) -> MeshItem {
        let t = t.max(1);
        let v = [(v2 / 4).max(1), (v2 / 2).max(1), v2.max(1)];
        let stage = |k: usize| {
            let n = v.get(k).copied().unwrap_or(1);
            let coarse = if k > 0 { v.get(k - 1).copied().unwrap_or(1) } else { 0 };
            MeshStage {
                uv: (0..n).map(|i| [(i % 31) as f32 / 15.5 - 1.0, (i / 31) as f32 / 16.0 - 1.0]).collect(),
                knn: (0..n).map(|i| std::array::from_fn(|j| ((i + j) % t) as i64)).collect(),
                nbr: (0..n).map(|i| std::array::from_fn(|j| ((i + j) % n) as i64)).collect(),
                nbr_valid: (0..n).map(|_| [1.0; MDC_NBR]).collect(),
                up: if k > 0 {
                    (0..n).map(|i| std::array::from_fn(|j| ((i / 2 + j) % coarse) as i64)).collect()
                } else {
                    vec![]
                },
                up_w: if k > 0 { (0..n).map(|_| [0.25; MDC_UP]).collect() } else { vec![] },
                v2_row: (0..n as u32).collect(),
            }
        };
        MeshItem {
            t,
            v,
            lidar_uv: (0..t).map(|i| [(i % 23) as f32 / 11.5 - 1.0, (i % 19) as f32 / 9.5 - 1.0]).collect(),
            lidar_depth: (0..t).map(|i| (i % 9) as f32 * 0.1 - 0.4).collect(),
            lidar_kde: (0..t).map(|i| 0.2 + (i % 5) as f32 * 0.2).collect(),
            stages: [stage(0), stage(1), stage(2)],
            z_ref: 10.0,
            stride: 1,
            pixels: (0..v[2] as u32).map(|i| (i % 32, i / 32)).collect(),
            lidar_rows: (0..t as u32).collect(),
        }
    }
}

/// Real lidar rows of an item (`t`, unless a row list is shorter).
fn lidar_rows(item: &MeshItem) -> usize {
    item.t.min(item.lidar_uv.len()).min(item.lidar_depth.len()).min(item.lidar_kde.len())
}

/// Real vertex rows of stage `k`.
fn stage_rows(item: &MeshItem, k: usize) -> usize {
    let Some(s) = item.stages.get(k) else { return 0 };
    let n = item.v.get(k).copied().unwrap_or(0);
    let n = n.min(s.uv.len()).min(s.knn.len()).min(s.nbr.len()).min(s.nbr_valid.len());
    if k > 0 {
        n.min(s.up.len()).min(s.up_w.len())
    } else {
        n
    }
}

impl BatchModel for MdcnetModel {
    type Item = Arc<MeshItem>;
    type Output = MdcnetOutput;

    fn cost(item: &Arc<MeshItem>) -> usize {
        item.v[2]
    }

    fn run(&mut self, items: &[Arc<MeshItem>], bucket: usize) -> Result<Vec<MdcnetOutput>> {
        let t_lens: Vec<usize> = items.iter().map(|it| lidar_rows(it)).collect();
        let t = t_lens.iter().copied().max().unwrap_or(0).max(1);
        let v_lens: [Vec<usize>; 3] = std::array::from_fn(|k| {
            items.iter().map(|it| stage_rows(it, k).min(if k == 2 { bucket } else { usize::MAX })).collect()
        });
        // Every stage (V2 too) is padded to the batch's largest: the bucket
        // only decides which items share a batch.
        let widths: [usize; 3] =
            std::array::from_fn(|k| v_lens.get(k).and_then(|l| l.iter().copied().max()).unwrap_or(0).max(1));

        let lidar_uv: Vec<&[[f32; 2]]> = items.iter().map(|it| it.lidar_uv.as_slice()).collect();
        let lidar_depth: Vec<&[f32]> = items.iter().map(|it| it.lidar_depth.as_slice()).collect();
        let lidar_kde: Vec<&[f32]> = items.iter().map(|it| it.lidar_kde.as_slice()).collect();
        let mut inputs: Vec<(&str, TensorData)> = vec![
            ("lidar_uv", pad::rows3(&lidar_uv, &t_lens, t)?.into()),
            ("lidar_depth", pad::rows2(&lidar_depth, &t_lens, t)?.into()),
            ("lidar_kde", pad::rows2(&lidar_kde, &t_lens, t)?.into()),
            ("lidar_valid", pad::valid(&t_lens, t)?.into()),
        ];
        for (k, (names, (lens, &width))) in STAGE_INPUTS.iter().zip(v_lens.iter().zip(&widths)).enumerate() {
            let all: Vec<&MeshStage> = items.iter().filter_map(|it| it.stages.get(k)).collect();
            if all.len() != items.len() {
                return Err(Error::internal("mdcnet: an instance lacks a mesh stage"));
            }
            let uv: Vec<&[[f32; 2]]> = all.iter().map(|s| s.uv.as_slice()).collect();
            let knn: Vec<&[[i64; MDC_KNN]]> = all.iter().map(|s| s.knn.as_slice()).collect();
            let nbr: Vec<&[[i64; MDC_NBR]]> = all.iter().map(|s| s.nbr.as_slice()).collect();
            let nbr_valid: Vec<&[[f32; MDC_NBR]]> = all.iter().map(|s| s.nbr_valid.as_slice()).collect();
            let [uv_n, valid_n, knn_n, nbr_n, nbr_valid_n, up_n, up_w_n] = *names;
            inputs.push((uv_n, pad::rows3(&uv, lens, width)?.into()));
            inputs.push((valid_n, pad::valid(lens, width)?.into()));
            inputs.push((knn_n, pad::index3(&knn, lens, &t_lens, width)?.into()));
            inputs.push((nbr_n, pad::index3(&nbr, lens, lens, width)?.into()));
            inputs.push((nbr_valid_n, pad::rows3(&nbr_valid, lens, width)?.into()));
            if let Some(coarse) = k.checked_sub(1).and_then(|c| v_lens.get(c)) {
                let up: Vec<&[[i64; MDC_UP]]> = all.iter().map(|s| s.up.as_slice()).collect();
                let up_w: Vec<&[[f32; MDC_UP]]> = all.iter().map(|s| s.up_w.as_slice()).collect();
                inputs.push((up_n, pad::index3(&up, lens, coarse, width)?.into()));
                inputs.push((up_w_n, pad::rows3(&up_w, lens, width)?.into()));
            }
        }

        let outputs = self.session.run(inputs)?;
        let mut per_stage: Vec<Vec<Vec<f32>>> = Vec::with_capacity(3);
        for (name, lens) in OUTPUTS.iter().zip(&v_lens) {
            let out = outputs.get(name).ok_or_else(|| Error::internal(format!("mdcnet: no output `{name}`")))?;
            per_stage.push(pad::split2(name, out, lens)?);
        }
        let mut stages = per_stage.into_iter();
        let (Some(d0), Some(d1), Some(d2)) = (stages.next(), stages.next(), stages.next()) else {
            return Err(Error::internal("mdcnet: missing stage outputs"));
        };
        Ok(d0
            .into_iter()
            .zip(d1)
            .zip(d2)
            .map(|((depth0, depth1), depth2)| MdcnetOutput { depth0, depth1, depth2 })
            .collect())
    }
}

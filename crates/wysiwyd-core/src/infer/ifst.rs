//! IFST behind the batcher: per-instance [`IfstItem`]s of one bucket padded
//! to the batch's largest, one foreground logit per real point back.

use super::batcher::BatchModel;
use super::pad;
use super::session::{ModelSession, TensorData};
use crate::contract::items::IfstItem;
use crate::contract::{ModelKind, IFST_BINS, IFST_NEIGHBOURS};
use crate::error::Result;
use std::path::Path;
use std::sync::Arc;

/// One IFST session, owned by one batcher worker.
#[derive(Debug)]
pub struct IfstModel {
    session: ModelSession,
}

impl IfstModel {
    pub fn load(path: &Path, intra_threads: usize) -> Result<IfstModel> {
        Ok(IfstModel { session: ModelSession::load(path, ModelKind::Ifst, intra_threads)? })
    }

    /// Wraps a session already loaded (and contract-checked) as this model.
    pub fn from_session(session: ModelSession) -> Result<IfstModel> {
        if session.kind() != ModelKind::Ifst {
            return Err(crate::error::Error::internal(format!(
                "a {} session cannot serve as {}",
                session.kind().name(),
                ModelKind::Ifst.name()
            )));
        }
        Ok(IfstModel { session })
    }

    pub fn session_mut(&mut self) -> &mut ModelSession {
        &mut self.session
    }

    pub fn session(&self) -> &ModelSession {
        &self.session
    }

    /// A synthetic instance of `n` points (for warm-up and benchmarks): a
    /// small ring, each point its own first neighbour.
    pub fn dummy_item(n: usize) -> IfstItem {
        let xyz = (0..n).map(|i| [(i % 17) as f32 * 0.01, (i % 5) as f32 * 0.02, (i % 11) as f32 * 0.03]).collect();
        let uv = (0..n).map(|i| [((i % 13) as f32 / 6.5) - 1.0, ((i % 7) as f32 / 3.5) - 1.0]).collect();
        let bin = (0..n).map(|i| (i % 8) as i64).collect();
        let nbr = (0..n).map(|i| std::array::from_fn(|k| ((i + k) % n.max(1)) as i64)).collect();
        IfstItem { n, xyz, uv, bin, nbr, prior: [0.5, 0.1, 0.2, 0.25], sampled: (0..n as u32).collect() }
    }
}

/// Real rows of an item: `n`, unless a row list is shorter (never trusted blindly).
fn rows(item: &IfstItem, p: usize) -> usize {
    item.n.min(item.xyz.len()).min(item.uv.len()).min(item.bin.len()).min(item.nbr.len()).min(p)
}

impl BatchModel for IfstModel {
    type Item = Arc<IfstItem>;
    /// `fg_logit` of each real point, in row order.
    type Output = Vec<f32>;

    fn cost(item: &Arc<IfstItem>) -> usize {
        item.n
    }

    fn run(&mut self, items: &[Arc<IfstItem>], bucket: usize) -> Result<Vec<Vec<f32>>> {
        // Padded to the batch's largest item, not to the bucket's top: the
        // bucket only decides which items share a batch. A real point's logit
        // does not depend on the padding (keys come from the real rows,
        // padded rows are masked), so this only saves the padded rows' work.
        let lens: Vec<usize> = items.iter().map(|it| rows(it, bucket)).collect();
        let p = lens.iter().copied().max().unwrap_or(0).max(1);
        let xyz: Vec<&[[f32; 3]]> = items.iter().map(|it| it.xyz.as_slice()).collect();
        let uv: Vec<&[[f32; 2]]> = items.iter().map(|it| it.uv.as_slice()).collect();
        let bin: Vec<&[i64]> = items.iter().map(|it| it.bin.as_slice()).collect();
        let nbr: Vec<&[[i64; IFST_NEIGHBOURS]]> = items.iter().map(|it| it.nbr.as_slice()).collect();
        let prior: Vec<[f32; 4]> = items.iter().map(|it| it.prior).collect();
        let inputs: Vec<(&str, TensorData)> = vec![
            ("xyz", pad::rows3(&xyz, &lens, p)?.into()),
            ("uv", pad::rows3(&uv, &lens, p)?.into()),
            ("bin", pad::index2(&bin, &lens, IFST_BINS, p)?.into()),
            ("nbr", pad::index3(&nbr, &lens, &lens, p)?.into()),
            ("valid", pad::valid(&lens, p)?.into()),
            ("prior", pad::per_item(&prior)?.into()),
        ];
        let outputs = self.session.run(inputs)?;
        let logits =
            outputs.get("fg_logit").ok_or_else(|| crate::error::Error::internal("ifst: no output `fg_logit`"))?;
        pad::split2("fg_logit", logits, &lens)
    }
}

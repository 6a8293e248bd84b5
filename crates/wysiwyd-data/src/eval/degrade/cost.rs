//! What an instance's learned path costs in model time: IFST by the
//! contract bucket of its points plus MDCNet by the bucket of its vertices,
//! at per-bucket per-instance times measured through the core's own
//! batchers on the frames' real items.
//!
//! Each bucket is timed with full batches (`batch_cap` items of that
//! bucket, at most [`TIMED_BATCH`], submitted together to the otherwise
//! idle batcher, so they run as one batch on one worker): under overload,
//! when degradation happens, the batchers run full batches, and the time
//! per instance is close to flat past a few items. A bucket no item fell in takes the
//! nearest measured bucket's time scaled by the bucket sizes.

use serde::Serialize;
use std::sync::Arc;
use wysiwyd_core::contract::items::{IfstItem, MeshItem};
use wysiwyd_core::contract::{IFST_BUCKETS, MDC_BUCKETS};
use wysiwyd_core::infer::{batch_cap, bucket_index, BatchModel, Batcher};
use wysiwyd_core::Core;

/// One model's per-instance time in one bucket.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BucketTime {
    pub model: &'static str,
    pub bucket: usize,
    /// Items per timed batch (0 where scaled from another bucket).
    pub batch_size: usize,
    /// Distinct real items the batches were filled with.
    pub distinct_items: usize,
    /// Median batch compute time over the batch size.
    pub per_instance_ms: f64,
    pub runs: usize,
}

/// Per-bucket per-instance times of both models, ms.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CostTable {
    pub ifst: Vec<(usize, f64)>,
    pub mdcnet: Vec<(usize, f64)>,
}

/// Largest batch timed: a 128-item MDCNet batch on a loaded machine can
/// outlast the batcher's stall watchdog, and per-instance times hardly
/// change past 16 (`wysiwyd-bench --batch-sizes`).
pub const TIMED_BATCH: usize = 16;

fn lookup(table: &[(usize, f64)], size: usize) -> f64 {
    table.iter().find(|(b, _)| size <= *b).or(table.last()).map_or(0.0, |(_, ms)| *ms)
}

impl CostTable {
    /// The learned path's model time of an instance of these sizes (as
    /// `FrameWork::sizes` gives them), ms.
    pub fn ms(&self, ifst_points: usize, mdc_vertices: usize) -> f64 {
        lookup(&self.ifst, ifst_points) + lookup(&self.mdcnet, mdc_vertices)
    }

    pub fn from_times(times: &[BucketTime]) -> CostTable {
        let of = |model: &str| -> Vec<(usize, f64)> {
            times.iter().filter(|t| t.model == model).map(|t| (t.bucket, t.per_instance_ms)).collect()
        };
        CostTable { ifst: of("ifst"), mdcnet: of("mdcnet") }
    }
}

/// Fills the buckets nothing was measured in from the nearest measured one,
/// scaled by the bucket sizes (model time is close to linear in the padded size).
fn complete(model: &'static str, buckets: &[usize], measured: Vec<BucketTime>) -> Vec<BucketTime> {
    buckets
        .iter()
        .map(|&b| {
            if let Some(t) = measured.iter().find(|t| t.bucket == b) {
                return t.clone();
            }
            let near = measured.iter().min_by_key(|t| t.bucket.abs_diff(b));
            BucketTime {
                model,
                bucket: b,
                batch_size: 0,
                distinct_items: 0,
                per_instance_ms: near.map_or(0.0, |t| t.per_instance_ms * b as f64 / t.bucket.max(1) as f64),
                runs: 0,
            }
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

async fn time_buckets<M: BatchModel>(
    batcher: &Batcher<M>,
    max_batch_cost: usize,
    items: &[M::Item],
    repeats: usize,
) -> anyhow::Result<Vec<BucketTime>>
where
    M::Item: Clone,
{
    let buckets = batcher.buckets().to_vec();
    let mut out = Vec::new();
    for (k, &bucket) in buckets.iter().enumerate() {
        let group: Vec<&M::Item> = items.iter().filter(|it| bucket_index(&buckets, M::cost(it)) == Some(k)).collect();
        if group.is_empty() {
            continue;
        }
        let n = batch_cap(max_batch_cost, bucket).min(TIMED_BATCH);
        let batch: Vec<M::Item> = group.iter().cycle().take(n).map(|it| (*it).clone()).collect();
        // The first batch of a shape plans its memory: not timed.
        batcher.submit_group(batch.clone(), None).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut per = Vec::new();
        for _ in 0..repeats.max(1) {
            let done = batcher.submit_group(batch.clone(), None).await.map_err(|e| anyhow::anyhow!("{e}"))?;
            let items = done.len().max(1) as f64;
            // Each item's share of its batch, summed: one batch's time when they shared one.
            let total: f64 = done.iter().map(|d| d.compute.as_secs_f64() / d.batch_size.max(1) as f64).sum();
            per.push(total * 1000.0 / items);
        }
        out.push(BucketTime {
            model: batcher.name(),
            bucket,
            batch_size: n,
            distinct_items: group.len().min(n),
            per_instance_ms: median(per),
            runs: repeats.max(1),
        });
    }
    Ok(out)
}

/// Times every bucket of both models through `core`'s batchers.
pub async fn measure(
    core: &Core,
    ifst: &[Arc<IfstItem>],
    mdcnet: &[Arc<MeshItem>],
    repeats: usize,
) -> anyhow::Result<Vec<BucketTime>> {
    let cfg = core.config();
    let i = time_buckets(core.ifst_batcher(), cfg.ifst.max_batch_cost, ifst, repeats).await?;
    let m = time_buckets(core.mdcnet_batcher(), cfg.mdcnet.max_batch_cost, mdcnet, repeats).await?;
    let mut out = complete("ifst", &IFST_BUCKETS, i);
    out.extend(complete("mdcnet", &MDC_BUCKETS, m));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(model: &'static str, bucket: usize, ms: f64) -> BucketTime {
        BucketTime { model, bucket, batch_size: 8, distinct_items: 8, per_instance_ms: ms, runs: 3 }
    }

    #[test]
    fn buckets_cost_by_size_and_missing_ones_are_scaled() {
        // Any ascending size classes (`measure` uses the contract's).
        let times = complete("ifst", &[128, 256, 512, 1024], vec![t("ifst", 256, 0.4), t("ifst", 1024, 2.0)]);
        let ms: Vec<f64> = times.iter().map(|t| t.per_instance_ms).collect();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(ms.iter().zip([0.2, 0.4, 0.8, 2.0]).all(|(a, b)| close(*a, b)), "{ms:?}");
        assert_eq!((times[0].batch_size, times[1].batch_size), (0, 8));
        let mut all = times;
        all.extend(complete("mdcnet", &[64, 128, 256], vec![t("mdcnet", 256, 1.0)]));
        let table = CostTable::from_times(&all);
        assert!(close(table.ms(100, 60), 0.2 + 0.25));
        assert!(close(table.ms(300, 256), 0.8 + 1.0));
        assert!(close(table.ms(1024, 129), 2.0 + 1.0));
        // Past the largest bucket: the largest (sizes() caps at it anyway).
        assert!(close(table.ms(5000, 999), 3.0));
    }
}

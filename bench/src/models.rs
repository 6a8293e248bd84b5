//! The models without the service: the same frames' IFST and MDCNet items
//! (built once, up front, by the service's own preprocessing via
//! `crate::capture`) timed through the same batchers and sessions the
//! service uses, so "service overhead" compares like with like. And one
//! batch of each model at fixed batch sizes, on real instances (the model
//! card's per-batch-size table).

use crate::capture::StageInputs;
use serde::Serialize;
use std::sync::Arc;
use std::time::{Duration, Instant};
use wysiwyd::client::percentile;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::infer::{bucket_index, BatchModel, ContractModel, Done, IfstModel, MdcnetModel};
use wysiwyd_core::Core;

/// Medians over every (pass, frame) of the model-only mode, ms per frame.
#[derive(Clone, Debug, Serialize)]
pub struct ModelOnly {
    pub frames: usize,
    pub passes: usize,
    pub instances_per_frame: f64,
    /// IFST stage wall time of a frame (its instances submitted at once, as the core does).
    pub ifst_wall_p50_ms: f64,
    /// Run time of the IFST batches that carried the frame (each batch counted once).
    pub ifst_compute_p50_ms: f64,
    pub mdcnet_wall_p50_ms: f64,
    pub mdcnet_compute_p50_ms: f64,
    /// IFST + MDCNet wall per frame.
    pub model_wall_p50_ms: f64,
    /// IFST + MDCNet batch run time per frame: the pure model compute.
    pub model_compute_p50_ms: f64,
    pub ifst_mean_batch: f64,
    pub mdcnet_mean_batch: f64,
}

/// Each model's part of one frame: wall time, compute time (every batch
/// once: an item's share is its batch's time over the batch size), batches.
fn stage<T>(wall: Duration, done: &[Done<T>]) -> (f64, f64, f64) {
    let compute: f64 = done.iter().map(|d| d.compute.as_secs_f64() / d.batch_size.max(1) as f64).sum();
    let batches: f64 = done.iter().map(|d| 1.0 / d.batch_size.max(1) as f64).sum();
    (wall.as_secs_f64() * 1000.0, compute * 1000.0, batches)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    percentile(&v, 0.5).unwrap_or(f64::NAN)
}

/// Runs every frame's IFST items, then its MDCNet items, through the core's
/// batchers, `passes` times, one frame at a time (the service at
/// concurrency 1 without its CPU stages).
pub async fn model_only(core: &Core, inputs: &[StageInputs], passes: usize) -> anyhow::Result<ModelOnly> {
    let (mut iw, mut ic, mut mw, mut mc, mut tw, mut tc) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    let (mut ifst_items, mut ifst_batches, mut mdc_items, mut mdc_batches) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..passes.max(1) {
        for frame in inputs {
            let t = Instant::now();
            let ifst = core.ifst_batcher().submit_group(frame.ifst.clone(), None).await?;
            let (w1, c1, b1) = stage(t.elapsed(), &ifst);
            let t = Instant::now();
            let mdc = core.mdcnet_batcher().submit_group(frame.mdcnet.clone(), None).await?;
            let (w2, c2, b2) = stage(t.elapsed(), &mdc);
            (ifst_items, ifst_batches, mdc_items, mdc_batches) =
                (ifst_items + ifst.len() as f64, ifst_batches + b1, mdc_items + mdc.len() as f64, mdc_batches + b2);
            iw.push(w1);
            ic.push(c1);
            mw.push(w2);
            mc.push(c2);
            tw.push(w1 + w2);
            tc.push(c1 + c2);
        }
    }
    let instances: usize = inputs.iter().map(|f| f.ifst.len()).sum();
    Ok(ModelOnly {
        frames: inputs.len(),
        passes: passes.max(1),
        instances_per_frame: instances as f64 / inputs.len().max(1) as f64,
        ifst_wall_p50_ms: median(iw),
        ifst_compute_p50_ms: median(ic),
        mdcnet_wall_p50_ms: median(mw),
        mdcnet_compute_p50_ms: median(mc),
        model_wall_p50_ms: median(tw),
        model_compute_p50_ms: median(tc),
        ifst_mean_batch: ifst_items / f64::max(ifst_batches, 1e-9),
        mdcnet_mean_batch: mdc_items / f64::max(mdc_batches, 1e-9),
    })
}

/// One model at one batch size.
#[derive(Clone, Debug, Serialize)]
pub struct BatchTiming {
    pub model: &'static str,
    /// The padded size every item of the batch went to.
    pub bucket: usize,
    pub batch_size: usize,
    /// Distinct real instances the batch was filled with (cycled when fewer).
    pub distinct_instances: usize,
    pub median_ms: f64,
    pub per_instance_ms: f64,
    pub runs: usize,
}

/// The items of the most common bucket (the larger on a tie), and that
/// bucket: batches must hold one bucket's items, and the most common one is
/// the service's typical batch.
pub fn bucket_group<M: BatchModel>(items: &[M::Item], buckets: &[usize]) -> Option<(usize, Vec<M::Item>)>
where
    M::Item: Clone,
{
    let bucket_of = |it: &M::Item| bucket_index(buckets, M::cost(it)).and_then(|i| buckets.get(i).copied());
    let best =
        buckets.iter().copied().max_by_key(|&b| (items.iter().filter(|it| bucket_of(it) == Some(b)).count(), b))?;
    let group: Vec<M::Item> = items.iter().filter(|it| bucket_of(it) == Some(best)).cloned().collect();
    (!group.is_empty()).then_some((best, group))
}

/// `n` items cycled from `group`.
pub fn batch_of<T: Clone>(group: &[T], n: usize) -> Vec<T> {
    group.iter().cycle().take(n).cloned().collect()
}

fn time_sizes<M: ContractModel>(
    config: &CoreConfig,
    threads: usize,
    items: &[M::Item],
    sizes: &[usize],
    repeats: usize,
) -> anyhow::Result<Vec<BatchTiming>>
where
    M::Item: Clone,
{
    let path = config.models_dir.join(M::KIND.file_name());
    let mut model = M::load(&path, threads).map_err(|e| anyhow::anyhow!("{e}"))?;
    let Some((bucket, group)) = bucket_group::<M>(items, M::BUCKETS) else { return Ok(Vec::new()) };
    let mut out = Vec::new();
    for &n in sizes {
        let batch = batch_of(&group, n.max(1));
        // The first run of a shape plans its memory; it is not timed.
        model.run(&batch, bucket).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut ms = Vec::new();
        for _ in 0..repeats.max(1) {
            let t = Instant::now();
            model.run(&batch, bucket).map_err(|e| anyhow::anyhow!("{e}"))?;
            ms.push(t.elapsed().as_secs_f64() * 1000.0);
        }
        let median_ms = median(ms);
        out.push(BatchTiming {
            model: M::KIND.name(),
            bucket,
            batch_size: batch.len(),
            distinct_instances: group.len().min(batch.len()),
            median_ms,
            per_instance_ms: median_ms / batch.len().max(1) as f64,
            runs: repeats.max(1),
        });
    }
    Ok(out)
}

/// Times one batch of each model at every size in `sizes` on the frames'
/// real items, with a fresh session of each (the service's thread count).
pub async fn batch_sizes(
    config: &CoreConfig,
    inputs: &[StageInputs],
    sizes: &[usize],
    repeats: usize,
) -> anyhow::Result<Vec<BatchTiming>> {
    let ifst: Vec<Arc<_>> = inputs.iter().flat_map(|f| f.ifst.iter().cloned()).collect();
    let mdc: Vec<Arc<_>> = inputs.iter().flat_map(|f| f.mdcnet.iter().cloned()).collect();
    let (config, sizes) = (config.clone(), sizes.to_vec());
    tokio::task::spawn_blocking(move || {
        let mut out = time_sizes::<IfstModel>(&config, config.ifst.intra_threads, &ifst, &sizes, repeats)?;
        out.extend(time_sizes::<MdcnetModel>(&config, config.mdcnet.intra_threads, &mdc, &sizes, repeats)?);
        Ok(out)
    })
    .await
    .map_err(|e| anyhow::anyhow!("the batch timing task failed: {e}"))?
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A model whose items are their own cost (shared with `profile`'s tests).
    pub struct Fake;
    impl BatchModel for Fake {
        type Item = usize;
        type Output = ();
        fn cost(item: &usize) -> usize {
            *item
        }
        fn run(&mut self, items: &[usize], _: usize) -> wysiwyd_core::error::Result<Vec<()>> {
            Ok(vec![(); items.len()])
        }
    }

    #[test]
    fn the_most_common_bucket_is_chosen_and_cycled() {
        // Buckets 10, 20, 40: costs 3 and 9 go to 10, 15 to 20, 30 and 35 and 40 to 40.
        let items = [3, 15, 30, 9, 35, 40];
        let (bucket, group) = bucket_group::<Fake>(&items, &[10, 20, 40]).unwrap();
        assert_eq!((bucket, group.clone()), (40, vec![30, 35, 40]));
        assert_eq!(batch_of(&group, 5), [30, 35, 40, 30, 35]);
        // A tie goes to the larger bucket.
        assert_eq!(bucket_group::<Fake>(&[3, 15], &[10, 20, 40]).unwrap().0, 20);
        assert!(bucket_group::<Fake>(&[], &[10]).is_none());
    }
}

//! Warm-up before readiness: ONNX Runtime plans memory and picks kernels on
//! the first run of each input shape, so the first requests of every bucket
//! would otherwise pay for it.

use super::batcher::BatchModel;
use super::ifst::IfstModel;
use super::mdcnet::MdcnetModel;
use crate::error::Result;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One warm-up batch and how long it took.
#[derive(Clone, Copy, Debug)]
pub struct WarmUpRun {
    pub bucket: usize,
    pub batch_size: usize,
    pub elapsed: Duration,
}

/// Runs, for every bucket, one batch of one item and one full batch (as
/// many items as `max_batch_cost` allows), with items from `dummy(bucket)`.
pub fn warm_up<M: BatchModel>(
    model: &mut M,
    buckets: &[usize],
    max_batch_cost: usize,
    dummy: impl Fn(usize) -> M::Item,
) -> Result<Vec<WarmUpRun>> {
    let mut runs = Vec::new();
    for &bucket in buckets {
        let full = (max_batch_cost / bucket.max(1)).max(1);
        let sizes: &[usize] = if full > 1 { &[1, full] } else { &[1] };
        for &batch_size in sizes {
            let items: Vec<M::Item> = (0..batch_size).map(|_| dummy(bucket)).collect();
            let started = Instant::now();
            model.run(&items, bucket)?;
            runs.push(WarmUpRun { bucket, batch_size, elapsed: started.elapsed() });
        }
    }
    Ok(runs)
}

/// Warms an IFST session on every bucket of `P`.
pub fn warm_up_ifst(model: &mut IfstModel, buckets: &[usize], max_batch_cost: usize) -> Result<Vec<WarmUpRun>> {
    warm_up(model, buckets, max_batch_cost, |p| Arc::new(IfstModel::dummy_item(p)))
}

/// Lidar rows of the synthetic MDCNet warm-up instances.
const WARM_UP_LIDAR: usize = 256;

/// Warms an MDCNet session on every bucket of `V2`.
pub fn warm_up_mdcnet(model: &mut MdcnetModel, buckets: &[usize], max_batch_cost: usize) -> Result<Vec<WarmUpRun>> {
    warm_up(model, buckets, max_batch_cost, |v2| Arc::new(MdcnetModel::dummy_item(v2, WARM_UP_LIDAR)))
}

//! `--profile-ops DIR`: ONNX Runtime's own per-node profiler on the frames'
//! real batches, summed by op type, with a roofline estimate.
//!
//! Each model gets a fresh profiled session (the service's thread count);
//! every frame's items are batched as the batcher does at one frame in
//! flight (smallest bucket that fits, at most `max_batch_cost` padded units
//! a batch) and run `passes` times after one untimed pass. ORT writes a
//! Chrome-trace JSON whose node events carry the op type, the kernel time
//! and the tensor shapes and sizes: FLOPs are counted from the MatMul/Gemm
//! shapes of the real runs, bytes from each node's activation, parameter
//! and output sizes.

use crate::capture::StageInputs;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;
use wysiwyd_core::config::{BatchConfig, CoreConfig};
use wysiwyd_core::infer::{
    batch_cap, bucket_index, BatchModel, ContractModel, IfstModel, MdcnetModel, ModelSession, SessionSettings,
};

/// One op type's share of a model's kernel time.
#[derive(Clone, Debug, Serialize)]
pub struct OpShare {
    pub op: String,
    /// Kernel time per frame, ms.
    pub ms_per_frame: f64,
    pub share: f64,
    /// Node executions per frame.
    pub nodes_per_frame: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ModelProfile {
    pub model: &'static str,
    pub threads: usize,
    pub batches_per_frame: usize,
    /// Sum of node kernel times per frame, ms.
    pub kernel_ms_per_frame: f64,
    /// `model_run` wall time per frame as ORT records it, ms.
    pub run_ms_per_frame: f64,
    /// MatMul/Gemm FLOPs per frame (2 x M x N x K from the run's shapes).
    pub matmul_gflop_per_frame: f64,
    /// Activations, parameters and outputs each node touched, per frame.
    pub mbytes_per_frame: f64,
    /// FLOPs over kernel time, whole graph and MatMul/Gemm nodes alone.
    pub gflops_achieved: f64,
    pub matmul_gflops_achieved: f64,
    /// FLOP per byte moved.
    pub intensity: f64,
    pub ops: Vec<OpShare>,
}

/// What the machine could do: compute from the CPU's vector width and
/// clock, memory from a timed copy.
#[derive(Clone, Debug, Serialize)]
pub struct Roofline {
    pub cores: usize,
    pub ghz: f64,
    /// FP32 FLOP per cycle per core (FMA units x lanes x 2).
    pub flop_per_cycle: f64,
    pub peak_gflops: f64,
    /// Measured single-thread copy bandwidth (read + write), GB/s.
    pub copy_gbs: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct OpProfile {
    pub passes: usize,
    pub roofline: Roofline,
    pub models: Vec<ModelProfile>,
}

/// The batches the batcher forms for one frame alone: by bucket, in bucket
/// order, at most `max(1, max_cost / bucket)` items each.
pub fn frame_batches<M: BatchModel>(items: &[M::Item], buckets: &[usize], max_cost: usize) -> Vec<(usize, Vec<M::Item>)>
where
    M::Item: Clone,
{
    let mut out = Vec::new();
    for (index, &bucket) in buckets.iter().enumerate() {
        let group: Vec<M::Item> =
            items.iter().filter(|it| bucket_index(buckets, M::cost(it)) == Some(index)).cloned().collect();
        out.extend(group.chunks(batch_cap(max_cost, bucket)).map(|c| (bucket, c.to_vec())));
    }
    out
}

fn number(v: &Value) -> f64 {
    v.as_f64().or_else(|| v.as_str().and_then(|s| s.parse().ok())).unwrap_or(0.0)
}

/// The dims of each tensor in a `*_type_shape` list (`[{"float": [1, 2]}, ...]`).
fn shapes(v: &Value) -> Vec<Vec<f64>> {
    let Some(list) = v.as_array() else { return Vec::new() };
    list.iter()
        .filter_map(|t| t.as_object()?.values().next()?.as_array().map(|d| d.iter().map(number).collect()))
        .collect()
}

fn is_matmul(op: &str) -> bool {
    matches!(op, "MatMul" | "Gemm" | "FusedMatMul" | "FusedGemm")
}

/// 2 x (output elements) x K for a MatMul or Gemm node, K from the first input.
fn matmul_flops(op: &str, args: &Value) -> f64 {
    if !is_matmul(op) {
        return 0.0;
    }
    let inputs = shapes(&args["input_type_shape"]);
    let outputs = shapes(&args["output_type_shape"]);
    let (Some(a), Some(out)) = (inputs.first(), outputs.first()) else { return 0.0 };
    let k = a.last().copied().unwrap_or(0.0);
    2.0 * out.iter().product::<f64>() * k
}

/// Sums a profile file into per-op totals (over all runs in it).
fn summarise(
    path: &Path,
    model: &'static str,
    threads: usize,
    frames: usize,
    batches: usize,
) -> anyhow::Result<ModelProfile> {
    let text = std::fs::read_to_string(path)?;
    let events: Vec<Value> = serde_json::from_str(&text)?;
    let mut by_op: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    let (mut kernel_us, mut run_us, mut flops, mut bytes) = (0.0, 0.0, 0.0, 0.0);
    for e in &events {
        let dur = number(&e["dur"]);
        match e["cat"].as_str() {
            Some("Session") if e["name"].as_str() == Some("model_run") => run_us += dur,
            Some("Node") if e["name"].as_str().is_some_and(|n| n.ends_with("_kernel_time")) => {
                let args = &e["args"];
                let op = args["op_name"].as_str().unwrap_or("?").to_string();
                let entry = by_op.entry(op.clone()).or_default();
                entry.0 += dur;
                entry.1 += 1.0;
                kernel_us += dur;
                flops += matmul_flops(&op, args);
                bytes +=
                    number(&args["activation_size"]) + number(&args["parameter_size"]) + number(&args["output_size"]);
            }
            _ => {}
        }
    }
    let per = frames.max(1) as f64;
    let matmul_us: f64 = by_op.iter().filter(|(op, _)| is_matmul(op)).map(|(_, v)| v.0).sum();
    let mut ops: Vec<OpShare> = by_op
        .into_iter()
        .map(|(op, (us, n))| OpShare {
            op,
            ms_per_frame: us / 1000.0 / per,
            share: if kernel_us > 0.0 { us / kernel_us } else { 0.0 },
            nodes_per_frame: n / per,
        })
        .collect();
    ops.sort_by(|a, b| b.ms_per_frame.total_cmp(&a.ms_per_frame));
    let gflops = |f: f64, us: f64| if us > 0.0 { f / (us * 1e3) } else { 0.0 };
    Ok(ModelProfile {
        model,
        threads,
        batches_per_frame: batches,
        kernel_ms_per_frame: kernel_us / 1000.0 / per,
        run_ms_per_frame: run_us / 1000.0 / per,
        matmul_gflop_per_frame: flops / 1e9 / per,
        mbytes_per_frame: bytes / 1e6 / per,
        gflops_achieved: gflops(flops, kernel_us),
        matmul_gflops_achieved: gflops(flops, matmul_us),
        intensity: if bytes > 0.0 { flops / bytes } else { 0.0 },
        ops,
    })
}

fn profile_model<M: ContractModel>(
    config: &CoreConfig,
    batch: &BatchConfig,
    wrap: fn(ModelSession) -> wysiwyd_core::error::Result<M>,
    session_of: fn(&mut M) -> &mut ModelSession,
    frames: &[Vec<M::Item>],
    passes: usize,
    dir: &Path,
) -> anyhow::Result<ModelProfile>
where
    M::Item: Clone,
{
    let path = config.models_dir.join(M::KIND.file_name());
    let threads = batch.intra_threads;
    let per_frame: Vec<_> = frames.iter().map(|f| frame_batches::<M>(f, M::BUCKETS, batch.max_batch_cost)).collect();
    // The untimed first pass (memory planning per shape) stays out of the profile.
    let mut plain = M::load(&path, threads).map_err(|e| anyhow::anyhow!("{e}"))?;
    for (bucket, items) in per_frame.iter().flatten() {
        plain.run(items, *bucket).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    drop(plain);
    let settings =
        SessionSettings { profile_prefix: Some(dir.join(M::KIND.name())), ..SessionSettings::threads(threads) };
    let session = ModelSession::load_with(&path, M::KIND, &settings).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut model = wrap(session).map_err(|e| anyhow::anyhow!("{e}"))?;
    for (bucket, items) in per_frame.iter().flatten() {
        model.run(items, *bucket).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    for _ in 0..passes.max(1) {
        for (bucket, items) in per_frame.iter().flatten() {
            model.run(items, *bucket).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
    }
    let file = session_of(&mut model).end_profiling().map_err(|e| anyhow::anyhow!("{e}"))?;
    // The profile also holds the warm pass above: count it as one more pass.
    let runs = frames.len() * (passes.max(1) + 1);
    let batches = per_frame.iter().map(Vec::len).sum::<usize>() / frames.len().max(1);
    summarise(Path::new(&file), M::KIND.name(), threads, runs, batches)
}

/// Single-thread copy bandwidth over a buffer far larger than the caches.
fn copy_bandwidth_gbs() -> f64 {
    const BYTES: usize = 256 << 20;
    let src = vec![1u8; BYTES];
    let mut dst = vec![0u8; BYTES];
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        dst.copy_from_slice(&src);
        best = best.min(t.elapsed().as_secs_f64());
        std::hint::black_box(&dst);
    }
    2.0 * BYTES as f64 / best / 1e9
}

fn roofline() -> Roofline {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let ghz = cpuinfo
        .lines()
        .find_map(|l| {
            l.strip_prefix("cpu MHz").and_then(|r| r.split(':').nth(1)).and_then(|v| v.trim().parse::<f64>().ok())
        })
        .map_or(0.0, |mhz| mhz / 1000.0);
    // Lanes of the widest FMA the CPU reports; two FMA units per core (as
    // on the server cores of these VMs); 2 FLOP per FMA lane.
    let lanes = if cpuinfo.contains(" avx512f") {
        16.0
    } else if cpuinfo.contains(" fma") {
        8.0
    } else {
        4.0
    };
    let flop_per_cycle = 2.0 * lanes * 2.0;
    Roofline {
        cores,
        ghz,
        flop_per_cycle,
        peak_gflops: cores as f64 * ghz * flop_per_cycle,
        copy_gbs: copy_bandwidth_gbs(),
    }
}

/// Profiles both models on the frames' items; profile files go to `dir`.
pub fn op_profile(config: &CoreConfig, inputs: &[StageInputs], passes: usize, dir: &Path) -> anyhow::Result<OpProfile> {
    std::fs::create_dir_all(dir)?;
    let ifst: Vec<_> = inputs.iter().map(|f| f.ifst.clone()).collect();
    let mdc: Vec<_> = inputs.iter().map(|f| f.mdcnet.clone()).collect();
    let models = vec![
        profile_model::<IfstModel>(
            config,
            &config.ifst,
            IfstModel::from_session,
            IfstModel::session_mut,
            &ifst,
            passes,
            dir,
        )?,
        profile_model::<MdcnetModel>(
            config,
            &config.mdcnet,
            MdcnetModel::from_session,
            MdcnetModel::session_mut,
            &mdc,
            passes,
            dir,
        )?,
    ];
    Ok(OpProfile { passes, roofline: roofline(), models })
}

/// The table the README and the model card quote.
pub fn print(p: &OpProfile) {
    let r = &p.roofline;
    println!(
        "roofline: {} cores x {:.2} GHz x {} FLOP/cycle = {:.0} GFLOP/s peak FP32; copy bandwidth {:.1} GB/s (1 thread)",
        r.cores, r.ghz, r.flop_per_cycle, r.peak_gflops, r.copy_gbs
    );
    for m in &p.models {
        let bound = (m.intensity * r.copy_gbs).min(r.peak_gflops);
        println!(
            "{} ({} threads, {} batches/frame): kernels {:.2} ms/frame (model_run {:.2}), {:.3} GFLOP matmul, {:.1} MB moved, \
             intensity {:.2} FLOP/B -> roofline {:.0} GFLOP/s; achieved {:.1} GFLOP/s overall, {:.1} in MatMul/Gemm",
            m.model,
            m.threads,
            m.batches_per_frame,
            m.kernel_ms_per_frame,
            m.run_ms_per_frame,
            m.matmul_gflop_per_frame,
            m.mbytes_per_frame,
            m.intensity,
            bound,
            m.gflops_achieved,
            m.matmul_gflops_achieved
        );
        println!("  {:<24} {:>10} {:>7} {:>8}", "op", "ms/frame", "share", "nodes");
        for o in &m.ops {
            println!("  {:<24} {:>10.3} {:>6.1}% {:>8.0}", o.op, o.ms_per_frame, o.share * 100.0, o.nodes_per_frame);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::models::tests::Fake;

    #[test]
    fn batches_follow_the_batcher_at_one_frame_in_flight() {
        // Buckets 10, 20, 40 with max cost 40: cap 4, 2, 1.
        let b = frame_batches::<Fake>(&[3, 15, 30, 9, 35, 40, 1, 2, 4], &[10, 20, 40], 40);
        let got: Vec<(usize, Vec<usize>)> = b;
        assert_eq!(
            got,
            vec![(10, vec![3, 9, 1, 2]), (10, vec![4]), (20, vec![15]), (40, vec![30]), (40, vec![35]), (40, vec![40])]
        );
        // A zero-cost item goes to the first bucket, as the batcher pads it; one above the last is left out.
        let b = frame_batches::<Fake>(&[0, 5, 41], &[10, 20, 40], 40);
        assert_eq!(b, vec![(10, vec![0, 5])]);
    }

    #[test]
    fn matmul_flops_come_from_the_shapes() {
        let args = serde_json::json!({
            "input_type_shape": [{"float": [8, 128, 32]}, {"float": [32, 64]}],
            "output_type_shape": [{"float": [8, 128, 64]}],
        });
        assert_eq!(matmul_flops("MatMul", &args), 2.0 * 8.0 * 128.0 * 64.0 * 32.0);
        assert_eq!(matmul_flops("Add", &args), 0.0);
    }

    #[test]
    fn a_profile_is_summed_by_op() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.json");
        let events = serde_json::json!([
            {"cat": "Session", "name": "model_run", "dur": 100},
            {"cat": "Node", "name": "a_kernel_time", "dur": 30, "args": {"op_name": "MatMul",
                "input_type_shape": [{"float": [2, 4]}], "output_type_shape": [{"float": [2, 3]}],
                "activation_size": "32", "parameter_size": "48", "output_size": "24"}},
            {"cat": "Node", "name": "b_kernel_time", "dur": 10, "args": {"op_name": "Add", "output_size": 8}},
            {"cat": "Node", "name": "b_fence_before", "dur": 99, "args": {"op_name": "Add"}},
        ]);
        std::fs::write(&path, events.to_string()).unwrap();
        let p = summarise(&path, "ifst", 1, 2, 3).unwrap();
        assert_eq!(p.ops[0].op, "MatMul");
        assert!((p.ops[0].share - 0.75).abs() < 1e-9);
        assert!((p.kernel_ms_per_frame - 0.02).abs() < 1e-9);
        assert!((p.run_ms_per_frame - 0.05).abs() < 1e-9);
        assert!((p.matmul_gflop_per_frame - 2.0 * 6.0 * 4.0 / 1e9 / 2.0).abs() < 1e-15);
        assert!((p.mbytes_per_frame - 112.0 / 1e6 / 2.0).abs() < 1e-12);
    }
}

//! One batch of each model on the reference frame's real instances: the
//! most common size bucket's items, as many as the service's batch budget
//! puts in one batch, through a session loaded as the service loads it.
//! `cargo bench -p wysiwyd-bench --bench models`; under
//! `cargo test --all-targets` each runs once. The per-batch-size table is
//! `wysiwyd-bench --model-only --batch-sizes 1,2,4,8,16`.

use criterion::{criterion_group, criterion_main, Criterion};
use wysiwyd_bench::models::{batch_of, bucket_group};
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::infer::{ContractModel, IfstModel, MdcnetModel};

fn one_batch<M: ContractModel>(c: &mut Criterion, config: &CoreConfig, threads: usize, cost: usize, items: &[M::Item])
where
    M::Item: Clone,
{
    let mut model = M::load(&config.models_dir.join(M::KIND.file_name()), threads).unwrap();
    let (bucket, group) = bucket_group::<M>(items, M::BUCKETS).unwrap();
    let batch = batch_of(&group, (cost / bucket).max(1).min(group.len()));
    model.run(&batch, bucket).unwrap();
    let name = format!("{}_batch_of_{}_at_{}", M::KIND.name(), batch.len(), bucket);
    c.bench_function(&name, |b| b.iter(|| model.run(&batch, bucket).unwrap()));
}

fn models(c: &mut Criterion) {
    let config = CoreConfig::default();
    let source = wysiwyd::client::reference();
    let inputs = wysiwyd_bench::inputs::stage_inputs(&source, config.clone()).unwrap();
    one_batch::<IfstModel>(c, &config, config.ifst.intra_threads, config.ifst.max_batch_cost, &inputs.ifst);
    one_batch::<MdcnetModel>(c, &config, config.mdcnet.intra_threads, config.mdcnet.max_batch_cost, &inputs.mdcnet);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = models
}
criterion_main!(benches);

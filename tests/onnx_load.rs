//! Loading model files: every way a file can be wrong is refused with an
//! error naming the file and the field, and the bundled models load, run
//! through the batcher and give finite outputs of the contract's shapes.
//!
//! Needs the ONNX Runtime library (`scripts/setup-ort.sh`).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use wysiwyd_core::config::BatchConfig;
use wysiwyd_core::contract::{
    buckets_up_to, Caps, ModelKind, IFST_BUCKETS, IFST_MAX_POINTS, MDC_BUCKETS, MDC_MAX_VERTICES,
};
use wysiwyd_core::error::Error;
use wysiwyd_core::infer::{start, warm_up_ifst, warm_up_mdcnet, BatchModel, IfstModel, MdcnetModel, ModelSession};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn load(rel: &str, kind: ModelKind) -> Result<ModelSession, Error> {
    ModelSession::load(&root().join(rel), kind, 1)
}

fn load_err(rel: &str, kind: ModelKind) -> Error {
    match load(rel, kind) {
        Ok(_) => panic!("{rel} loaded as {kind:?}, expected a refusal"),
        Err(e) => e,
    }
}

/// The error names the file and says what was wrong.
fn assert_names(err: &Error, rel: &str, field_prefix: &str) {
    let text = err.to_string();
    assert!(text.contains(rel), "error does not name {rel}: {text}");
    assert!(err.field.starts_with(field_prefix), "field {:?} should start with {field_prefix:?}: {text}", err.field);
}

#[test]
fn missing_file() {
    let err = load_err("models/no_such_model.onnx", ModelKind::Ifst);
    assert_names(&err, "models/no_such_model.onnx", "file");
    assert!(err.message.contains("does not exist"), "{err}");
}

#[test]
fn corrupt_file() {
    let err = load_err("tests/fixtures/corrupt.onnx", ModelKind::Ifst);
    assert_names(&err, "tests/fixtures/corrupt.onnx", "file");
    assert!(err.message.contains("cannot load"), "{err}");
}

#[test]
fn wrong_contract() {
    let err = load_err("tests/fixtures/wrong_contract.onnx", ModelKind::Ifst);
    assert_names(&err, "tests/fixtures/wrong_contract.onnx", "metadata.wysiwyd.contract");
    assert!(err.message.contains("wysiwyd-v1"), "{err}");
}

#[test]
fn wrong_inputs() {
    let err = load_err("tests/fixtures/wrong_inputs.onnx", ModelKind::Ifst);
    assert_names(&err, "tests/fixtures/wrong_inputs.onnx", "inputs.");
    println!("{err}");
}

#[test]
fn wrong_model_kind() {
    let err = load_err("models/ifst.onnx", ModelKind::Mdcnet);
    assert_names(&err, "models/ifst.onnx", "metadata.wysiwyd.model");
    assert!(err.message.contains("mdcnet") && err.message.contains("ifst"), "{err}");
}

#[test]
fn bundled_models_load_with_metadata() {
    for kind in [ModelKind::Ifst, ModelKind::Mdcnet] {
        let s = load(&format!("models/{}", kind.file_name()), kind).unwrap();
        assert!(["untrained", "trained"].contains(&s.weights()), "{}", s.weights());
        assert!(s.hparams().is_object(), "{}", s.hparams());
        println!("{}: weights {}, hparams {}", kind.name(), s.weights(), s.hparams());
    }
}

#[test]
fn bundled_models_run_padded_batches() {
    let path = root().join("models/ifst.onnx");
    let mut ifst = IfstModel::load(&path, 1).unwrap();
    let items: Vec<_> = [5, 100, 128].iter().map(|&n| Arc::new(IfstModel::dummy_item(n))).collect();
    let out = ifst.run(&items, 128).unwrap();
    assert_eq!(out.iter().map(Vec::len).collect::<Vec<_>>(), vec![5, 100, 128]);
    assert!(out.iter().flatten().all(|x| x.is_finite()));
    // An instance's logits do not depend on its batch company or padding:
    // alone it is padded to its own 5 rows, above to the batch's 128.
    let alone = ifst.run(&items[..1], 256).unwrap();
    for (a, b) in alone[0].iter().zip(&out[0]) {
        assert!((a - b).abs() <= 1e-4 + 1e-4 * b.abs(), "{a} vs {b}");
    }

    let path = root().join("models/mdcnet.onnx");
    let mut mdc = MdcnetModel::load(&path, 1).unwrap();
    let items: Vec<_> = [(40, 10), (64, 300)].iter().map(|&(v, t)| Arc::new(MdcnetModel::dummy_item(v, t))).collect();
    let out = mdc.run(&items, 64).unwrap();
    for (o, it) in out.iter().zip(&items) {
        assert_eq!([o.depth0.len(), o.depth1.len(), o.depth2.len()], it.v);
        assert!(o.depth0.iter().chain(&o.depth1).chain(&o.depth2).all(|x| x.is_finite()));
    }
    let alone = mdc.run(&items[..1], 128).unwrap();
    for (a, b) in alone[0].depth2.iter().zip(&out[0].depth2) {
        assert!((a - b).abs() <= 1e-4 + 1e-4 * b.abs(), "{a} vs {b}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batchers_over_real_sessions() {
    let ifst =
        start::<IfstModel>(&root().join("models/ifst.onnx"), &BatchConfig::default(), IFST_MAX_POINTS).await.unwrap();
    assert_eq!(ifst.meta.kind, ModelKind::Ifst);
    assert_eq!(ifst.meta.warm_up.len(), 2 * IFST_BUCKETS.len());
    let ifst = Arc::new(ifst.batcher);
    let subs: Vec<_> = [3usize, 90, 200, 1000, IFST_MAX_POINTS]
        .into_iter()
        .map(|n| {
            let b = ifst.clone();
            tokio::spawn(async move { (n, b.submit(Arc::new(IfstModel::dummy_item(n)), None).await) })
        })
        .collect();
    for s in subs {
        let (n, done) = s.await.unwrap();
        let done = done.unwrap();
        assert_eq!(done.output.len(), n);
        println!("ifst n {n}: batch {} queue {:?} compute {:?}", done.batch_size, done.queue, done.compute);
    }
    let err = ifst.submit(Arc::new(IfstModel::dummy_item(IFST_MAX_POINTS + 1)), None).await.unwrap_err();
    assert_eq!(err.kind, wysiwyd_core::error::ErrorKind::InvalidArgument);
    ifst.shutdown().await;

    // Started at the default cap: only the buckets up to it are warmed and served.
    let cap = Caps::DEFAULT.mdc_vertices;
    let mdc = start::<MdcnetModel>(&root().join("models/mdcnet.onnx"), &BatchConfig::default(), cap).await.unwrap();
    assert_eq!(mdc.meta.warm_up.len(), 2 * buckets_up_to(&MDC_BUCKETS, cap).len());
    assert!(cap < MDC_MAX_VERTICES && buckets_up_to(&MDC_BUCKETS, cap).len() < MDC_BUCKETS.len());
    let mdc = Arc::new(mdc.batcher);
    let subs: Vec<_> = [(10usize, 5usize), (64, 512), (200, 100), (cap, 512)]
        .into_iter()
        .map(|(v, t)| {
            let b = mdc.clone();
            tokio::spawn(async move { (v, b.submit(Arc::new(MdcnetModel::dummy_item(v, t)), None).await) })
        })
        .collect();
    for s in subs {
        let (v, done) = s.await.unwrap();
        let done = done.unwrap();
        assert_eq!(done.output.depth2.len(), v);
        assert!(done.output.depth2.iter().all(|d| d.is_finite()));
        println!("mdcnet v2 {v}: batch {} queue {:?} compute {:?}", done.batch_size, done.queue, done.compute);
    }
    let err = mdc.submit(Arc::new(MdcnetModel::dummy_item(cap + 1, 8)), None).await.unwrap_err();
    assert_eq!(err.kind, wysiwyd_core::error::ErrorKind::InvalidArgument);
    assert!(err.message.contains(&format!("largest bucket ({cap})")), "{err}");
    mdc.shutdown().await;
}

fn time_runs<M: BatchModel>(model: &mut M, items: &[M::Item], bucket: usize, reps: usize) -> f64 {
    model.run(items, bucket).unwrap();
    let t = Instant::now();
    for _ in 0..reps {
        model.run(items, bucket).unwrap();
    }
    t.elapsed().as_secs_f64() * 1e3 / reps as f64
}

/// Per-batch ORT timings (ms); run with
/// `cargo test --test onnx_load -- --ignored --nocapture batch_timings` (the
/// graph runs in the prebuilt ONNX Runtime, so the test profile does not skew it).
#[test]
#[ignore]
fn batch_timings() {
    let threads: usize = std::env::var("INTRA_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
    let reps = 5;
    let mut ifst = IfstModel::load(&root().join("models/ifst.onnx"), threads).unwrap();
    let warm = warm_up_ifst(&mut ifst, &IFST_BUCKETS, 8192).unwrap();
    println!(
        "ifst warm-up (intra {threads}): {:.0} ms",
        warm.iter().map(|w| w.elapsed.as_secs_f64() * 1e3).sum::<f64>()
    );
    println!("ifst: bucket P, batch B, ms per batch, us per real point");
    for &p in &IFST_BUCKETS {
        for b in [1usize, 2, 4, 8, 16, 64] {
            if p * b > 8192 {
                continue;
            }
            let items: Vec<_> = (0..b).map(|_| Arc::new(IfstModel::dummy_item(p))).collect();
            let ms = time_runs(&mut ifst, &items, p, reps);
            println!("ifst P {p:5} B {b:3}: {ms:8.2} ms  {:6.2} us/pt", ms * 1e3 / (p * b) as f64);
        }
    }
    let mut mdc = MdcnetModel::load(&root().join("models/mdcnet.onnx"), threads).unwrap();
    let warm = warm_up_mdcnet(&mut mdc, &MDC_BUCKETS, 8192).unwrap();
    println!(
        "mdcnet warm-up (intra {threads}): {:.0} ms",
        warm.iter().map(|w| w.elapsed.as_secs_f64() * 1e3).sum::<f64>()
    );
    for &v in &MDC_BUCKETS {
        for b in [1usize, 2, 4, 8, 16, 64] {
            if v * b > 8192 {
                continue;
            }
            let items: Vec<_> = (0..b).map(|_| Arc::new(MdcnetModel::dummy_item(v, 256))).collect();
            let ms = time_runs(&mut mdc, &items, v, reps);
            println!("mdcnet V2 {v:5} T 256 B {b:3}: {ms:8.2} ms  {:6.2} us/vertex", ms * 1e3 / (v * b) as f64);
        }
    }
}

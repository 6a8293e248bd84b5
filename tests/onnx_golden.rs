//! ONNX Runtime reproduces PyTorch: `models/golden/{ifst,mdcnet}.json` hold
//! inputs and the outputs PyTorch computed for them (little-endian base64
//! tensors); the bundled ONNX files must match within the stated tolerance.
//!
//! Needs the ONNX Runtime library (`scripts/setup-ort.sh`).

use base64::Engine;
use ndarray::{ArrayD, IxDyn};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use wysiwyd_core::contract::ModelKind;
use wysiwyd_core::infer::{ModelSession, TensorData};

#[derive(Deserialize)]
struct Tolerance {
    abs: f64,
    rel: f64,
}

#[derive(Deserialize)]
struct Tensor {
    dtype: String,
    shape: Vec<usize>,
    data_b64: String,
}

#[derive(Deserialize)]
struct Golden {
    model: String,
    tolerance: Tolerance,
    inputs: BTreeMap<String, Tensor>,
    outputs: BTreeMap<String, Tensor>,
}

fn bytes(t: &Tensor) -> Vec<u8> {
    base64::engine::general_purpose::STANDARD.decode(&t.data_b64).expect("data_b64 is not base64")
}

fn f32s(t: &Tensor) -> ArrayD<f32> {
    assert_eq!(t.dtype, "f32");
    let data: Vec<f32> = bytes(t).chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    ArrayD::from_shape_vec(IxDyn(&t.shape), data).expect("data does not fit the shape")
}

fn i64s(t: &Tensor) -> ArrayD<i64> {
    assert_eq!(t.dtype, "i64");
    let data: Vec<i64> = bytes(t).chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes"))).collect();
    ArrayD::from_shape_vec(IxDyn(&t.shape), data).expect("data does not fit the shape")
}

fn check(kind: ModelKind) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let golden_path = root.join("models/golden").join(format!("{}.json", kind.name()));
    let text = std::fs::read_to_string(&golden_path).unwrap_or_else(|e| panic!("{}: {e}", golden_path.display()));
    let golden: Golden = serde_json::from_str(&text).expect("golden JSON format");
    assert_eq!(golden.model, kind.name());

    let mut session = ModelSession::load(&root.join("models").join(kind.file_name()), kind, 1).unwrap();
    let inputs: Vec<(&str, TensorData)> = golden
        .inputs
        .iter()
        .map(|(name, t)| {
            let data = match t.dtype.as_str() {
                "f32" => TensorData::F32(f32s(t)),
                "i64" => TensorData::I64(i64s(t)),
                other => panic!("input {name}: unknown dtype {other}"),
            };
            (name.as_str(), data)
        })
        .collect();
    let outputs = session.run(inputs).unwrap();

    let Tolerance { abs, rel } = golden.tolerance;
    assert!(!golden.outputs.is_empty());
    for (name, want) in &golden.outputs {
        let want = f32s(want);
        let got = outputs.get(name.as_str()).unwrap_or_else(|| panic!("no output {name}"));
        assert_eq!(got.shape(), want.shape(), "{name}");
        let mut worst = 0.0f64;
        for (i, (&g, &w)) in got.iter().zip(want.iter()).enumerate() {
            let (g, w) = (f64::from(g), f64::from(w));
            let err = (g - w).abs();
            assert!(g.is_finite(), "{}.{name}[{i}] = {g}", kind.name());
            assert!(err <= abs + rel * w.abs(), "{}.{name}[{i}]: onnx {g} vs torch {w} (|diff| {err:e})", kind.name());
            worst = worst.max(err);
        }
        println!("{}.{name}: {} values, max |onnx - torch| = {worst:e}", kind.name(), want.len());
    }
}

#[test]
fn ifst_matches_pytorch() {
    check(ModelKind::Ifst);
}

#[test]
fn mdcnet_matches_pytorch() {
    check(ModelKind::Mdcnet);
}

//! One ONNX Runtime session for one model file, checked against the model
//! contract when it loads, so a wrong or stale file stops `serve` at startup
//! with an error naming the file and the field instead of failing (or silently
//! mis-predicting) on the first request.

use super::runtime;
use crate::contract::{Dtype, ModelKind, TensorSpec, CONTRACT};
use crate::error::{Error, ErrorKind, Result};
use ndarray::ArrayD;
use ort::session::{Session, SessionInputValue};
use ort::value::{Outlet, Tensor, TensorElementType, ValueType};
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub const META_CONTRACT: &str = "wysiwyd.contract";
pub const META_MODEL: &str = "wysiwyd.model";
pub const META_WEIGHTS: &str = "wysiwyd.weights";
pub const META_HPARAMS: &str = "wysiwyd.hparams";

/// Values `wysiwyd.weights` may take.
pub const WEIGHTS_VALUES: [&str; 2] = ["untrained", "trained"];

/// An owned input tensor; the contract fixes which element type each name takes.
#[derive(Clone, Debug)]
pub enum TensorData {
    F32(ArrayD<f32>),
    I64(ArrayD<i64>),
}

impl TensorData {
    pub fn dtype(&self) -> Dtype {
        match self {
            TensorData::F32(_) => Dtype::F32,
            TensorData::I64(_) => Dtype::I64,
        }
    }
    pub fn shape(&self) -> &[usize] {
        match self {
            TensorData::F32(a) => a.shape(),
            TensorData::I64(a) => a.shape(),
        }
    }
}

impl From<ArrayD<f32>> for TensorData {
    fn from(a: ArrayD<f32>) -> Self {
        TensorData::F32(a)
    }
}

impl From<ArrayD<i64>> for TensorData {
    fn from(a: ArrayD<i64>) -> Self {
        TensorData::I64(a)
    }
}

/// How an ONNX Runtime session is set up. `serve` uses the default apart
/// from the thread count; the bench varies the rest to measure them.
#[derive(Clone, Debug)]
pub struct SessionSettings {
    pub intra_threads: usize,
    /// Spinning intra-op threads burn the cores the rest of the pipeline
    /// needs between batches; off unless measured to pay.
    pub spinning: bool,
    /// Write ONNX Runtime's per-node profile (Chrome trace JSON) to files
    /// starting with this prefix; see [`ModelSession::end_profiling`].
    pub profile_prefix: Option<PathBuf>,
}

impl SessionSettings {
    pub fn threads(intra_threads: usize) -> Self {
        SessionSettings { intra_threads, spinning: false, profile_prefix: None }
    }
}

/// Outputs of one run by contract name (every contract output is float32).
pub type Outputs = HashMap<&'static str, ArrayD<f32>>;

/// A contract-checked session. `run` takes `&mut self` (as `ort` does), so
/// each batcher worker owns its own instance.
#[derive(Debug)]
pub struct ModelSession {
    kind: ModelKind,
    path: PathBuf,
    session: Session,
    weights: String,
    hparams: serde_json::Value,
}

fn load_error(path: &Path, field: impl Into<String>, message: impl AsRef<str>) -> Error {
    Error::new(ErrorKind::Internal, field, format!("model file {}: {}", path.display(), message.as_ref()))
}

fn dtype_name(d: Dtype) -> &'static str {
    match d {
        Dtype::F32 => "float32",
        Dtype::I64 => "int64",
    }
}

fn element_dtype(t: &TensorElementType) -> Option<Dtype> {
    match t {
        TensorElementType::Float32 => Some(Dtype::F32),
        TensorElementType::Int64 => Some(Dtype::I64),
        _ => None,
    }
}

/// Compares a graph's inputs or outputs with the contract's table; `side` is
/// `inputs` or `outputs`. Extra inputs are refused (the service could not feed
/// them); extra outputs are harmless and ignored.
fn check_outlets(path: &Path, side: &str, outlets: &[Outlet], specs: &[TensorSpec], allow_extra: bool) -> Result<()> {
    for spec in specs {
        let field = format!("{side}.{}", spec.name);
        let Some(outlet) = outlets.iter().find(|o| o.name() == spec.name) else {
            let have: Vec<&str> = outlets.iter().map(|o| o.name()).collect();
            return Err(load_error(
                path,
                field,
                format!("{side} lack `{}` required by contract {CONTRACT} (the graph has {have:?})", spec.name),
            ));
        };
        let ValueType::Tensor { ty, shape, .. } = outlet.dtype() else {
            return Err(load_error(path, field, format!("`{}` is not a tensor", spec.name)));
        };
        if element_dtype(ty) != Some(spec.dtype) {
            return Err(load_error(
                path,
                format!("{field}.dtype"),
                format!("`{}` has element type {ty}, contract {CONTRACT} wants {}", spec.name, dtype_name(spec.dtype)),
            ));
        }
        if shape.len() != spec.rank {
            return Err(load_error(
                path,
                format!("{field}.rank"),
                format!(
                    "`{}` has rank {} (shape {shape}), contract {CONTRACT} wants rank {}",
                    spec.name,
                    shape.len(),
                    spec.rank
                ),
            ));
        }
    }
    if !allow_extra {
        if let Some(extra) = outlets.iter().find(|o| !specs.iter().any(|s| s.name == o.name())) {
            return Err(load_error(
                path,
                format!("{side}.{}", extra.name()),
                format!("the graph requires `{}`, which contract {CONTRACT} does not define", extra.name()),
            ));
        }
    }
    Ok(())
}

impl ModelSession {
    /// Loads `path` as model `kind` with `intra_threads` ONNX Runtime threads.
    /// Checks, in order: the file exists; ONNX Runtime can load it; metadata
    /// names this contract and model and carries weights and hparams; every
    /// contract input and output is there with its element type and rank.
    pub fn load(path: &Path, kind: ModelKind, intra_threads: usize) -> Result<ModelSession> {
        Self::load_with(path, kind, &SessionSettings::threads(intra_threads))
    }

    /// [`ModelSession::load`] with every session setting given.
    pub fn load_with(path: &Path, kind: ModelKind, settings: &SessionSettings) -> Result<ModelSession> {
        if !path.is_file() {
            return Err(load_error(path, "file", "does not exist (or is not a file)"));
        }
        let env = runtime::environment()?;
        let builder_err = |e: ort::Error<ort::session::builder::SessionBuilder>| {
            load_error(path, "file", format!("cannot configure an ONNX Runtime session: {e}"))
        };
        let mut builder = Session::builder(&env)
            .map_err(|e| load_error(path, "file", format!("cannot create an ONNX Runtime session: {e}")))?
            .with_intra_threads(settings.intra_threads.max(1))
            .map_err(builder_err)?
            .with_intra_op_spinning(settings.spinning)
            .map_err(builder_err)?;
        if let Some(prefix) = &settings.profile_prefix {
            builder = builder.with_profiling(prefix).map_err(builder_err)?;
        }
        let session = builder.commit_from_file(path).map_err(|e| {
            load_error(path, "file", format!("ONNX Runtime cannot load it (corrupt or not ONNX?): {e}"))
        })?;

        let metadata =
            session.metadata().map_err(|e| load_error(path, "metadata", format!("cannot read metadata: {e}")))?;
        let meta = |key: &str| metadata.custom(key);
        let field = |key: &str| format!("metadata.{key}");

        match meta(META_CONTRACT) {
            Some(c) if c == CONTRACT => {}
            Some(c) => {
                return Err(load_error(
                    path,
                    field(META_CONTRACT),
                    format!("`{META_CONTRACT}` is {c:?}, this service implements {CONTRACT:?}"),
                ))
            }
            None => {
                return Err(load_error(path, field(META_CONTRACT), format!("lacks metadata `{META_CONTRACT}`")));
            }
        }
        match meta(META_MODEL) {
            Some(m) if m == kind.name() => {}
            Some(m) => {
                return Err(load_error(
                    path,
                    field(META_MODEL),
                    format!("`{META_MODEL}` is {m:?}, expected {:?}", kind.name()),
                ))
            }
            None => return Err(load_error(path, field(META_MODEL), format!("lacks metadata `{META_MODEL}`"))),
        }
        let weights = match meta(META_WEIGHTS) {
            Some(w) if WEIGHTS_VALUES.contains(&w.as_str()) => w,
            Some(w) => {
                return Err(load_error(
                    path,
                    field(META_WEIGHTS),
                    format!("`{META_WEIGHTS}` is {w:?}, expected one of {WEIGHTS_VALUES:?}"),
                ))
            }
            None => return Err(load_error(path, field(META_WEIGHTS), format!("lacks metadata `{META_WEIGHTS}`"))),
        };
        let hparams = match meta(META_HPARAMS) {
            Some(h) => serde_json::from_str::<serde_json::Value>(&h)
                .map_err(|e| load_error(path, field(META_HPARAMS), format!("`{META_HPARAMS}` is not JSON: {e}")))?,
            None => return Err(load_error(path, field(META_HPARAMS), format!("lacks metadata `{META_HPARAMS}`"))),
        };
        drop(metadata);

        check_outlets(path, "inputs", session.inputs(), kind.inputs(), false)?;
        check_outlets(path, "outputs", session.outputs(), kind.outputs(), true)?;

        Ok(ModelSession { kind, path: path.to_path_buf(), session, weights, hparams })
    }

    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `untrained` (random init) or `trained`, from the file's metadata.
    pub fn weights(&self) -> &str {
        &self.weights
    }

    /// Ends a profiled session's profile and returns the file it was written
    /// to (sessions loaded with `profile_prefix` only).
    pub fn end_profiling(&mut self) -> Result<PathBuf> {
        let name = self.kind.name();
        self.session
            .end_profiling()
            .map(PathBuf::from)
            .map_err(|e| Error::internal(format!("{name}: cannot end profiling: {e}")))
    }

    /// The architecture knobs the file was exported with.
    pub fn hparams(&self) -> &serde_json::Value {
        &self.hparams
    }

    /// Runs the graph on owned inputs given by contract name; every contract
    /// input must be given once, with its element type and rank. Returns every
    /// contract output.
    pub fn run(&mut self, inputs: Vec<(&str, TensorData)>) -> Result<Outputs> {
        let name = self.kind.name();
        let specs = self.kind.inputs();
        for (input, data) in &inputs {
            let Some(spec) = specs.iter().find(|s| s.name == *input) else {
                return Err(Error::internal(format!("{name}: input `{input}` is not in contract {CONTRACT}")));
            };
            if data.dtype() != spec.dtype || data.shape().len() != spec.rank {
                return Err(Error::internal(format!(
                    "{name}: input `{input}` is {} with shape {:?}, contract wants {} of rank {}",
                    dtype_name(data.dtype()),
                    data.shape(),
                    dtype_name(spec.dtype),
                    spec.rank
                )));
            }
        }
        for spec in specs {
            let count = inputs.iter().filter(|(n, _)| *n == spec.name).count();
            if count != 1 {
                return Err(Error::internal(format!(
                    "{name}: input `{}` given {count} times, expected once",
                    spec.name
                )));
            }
        }

        let mut values: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(inputs.len());
        for (input, data) in inputs {
            let value: SessionInputValue<'_> = match data {
                TensorData::F32(a) => Tensor::from_array(a).map(SessionInputValue::from),
                TensorData::I64(a) => Tensor::from_array(a).map(SessionInputValue::from),
            }
            .map_err(|e| Error::internal(format!("{name}: cannot build input `{input}`: {e}")))?;
            values.push((Cow::Owned(input.to_string()), value));
        }

        let outputs =
            self.session.run(values).map_err(|e| Error::internal(format!("{name}: inference failed: {e}")))?;
        let mut result = Outputs::new();
        for spec in self.kind.outputs() {
            let value = outputs
                .get(spec.name)
                .ok_or_else(|| Error::internal(format!("{name}: the graph gave no output `{}`", spec.name)))?;
            let array = value
                .try_extract_array::<f32>()
                .map_err(|e| Error::internal(format!("{name}: output `{}` is not float32: {e}", spec.name)))?;
            result.insert(spec.name, array.to_owned());
        }
        Ok(result)
    }
}

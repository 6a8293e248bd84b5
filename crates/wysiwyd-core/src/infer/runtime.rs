//! Loading the ONNX Runtime shared library and the one process-wide
//! environment every session is built from.
//!
//! `ort` is built with `load-dynamic`, so nothing works until the library is
//! loaded. `ort::init` would panic when it is missing; this module resolves the
//! path itself and turns every failure into an [`Error`] that says how to fix it.

use crate::error::{Error, Result};
use ort::environment::Environment;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The ONNX Runtime release `scripts/setup-ort.sh` fetches.
pub const ORT_LIB_FILE: &str = "libonnxruntime.so.1.32.0";

/// `ort` allows one environment per process, and a dropped one cannot be
/// rebuilt, so the first successful one is kept for the life of the process.
static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);

/// Where the library is looked for, in order: an explicit path, then
/// `ORT_DYLIB_PATH`, then `.ort/` in the source tree (where the setup script
/// puts it, so binaries run outside cargo still find it).
pub fn resolve_dylib(explicit: Option<&Path>) -> Result<PathBuf> {
    let default = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.ort").join(ORT_LIB_FILE);
    let env_path = std::env::var_os("ORT_DYLIB_PATH").filter(|s| !s.is_empty()).map(PathBuf::from);
    let (path, source) = match (explicit, env_path) {
        (Some(p), _) => (p.to_path_buf(), "the given path"),
        (None, Some(p)) => (p, "ORT_DYLIB_PATH"),
        (None, None) => (default, "the default location"),
    };
    if path.is_file() {
        // `ort` resolves relative paths against the executable's folder, not the
        // working directory; make the path absolute so both agree.
        Ok(std::path::absolute(&path).unwrap_or(path))
    } else {
        Err(Error::unavailable(format!(
            "ONNX Runtime library not found at {} ({source}); run scripts/setup-ort.sh or set ORT_DYLIB_PATH",
            path.display()
        )))
    }
}

/// Loads ONNX Runtime and creates the environment. Idempotent: once it has
/// succeeded, later calls return at once whatever path they name.
pub fn init_runtime(dylib: Option<&Path>) -> Result<()> {
    environment_with(dylib).map(|_| ())
}

/// The shared environment, initialising the runtime from the default
/// locations when nobody has yet.
pub fn environment() -> Result<Environment> {
    environment_with(None)
}

fn environment_with(dylib: Option<&Path>) -> Result<Environment> {
    let mut slot = ENVIRONMENT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(env) = slot.as_ref() {
        return Ok(env.clone());
    }
    let path = resolve_dylib(dylib)?;
    let builder = ort::init_from(&path).map_err(|e| {
        Error::unavailable(format!("cannot load ONNX Runtime from {}: {e}; run scripts/setup-ort.sh", path.display()))
    })?;
    let env = builder
        .with_name("wysiwyd")
        .build()
        .map_err(|e| Error::unavailable(format!("cannot create the ONNX Runtime environment: {e}")))?;
    *slot = Some(env.clone());
    Ok(env)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_explicit_library_names_the_fix() {
        let err = resolve_dylib(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        assert!(err.message.contains("/nonexistent/libonnxruntime.so"), "{err}");
        assert!(err.message.contains("scripts/setup-ort.sh"), "{err}");
    }

    #[test]
    fn init_is_idempotent() {
        // Needs the library fetched by scripts/setup-ort.sh.
        if resolve_dylib(None).is_err() {
            eprintln!("skipping: ONNX Runtime library absent (run scripts/setup-ort.sh)");
            return;
        }
        init_runtime(None).unwrap();
        init_runtime(None).unwrap();
        // Once initialised, a bad explicit path is ignored rather than failing.
        init_runtime(Some(Path::new("/nonexistent"))).unwrap();
    }
}

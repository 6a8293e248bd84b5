//! The fuzz targets' committed inputs, on stable and in CI: every seed
//! (`fuzz/corpus/<target>/`) and every past finding
//! (`fuzz/regressions/<target>/`) through the same harness bodies
//! (`wysiwyd_server::fuzzing`) that `scripts/fuzz.sh` fuzzes.

use std::path::{Path, PathBuf};
use wysiwyd_server::fuzzing::{seeds, TARGETS};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

/// The files of `dir`, sorted; none when it does not exist.
fn files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut out: Vec<PathBuf> = entries.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file()).collect();
    out.sort();
    out
}

#[test]
fn every_committed_input_replays_cleanly() {
    let mut replayed = 0;
    for t in TARGETS {
        let corpus = files(&fuzz_dir().join("corpus").join(t.name));
        assert!(!corpus.is_empty(), "fuzz/corpus/{} has no seed", t.name);
        for path in corpus.iter().chain(&files(&fuzz_dir().join("regressions").join(t.name))) {
            let bytes = std::fs::read(path).unwrap();
            // A panic here names the target and the file (the fuzzer's crash).
            let result = std::panic::catch_unwind(|| (t.run)(&bytes));
            assert!(result.is_ok(), "{} panics on {}", t.name, path.display());
            replayed += 1;
        }
    }
    assert!(replayed >= TARGETS.len());
}

/// The committed seeds are what the generator makes (rewrite them with
/// `WYSIWYD_WRITE_FUZZ_SEEDS=1 cargo test -p wysiwyd-server --test fuzz_replay`).
#[test]
fn committed_seeds_are_the_generated_ones() {
    let write = std::env::var_os("WYSIWYD_WRITE_FUZZ_SEEDS").is_some_and(|v| v == "1");
    for seed in seeds() {
        assert!(TARGETS.iter().any(|t| t.name == seed.target), "seed for unknown target {}", seed.target);
        let path = fuzz_dir().join("corpus").join(seed.target).join(format!("seed-{}", seed.name));
        if write {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &seed.bytes).unwrap();
        }
        let committed = std::fs::read(&path).unwrap_or_default();
        assert!(
            committed == seed.bytes,
            "{} differs from its generator: run with WYSIWYD_WRITE_FUZZ_SEEDS=1",
            path.display()
        );
    }
}

//! The core's module layering (ARCHITECTURE.md, "Code map"), checked on the
//! source: a module may import only the modules below it. Cargo already
//! refuses cycles between crates; this holds the line inside the crate.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Each top-level module and the modules it may use (besides itself).
const ALLOWED: &[(&str, &[&str])] = &[
    ("error", &[]),
    ("contract", &[]),
    ("config", &["contract"]),
    ("geometry", &["error"]),
    ("masks", &["error", "geometry"]),
    ("frame", &["error", "geometry", "masks"]),
    ("metrics", &["frame"]),
    ("sources", &["error", "config", "geometry", "masks", "frame"]),
    ("pipeline", &["error", "contract", "geometry", "masks", "frame"]),
    ("infer", &["error", "config", "contract", "metrics"]),
    ("cpu_pool", &["error"]),
    ("core", &["error", "config", "contract", "cpu_pool", "frame", "infer", "pipeline", "metrics"]),
];

fn rust_files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<_> = std::fs::read_dir(path).unwrap().map(|e| e.unwrap().path()).collect();
        entries.sort();
        for e in entries {
            rust_files(&e, out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        out.push(path.to_path_buf());
    }
}

/// The `crate::<module>` paths named in `text`.
fn crate_modules(text: &str) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    for (i, _) in text.match_indices("crate::") {
        // `wysiwyd_core::` or `$crate::` are not this crate's own imports.
        let before = text[..i].chars().next_back();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        let name: String =
            text[i + "crate::".len()..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        if !name.is_empty() {
            found.insert(name);
        }
    }
    found
}

#[test]
fn no_module_imports_a_layer_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut violations = Vec::new();
    for (module, allowed) in ALLOWED {
        let dir = src.join(module);
        let mut files = Vec::new();
        rust_files(if dir.is_dir() { &dir } else { &src }, &mut files);
        if !dir.is_dir() {
            files.retain(|f| f.file_stem().is_some_and(|s| s == *module));
        }
        assert!(!files.is_empty(), "module {module} has no source under {}", src.display());
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            for used in crate_modules(&text) {
                if used != *module && !allowed.contains(&used.as_str()) {
                    violations.push(format!("{} uses crate::{used}", file.strip_prefix(&src).unwrap().display()));
                }
            }
        }
    }
    assert!(violations.is_empty(), "imports against the layering:\n{}", violations.join("\n"));
}

#[test]
fn every_module_has_a_layer() {
    let lib = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    for line in lib.lines() {
        if let Some(name) = line.strip_prefix("pub mod ").and_then(|l| l.strip_suffix(';')) {
            assert!(ALLOWED.iter().any(|(m, _)| *m == name), "module {name} is missing from ALLOWED");
        }
    }
}

#[test]
fn the_checker_sees_an_upward_import() {
    let found =
        crate_modules("use crate::pipeline::frustum;\nuse wysiwyd_core::infer;\n$crate::x; crate::frame::Point");
    assert_eq!(found.into_iter().collect::<Vec<_>>(), ["frame", "pipeline"]);
}

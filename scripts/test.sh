#!/usr/bin/env bash
# The test command (README "Tests"; .ci/run calls exactly this).
# Installs what the tests need (ONNX Runtime from its PyPI wheel, a Python
# venv for the client package), then runs the formatter check, clippy with
# warnings as errors, every Rust test, and the Python client's tests against
# the debug binary the Rust tests built.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-ort.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo test --workspace --all-targets --locked
WYSIWYD_BIN="${CARGO_TARGET_DIR:-$PWD/target}/debug/wysiwyd" clients/python/run-tests.sh
# The Kubernetes manifests, validated against the Kubernetes schemas (strict).
python3 -m venv .venv-deploy
.venv-deploy/bin/pip install --quiet --disable-pip-version-check -r deploy/tests/requirements.txt
.venv-deploy/bin/python -m pytest -q -p no:cacheprovider deploy/tests

#!/usr/bin/env bash
# Fetch the ONNX Runtime shared library from its PyPI wheel into .ort/
# (ort is built with load-dynamic; .cargo/config.toml points ORT_DYLIB_PATH here).
# Idempotent: does nothing when the library is already in place.
set -euo pipefail
cd "$(dirname "$0")/.."
ORT_VERSION=1.32.0
LIB=".ort/libonnxruntime.so.${ORT_VERSION}"
if [ -f "$LIB" ]; then
  exit 0
fi
mkdir -p .ort
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download --quiet --no-deps --only-binary=:all: -d "$tmp" "onnxruntime==${ORT_VERSION}"
wheel=$(ls "$tmp"/onnxruntime-*.whl)
python3 - "$wheel" "$LIB" <<'PY'
import sys, zipfile
wheel, dest = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    name = next(n for n in z.namelist() if n.endswith("capi/libonnxruntime.so." + dest.rsplit(".so.", 1)[1]))
    with z.open(name) as src, open(dest, "wb") as out:
        out.write(src.read())
PY
echo "ONNX Runtime ${ORT_VERSION} -> ${LIB}"

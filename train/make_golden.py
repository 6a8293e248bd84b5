"""Golden input/output pairs for the Rust ONNX tests: models/golden/{ifst,mdcnet}.json.

Outputs are PyTorch's (not ORT's), from the same models export.py writes (the
trained checkpoints when given, else the fixed-seed init), on contract-valid
inputs (B = 2, different real lengths per row, padding rows as the contract
describes). Run after export.py, with the same checkpoints:
    /root/.venvs/torch/bin/python train/make_golden.py [--weights-ifst ckpt.pt --weights-mdcnet ckpt.pt]
    /root/.venvs/torch/bin/python train/make_golden.py --from-onnx models/ifst.onnx --from-onnx models/mdcnet.onnx
"""

from __future__ import annotations

import base64
import json
import os
import sys

import numpy as np
import onnxruntime as ort

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export  # noqa: E402
from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs  # noqa: E402

TOL = {"abs": 1e-4, "rel": 1e-4}
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def enc(a: np.ndarray) -> dict:
    if a.dtype == np.float32:
        dt = "f32"
    elif a.dtype == np.int64:
        dt = "i64"
    else:
        raise TypeError(a.dtype)
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return {"dtype": dt, "shape": list(a.shape), "data_b64": base64.b64encode(np.ascontiguousarray(le).tobytes()).decode()}


def write(name, model, x, order, outputs, models_dir=os.path.join(ROOT, "models")):
    ref = export.run_torch(model, x, order)
    sess = ort.InferenceSession(os.path.join(models_dir, f"{name}.onnx"), providers=["CPUExecutionProvider"])
    got = sess.run(outputs, {n: x[n] for n in order})
    for r, g in zip(ref, got):
        assert np.all(np.abs(r - g) <= TOL["abs"] + TOL["rel"] * np.abs(r)), f"{name}: committed onnx does not match torch"
    doc = {
        "model": name,
        "tolerance": TOL,
        "inputs": {n: enc(x[n]) for n in order},
        "outputs": {n: enc(r) for n, r in zip(outputs, ref)},
    }
    path = os.path.join(models_dir, "golden", f"{name}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(doc, f)
    print(f"{path}: {os.path.getsize(path)} bytes")


def main():
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights-ifst")
    ap.add_argument("--weights-mdcnet")
    ap.add_argument("--from-onnx", action="append", metavar="FILE.onnx",
                    help="take a model's weights from an exported file (as export.py)")  # fmt: skip
    ap.add_argument("--models", default=os.path.join(ROOT, "models"), help="folder with the exported .onnx files")
    a = ap.parse_args()
    ifst, mdc = export.build(export.SEED, a.weights_ifst, a.weights_mdcnet, a.from_onnx)
    rng = np.random.default_rng(7)
    write("ifst", ifst, ifst_inputs([100, 37], 128, rng), IFST_INPUT_ORDER, export.IFST_OUTPUTS, a.models)
    write("mdcnet", mdc, mdcnet_inputs([64, 41], [30, 9], rng), MDC_INPUT_ORDER, export.MDC_OUTPUTS, a.models)


if __name__ == "__main__":
    main()

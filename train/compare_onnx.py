"""Two exports of the same models, output against output: max |A - B| per model and output.

    /root/.venvs/torch/bin/python train/compare_onnx.py --a OLD_DIR --b models [--samples /tmp/ref]

Inputs: the golden pairs' inputs (`models/golden/*.json`), the export checks'
contract-valid random cases (`export.py`), and with `--samples` the reference
frame's real batches, grouped and padded as the service batches them
(`bench_ref.py`). Padded rows are included (their outputs are discarded by
the service but must stay finite). Used to show a graph rewrite kept the maths.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import sys

import numpy as np
import onnxruntime as ort

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export  # noqa: E402
from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def dec(d: dict) -> np.ndarray:
    dt = {"f32": np.float32, "i64": np.int64}[d["dtype"]]
    return np.frombuffer(base64.b64decode(d["data_b64"]), dtype=dt).reshape(d["shape"]).copy()


def golden_inputs(kind: str) -> dict:
    with open(os.path.join(ROOT, "models", "golden", f"{kind}.json")) as f:
        return {k: dec(v) for k, v in json.load(f)["inputs"].items()}


def session(path: str):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--a", required=True, help="folder with ifst.onnx, mdcnet.onnx")
    ap.add_argument("--b", required=True)
    ap.add_argument("--samples", help="folder from `wysiwyd export-samples --reference`")
    a = ap.parse_args()
    rng = np.random.default_rng(11)
    ref_batches = {}
    if a.samples:
        from bench_ref import ifst_batches, mdc_batches  # noqa: PLC0415
        from samples import Samples  # noqa: PLC0415

        s = Samples(a.samples)
        ref_batches = {"ifst": [f for _, f in ifst_batches(s, 8192)], "mdcnet": [f for _, f in mdc_batches(s, 8192)]}
    worst_all = {}
    for kind in ["ifst", "mdcnet"]:
        order = IFST_INPUT_ORDER if kind == "ifst" else MDC_INPUT_ORDER
        outputs = export.IFST_OUTPUTS if kind == "ifst" else export.MDC_OUTPUTS
        sa, sb = session(os.path.join(a.a, f"{kind}.onnx")), session(os.path.join(a.b, f"{kind}.onnx"))
        sets = {
            "golden": [golden_inputs(kind)],
            "export cases": export.ifst_cases(rng) if kind == "ifst" else export.mdc_cases(rng),
        }
        if kind in ref_batches:
            sets["reference frame"] = ref_batches[kind]
        for name, cases in sets.items():
            worst = {o: 0.0 for o in outputs}
            for x in cases:
                feed = {n: x[n] for n in order}
                for o, ya, yb in zip(outputs, sa.run(outputs, feed), sb.run(outputs, feed)):
                    assert ya.shape == yb.shape and np.isfinite(yb).all()
                    worst[o] = max(worst[o], float(np.abs(ya - yb).max()))
            print(f"{kind:6} {name:15} ({len(cases)} batches): " + ", ".join(f"{o} {v:.2e}" for o, v in worst.items()))
            worst_all[(kind, name)] = max(worst.values())
    print(f"max |A - B| overall: {max(worst_all.values()):.2e}")


if __name__ == "__main__":
    main()

"""Build IFST and MDCNet, export them to ONNX (contract wysiwyd-v1) and verify the files.

Usage (from the repo root):
    /root/.venvs/torch/bin/python train/export.py [--weights-ifst ckpt.pt] [--weights-mdcnet ckpt.pt] [--out models]
    /root/.venvs/torch/bin/python train/export.py --from-onnx models/ifst.onnx --from-onnx models/mdcnet.onnx

Without checkpoints the models are a fixed-seed random init of the default
configs and the files say `wysiwyd.weights = untrained`. A checkpoint written by
`train.py` is a dict {"config", "state_dict", "facts"}: the model is built from
its config, and `wysiwyd.hparams` carries the config plus the training facts
(under "training"). `--from-onnx FILE` rebuilds a model from an exported file
instead (config, training facts and weights; `onnx_weights.py`): the shipped
weights stay reproducible without the checkpoints.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np
import onnx
import onnxruntime as ort
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from wysiwyd_models import CONTRACT, IFST, IFSTConfig, MDCNet, MDCNetConfig  # noqa: E402
from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs  # noqa: E402

SEED = 20240601
OPSET = 17
IFST_OUTPUTS = ["fg_logit"]
MDC_OUTPUTS = ["depth0", "depth1", "depth2"]


def ifst_dynamic_axes():
    ax = {
        "xyz": {0: "B", 1: "P"},
        "uv": {0: "B", 1: "P"},
        "bin": {0: "B", 1: "P"},
        "nbr": {0: "B", 1: "P"},
        "valid": {0: "B", 1: "P"},
        "prior": {0: "B"},
        "fg_logit": {0: "B", 1: "P"},
    }
    return ax


def mdc_dynamic_axes():
    ax = {n: {0: "B", 1: "T"} for n in ["lidar_uv", "lidar_depth", "lidar_kde", "lidar_valid"]}
    for k in range(3):
        for n in ["uv", "valid", "knn", "nbr", "nbr_valid"] + (["up", "up_w"] if k else []):
            ax[f"v{k}_{n}"] = {0: "B", 1: f"V{k}"}
        ax[f"depth{k}"] = {0: "B", 1: f"V{k}"}
    return ax


def load_ckpt(path: str | None) -> dict | None:
    if not path:
        return None
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ck, dict) or "state_dict" not in ck:  # a bare state dict
        ck = {"config": None, "state_dict": ck, "facts": None}
    return ck


def from_onnx(paths: list[str] | None) -> dict:
    """{"ifst": model, "mdcnet": model} rebuilt from exported files (kind from their metadata)."""
    import onnx_weights  # noqa: PLC0415

    out = {}
    for p in paths or []:
        m = onnx_weights.load_from_onnx(p)
        kind = "ifst" if isinstance(m, IFST) else "mdcnet"
        if kind in out:
            raise SystemExit(f"--from-onnx: two {kind} files")
        print(f"{kind}: weights from {p} ({m.weight_source})")
        out[kind] = m
    return out


def build(seed: int = SEED, ifst_ckpt: str | None = None, mdc_ckpt: str | None = None, onnx_paths=None):
    """The two models: from checkpoints, from exported .onnx files (`onnx_paths`), else the
    fixed-seed init. Each model's `weights` says "trained" or "untrained" (metadata value)."""
    src = from_onnx(onnx_paths)
    if ifst_ckpt and "ifst" in src or mdc_ckpt and "mdcnet" in src:
        raise SystemExit("give a model's weights as a checkpoint or as an .onnx file, not both")
    ci, cm = load_ckpt(ifst_ckpt), load_ckpt(mdc_ckpt)
    torch.manual_seed(seed)
    ifst = IFST(IFSTConfig(**ci["config"]) if ci and ci["config"] else IFSTConfig())
    torch.manual_seed(seed + 1)
    mdc = MDCNet(MDCNetConfig(**cm["config"]) if cm and cm["config"] else MDCNetConfig())
    if ci:
        ifst.load_state_dict(ci["state_dict"])
        ifst.facts = ci.get("facts")
    if cm:
        mdc.load_state_dict(cm["state_dict"])
        mdc.facts = cm.get("facts")
    ifst.weights = "trained" if ci else "untrained"
    mdc.weights = "trained" if cm else "untrained"
    ifst, mdc = src.get("ifst", ifst), src.get("mdcnet", mdc)
    return ifst.eval(), mdc.eval()


def hparams(model) -> str:
    """The config JSON, plus the training facts under "training" for a trained model."""
    h = json.loads(model.cfg.to_json())
    facts = getattr(model, "facts", None)
    if facts:
        h["training"] = facts
    return json.dumps(h, sort_keys=True)


def stamp(path: str, model: str, weights: str, hparams: str):
    m = onnx.load(path)
    meta = {
        "wysiwyd.contract": CONTRACT,
        "wysiwyd.model": model,
        "wysiwyd.weights": weights,
        "wysiwyd.hparams": hparams,
    }
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    m.producer_name = "wysiwyd-train"
    onnx.checker.check_model(m, full_check=True)
    onnx.save(m, path)


def export_one(model, example: dict, order, outputs, axes, path, fold: bool = False):
    """TorchScript export. `fold=False` (the default) keeps every parameter as an
    initializer under its state_dict name, which `onnx_weights.load_from_onnx`
    reads back; ORT folds the transposes/concatenations of weights at load."""
    args = tuple(torch.from_numpy(example[n]) for n in order)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            args,
            path,
            input_names=list(order),
            output_names=outputs,
            dynamic_axes=axes,
            opset_version=OPSET,
            do_constant_folding=fold,
            dynamo=False,
        )


def run_torch(model, x: dict, order) -> list[np.ndarray]:
    with torch.no_grad():
        y = model(*[torch.from_numpy(x[n]) for n in order])
    if isinstance(y, torch.Tensor):
        y = (y,)
    return [t.numpy() for t in y]


def verify(path: str, model, cases: list[dict], order, outputs) -> float:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    worst = 0.0
    for x in cases:
        ref = run_torch(model, x, order)
        got = sess.run(outputs, {n: x[n] for n in order})
        for r, g in zip(ref, got):
            assert r.shape == g.shape, (r.shape, g.shape)
            assert np.isfinite(g).all(), "non-finite ORT output"
            worst = max(worst, float(np.abs(r - g).max()))
    return worst


def ifst_cases(rng):
    return [
        ifst_inputs([128], 128, rng),
        ifst_inputs([200, 17, 256], 256, rng),
        ifst_inputs([1, 300, 512, 77], 512, rng),
        ifst_inputs([900] + [400] * 4, 1024, rng),
        ifst_inputs([2048], 2048, rng),
    ]


def mdc_cases(rng):
    return [
        mdcnet_inputs([64], [16], rng),
        mdcnet_inputs([128, 40], [60, 3], rng),
        mdcnet_inputs([500, 256, 90], [200, 120, 1], rng, v2_pad=512),
        mdcnet_inputs([1024, 700], [512, 300], rng),
    ]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "models"))
    ap.add_argument("--weights-ifst")
    ap.add_argument("--weights-mdcnet")
    ap.add_argument("--from-onnx", action="append", metavar="FILE.onnx",
                    help="take a model's config and weights from an exported file (repeat for both)")  # fmt: skip
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    ifst, mdc = build(SEED, a.weights_ifst, a.weights_mdcnet, a.from_onnx)
    rng = np.random.default_rng(SEED)

    p_ifst = os.path.join(a.out, "ifst.onnx")
    export_one(ifst, ifst_inputs([100, 60], 128, rng), IFST_INPUT_ORDER, IFST_OUTPUTS, ifst_dynamic_axes(), p_ifst)
    stamp(p_ifst, "ifst", ifst.weights, hparams(ifst))
    err = verify(p_ifst, ifst, ifst_cases(rng), IFST_INPUT_ORDER, IFST_OUTPUTS)
    print(f"ifst.onnx: {os.path.getsize(p_ifst)} bytes, max |torch - ort| = {err:.2e}")
    assert err < 1e-4

    p_mdc = os.path.join(a.out, "mdcnet.onnx")
    export_one(mdc, mdcnet_inputs([120, 50], [40, 10], rng), MDC_INPUT_ORDER, MDC_OUTPUTS, mdc_dynamic_axes(), p_mdc)
    stamp(p_mdc, "mdcnet", mdc.weights, hparams(mdc))
    err = verify(p_mdc, mdc, mdc_cases(rng), MDC_INPUT_ORDER, MDC_OUTPUTS)
    print(f"mdcnet.onnx: {os.path.getsize(p_mdc)} bytes, max |torch - ort| = {err:.2e}")
    assert err < 1e-4
    print(json.dumps({"opset": OPSET, "torch": torch.__version__, "onnx": onnx.__version__, "ort": ort.__version__}))


if __name__ == "__main__":
    main()

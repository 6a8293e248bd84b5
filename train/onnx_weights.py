"""Rebuild the PyTorch modules from an exported .onnx file (the shipped weights' only copy).

    from onnx_weights import load_from_onnx
    model = load_from_onnx("models/ifst.onnx")       # IFST or MDCNet, eval mode, trained weights

The trained checkpoints are not kept (`train/checkpoints/` is gitignored); the
committed .onnx files hold the weights as initializers and the config in the
metadata (`wysiwyd.hparams`, training facts under "training").

- Files written by the current `export.py` keep every parameter as an
  initializer named by its state_dict key (export without constant folding;
  ORT folds the Linear transposes and weight concatenations when it loads
  the file), so loading is a lookup by name.
- The files exported before the graph rewrite (folded export) keep biases
  and LayerNorm gains under their names but turn each `nn.Linear` weight into
  its transpose under a generated name (`onnx::MatMul_552`). Those are mapped
  by exporting the forward code of that commit (`LEGACY_COMMIT`, read from
  git) once with distinct values in every parameter and matching each
  initializer to the parameter it equals, directly or transposed; the file
  must then have the same generated names and shapes. The state_dict layout
  did not change in the rewrite, so the values load into the current modules.

Whatever the mapping, `check()` is the proof: torch(loaded) against ORT(file).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import warnings

import numpy as np
import onnx
import torch
from onnx import numpy_helper

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from wysiwyd_models import IFST, IFSTConfig, MDCNet, MDCNetConfig  # noqa: E402


def read_meta(path: str) -> tuple[str, dict, dict | None, dict[str, str]]:
    """(model kind, config dict, training facts or None, all metadata) of an exported file."""
    m = onnx.load(path, load_external_data=False)
    meta = {p.key: p.value for p in m.metadata_props}
    kind = meta.get("wysiwyd.model")
    if kind not in ("ifst", "mdcnet"):
        raise ValueError(f"{path}: metadata wysiwyd.model = {kind!r}")
    h = json.loads(meta["wysiwyd.hparams"])
    facts = h.pop("training", None)
    return kind, h, facts, meta


def build(kind: str, cfg: dict):
    """The current code's module for `kind` with config `cfg` (random init)."""
    return IFST(IFSTConfig(**cfg)) if kind == "ifst" else MDCNet(MDCNetConfig(**cfg))


# The commit whose forward code exported the wysiwyd-v1 files shipped until the
# graph rewrite (models/*.onnx at 50e3206): their Linear weights sit under
# generated names, which only an export of that same code can map.
LEGACY_COMMIT = "50e3206"


def _legacy_package(commit: str, tmp: str):
    """`train/wysiwyd_models` as it was at `commit`, imported as its own package."""
    import importlib  # noqa: PLC0415
    import subprocess  # noqa: PLC0415

    root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    name = f"wysiwyd_models_{commit}"
    pkg = os.path.join(tmp, name)
    os.makedirs(pkg)
    files = subprocess.run(["git", "-C", root, "ls-tree", "--name-only", commit, "train/wysiwyd_models/"],
                           check=True, capture_output=True, text=True).stdout.split()  # fmt: skip
    for f in files:
        src = subprocess.run(["git", "-C", root, "show", f"{commit}:{f}"], check=True, capture_output=True).stdout
        with open(os.path.join(pkg, os.path.basename(f)), "wb") as fh:
            fh.write(src)
    sys.path.insert(0, tmp)
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(tmp)


def _probe_names(model: torch.nn.Module, kind: str, tmp: str) -> dict[str, tuple[str, bool]]:
    """initializer name -> (state_dict key, transposed) for an export of `model`'s forward code."""
    import export  # noqa: PLC0415 - export imports this module's package too
    from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs  # noqa: PLC0415

    g = torch.Generator().manual_seed(0)
    sd = model.state_dict()
    probe = {k: torch.rand(v.shape, generator=g) + 1.0 + 2.0 * i for i, (k, v) in enumerate(sd.items())}
    model.load_state_dict(probe)
    model.eval()
    rng = np.random.default_rng(0)
    p = os.path.join(tmp, f"probe_{kind}.onnx")
    if kind == "ifst":
        export.export_one(model, ifst_inputs([100, 60], 128, rng), IFST_INPUT_ORDER, export.IFST_OUTPUTS,
                          export.ifst_dynamic_axes(), p, fold=True)  # fmt: skip
    else:
        export.export_one(model, mdcnet_inputs([120, 50], [40, 10], rng), MDC_INPUT_ORDER, export.MDC_OUTPUTS,
                          export.mdc_dynamic_axes(), p, fold=True)  # fmt: skip
    inits = {i.name: numpy_helper.to_array(i) for i in onnx.load(p).graph.initializer}
    out: dict[str, tuple[str, bool]] = {}
    for name, arr in inits.items():
        hits = []
        for k, v in probe.items():
            v = v.numpy()
            if arr.shape == v.shape and np.array_equal(arr, v):
                hits.append((k, False))
            elif v.ndim == 2 and arr.shape == v.T.shape and np.array_equal(arr, v.T):
                hits.append((k, True))
        if len(hits) == 1:
            out[name] = hits[0]
        elif len(hits) > 1:
            raise ValueError(f"initializer {name} matches several parameters: {hits}")
        # no hit: a constant of the graph, not a parameter
    return out


def load_from_onnx(path: str, legacy_commit: str = LEGACY_COMMIT):
    """The torch module (current forward code) whose parameters are the file's initializers, eval mode.

    Files exported by the current `export.py` name every initializer by its
    state_dict key (`do_constant_folding=False`; ORT folds the transposes at
    load), so loading is a lookup. Older files are mapped through a probe
    export of the forward code at `legacy_commit` (see the module doc). Sets
    `model.facts` (training facts from the metadata) and `model.weights`
    (`wysiwyd.weights`); `model.weight_source` says which way was used.
    """
    kind, cfg, facts, meta = read_meta(path)
    inits = {i.name: numpy_helper.to_array(i) for i in onnx.load(path).graph.initializer}
    model = build(kind, cfg).eval()
    sd = model.state_dict()
    if all(k in inits and tuple(inits[k].shape) == tuple(v.shape) for k, v in sd.items()):
        names = {k: (k, False) for k in sd}
        model.weight_source = "initializers by name"
    else:
        with tempfile.TemporaryDirectory() as tmp:
            old = _legacy_package(legacy_commit, tmp)
            ref = old.IFST(old.IFSTConfig(**cfg)) if kind == "ifst" else old.MDCNet(old.MDCNetConfig(**cfg))
            if list(ref.state_dict()) != list(sd):
                raise ValueError(f"state_dict keys of {legacy_commit}'s {kind} differ from the current code's")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                names = _probe_names(ref, kind, tmp)
        model.weight_source = f"initializers mapped through a probe export of {legacy_commit}'s forward code"
    seen: dict[str, str] = {}
    for name, (key, transposed) in names.items():
        if name not in inits:
            raise ValueError(f"{path}: initializer {name} (= {key}) missing: exported by other forward code?")
        a = inits[name].T if transposed else inits[name]
        if tuple(a.shape) != tuple(sd[key].shape):
            raise ValueError(f"{path}: {name} has shape {a.shape}, {key} wants {tuple(sd[key].shape)}")
        sd[key] = torch.from_numpy(np.array(a, dtype=np.float32, copy=True))
        seen[key] = name
    missing = [k for k in sd if k not in seen]
    if missing:
        raise ValueError(f"{path}: no initializer for {missing}")
    model.load_state_dict(sd)
    model.facts = facts
    model.weights = meta.get("wysiwyd.weights", "untrained")
    return model


def check(path: str, model, cases: list[dict]) -> float:
    """max |torch(model) - ORT(path)| over `cases` (dicts of contract inputs)."""
    import export  # noqa: PLC0415
    from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER  # noqa: PLC0415

    kind = "ifst" if isinstance(model, IFST) else "mdcnet"
    order = IFST_INPUT_ORDER if kind == "ifst" else MDC_INPUT_ORDER
    outputs = export.IFST_OUTPUTS if kind == "ifst" else export.MDC_OUTPUTS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return export.verify(path, model, cases, order, outputs)

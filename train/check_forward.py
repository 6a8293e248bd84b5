"""The current forward code against the forward code of an earlier commit, same weights.

    /root/.venvs/torch/bin/python train/check_forward.py [--commit 50e3206]

For the shipped configs and a few others that exercise every option (full
attention, 2 heads, cross-attention to the coarse stage, `base = upsampled`,
no offset direction, KDE attention at two stages, more intra layers), both
versions get the same random weights (heads not zero) and contract-valid
inputs; prints max |old - new| per config and fails above 2e-5. Used to show
that a rewrite of the forward code (issue 10) kept the maths.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import onnx_weights  # noqa: E402
from wysiwyd_models import IFST, IFSTConfig, MDCNet, MDCNetConfig  # noqa: E402
from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs  # noqa: E402

CONFIGS = [
    ("ifst", {}),
    ("ifst", {"max_keys": 0, "heads": 2}),
    ("ifst", {"max_keys": 64, "llr_layers": 2}),
    ("mdcnet", {}),
    ("mdcnet", {"global_mode": ["self", "coarse", "none"], "base": "upsampled", "rel_dir": False,
                "kde_att": [True, True, False], "intra_layers": [2, 1, 0], "intra_ffn_mult": 2,
                "gnn_layers": 2, "global_heads": 2}),  # fmt: skip
    ("mdcnet", {"knn_used": [16, 8, 8], "global_mode": ["self", "self", "coarse"]}),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--commit", default=onnx_weights.LEGACY_COMMIT)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        old = onnx_weights._legacy_package(a.commit, tmp)
        for kind, cfg in CONFIGS:
            torch.manual_seed(1)
            if kind == "ifst":
                ma, mb = old.IFST(old.IFSTConfig(**cfg)), IFST(IFSTConfig(**cfg))
                x, order = ifst_inputs([300, 17, 256], 512, rng), IFST_INPUT_ORDER
            else:
                ma, mb = old.MDCNet(old.MDCNetConfig(**cfg)), MDCNet(MDCNetConfig(**cfg))
                x, order = mdcnet_inputs([200, 64, 90], [120, 30, 1], rng, v2_pad=256), MDC_INPUT_ORDER
            sd = {k: torch.randn_like(v) * 0.5 for k, v in ma.state_dict().items()}
            ma.load_state_dict(sd)
            mb.load_state_dict(sd)
            with torch.no_grad():
                ya = ma.eval()(*[torch.from_numpy(x[n]) for n in order])
                yb = mb.eval()(*[torch.from_numpy(x[n]) for n in order])
            ya, yb = (ya,) if torch.is_tensor(ya) else ya, (yb,) if torch.is_tensor(yb) else yb
            err = max(float((p - q).abs().max()) for p, q in zip(ya, yb))
            worst = max(worst, err)
            print(f"{kind:6} {cfg}: max |old - new| = {err:.2e}")
    print(f"worst {worst:.2e}")
    assert worst < 2e-5


if __name__ == "__main__":
    main()

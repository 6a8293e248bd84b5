"""Parameter counts and matmul FLOPs per instance (torch FlopCounterMode: Linear/MatMul only;
elementwise ops, gathers and norms are not counted, and on 2 CPU cores they are most of the time).

    /root/.venvs/torch/bin/python train/model_stats.py
"""

from __future__ import annotations

import os
import sys

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export  # noqa: E402
from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs  # noqa: E402


def flops(model, x, order):
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        model(*[torch.from_numpy(x[n]) for n in order])
    return fc.get_total_flops()


def main():
    ifst, mdc = export.build(export.SEED)
    rng = np.random.default_rng(3)
    print(f"ifst params {sum(p.numel() for p in ifst.parameters())}")
    print(f"mdcnet params {sum(p.numel() for p in mdc.parameters())}")
    for p in (128, 256, 512, 1024, 2048):
        print(f"ifst P={p}: {flops(ifst, ifst_inputs([p], p, rng), IFST_INPUT_ORDER) / 1e6:.1f} MFLOP/instance")
    for v in (64, 128, 256, 512, 1024):
        x = mdcnet_inputs([v], [200], rng)
        print(f"mdcnet V2={v} T={x['lidar_uv'].shape[1]}: {flops(mdc, x, MDC_INPUT_ORDER) / 1e6:.1f} MFLOP/instance")


if __name__ == "__main__":
    main()

"""PyTorch definitions of the two learned models of WYSIWYD (contract `wysiwyd-v1`).

Only `export.py` turns them into ONNX; the Rust service never imports torch.
"""

from .ifst import IFST, IFSTConfig
from .mdcnet import MDCNet, MDCNetConfig

CONTRACT = "wysiwyd-v1"

__all__ = ["IFST", "IFSTConfig", "MDCNet", "MDCNetConfig", "CONTRACT"]

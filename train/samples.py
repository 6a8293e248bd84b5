"""Reader for the sample folders `wysiwyd export-samples` writes (format `wysiwyd-samples/1`).

A folder holds `index.json` and one raw little-endian array per field; items are
concatenated along the first axis and `*_offset` (int64, items + 1) says where
each starts. This module only pads items into contract-shaped batches; every
feature was computed by the Rust service's own preprocessing. Layout:
train/README.md.
"""

from __future__ import annotations

import json
import os

import numpy as np

FORMAT = "wysiwyd-samples/1"
DTYPES = {"f32": np.float32, "i32": np.int32, "i64": np.int64, "u8": np.uint8}

IFST_INPUTS = ["xyz", "uv", "bin", "nbr", "valid", "prior"]
MDC_INPUTS = [
    "lidar_uv", "lidar_depth", "lidar_kde", "lidar_valid",
    "v0_uv", "v0_valid", "v0_knn", "v0_nbr", "v0_nbr_valid",
    "v1_uv", "v1_valid", "v1_knn", "v1_nbr", "v1_nbr_valid", "v1_up", "v1_up_w",
    "v2_uv", "v2_valid", "v2_knn", "v2_nbr", "v2_nbr_valid", "v2_up", "v2_up_w",
]  # fmt: skip


class Samples:
    """All arrays of one folder, in memory."""

    def __init__(self, folder: str):
        with open(os.path.join(folder, "index.json")) as f:
            self.index = json.load(f)
        if self.index.get("format") != FORMAT:
            raise ValueError(f"{folder}: format {self.index.get('format')!r}, expected {FORMAT!r}")
        self.folder = folder
        self.a: dict[str, np.ndarray] = {}
        for name, info in self.index["arrays"].items():
            arr = np.fromfile(os.path.join(folder, info["file"]), dtype=DTYPES[info["dtype"]])
            self.a[name] = arr.reshape(info["shape"])
        cols = self.index["columns"]
        self.ifst_meta = {c: self.a["ifst_meta"][:, i] for i, c in enumerate(cols["ifst_meta"])}
        self.mdc_meta = {c: self.a["mdc_meta"][:, i] for i, c in enumerate(cols["mdc_meta"])}
        self.mdc_scalar = {c: self.a["mdc_scalar"][:, i] for i, c in enumerate(cols["mdc_scalar"])}
        self.n_ifst = len(self.a["ifst_offset"]) - 1
        self.n_mdc = len(self.a["lidar_offset"]) - 1

    # ---- IFST -------------------------------------------------------------

    def ifst_len(self, i: int) -> int:
        o = self.a["ifst_offset"]
        return int(o[i + 1] - o[i])

    def ifst_batch(self, items) -> dict[str, np.ndarray]:
        """Contract inputs [B, P, ...] padded to the longest item (as the service pads), plus `label`."""
        a, o = self.a, self.a["ifst_offset"]
        lens = [int(o[i + 1] - o[i]) for i in items]
        b, p = len(items), max(max(lens), 1)
        out = {
            "xyz": np.zeros((b, p, 3), np.float32),
            "uv": np.zeros((b, p, 2), np.float32),
            "bin": np.zeros((b, p), np.int64),
            "nbr": np.zeros((b, p, 16), np.int64),
            "valid": np.zeros((b, p), np.float32),
            "prior": a["ifst_prior"][list(items)].astype(np.float32),
            "label": np.zeros((b, p), np.float32),
        }
        for r, (i, n) in enumerate(zip(items, lens)):
            s = slice(o[i], o[i + 1])
            out["xyz"][r, :n] = a["ifst_xyz"][s]
            out["uv"][r, :n] = a["ifst_uv"][s]
            out["bin"][r, :n] = a["ifst_bin"][s]
            out["nbr"][r, :n] = a["ifst_nbr"][s]
            out["valid"][r, :n] = 1.0
            out["label"][r, :n] = a["ifst_label"][s]
        return out

    # ---- MDCNet -----------------------------------------------------------

    def mdc_sizes(self, j: int) -> tuple[int, int, int, int]:
        """(T, V0, V1, V2) of mesh item j."""
        a = self.a
        t = int(a["lidar_offset"][j + 1] - a["lidar_offset"][j])
        v = [int(a[f"v{k}_offset"][j + 1] - a[f"v{k}_offset"][j]) for k in range(3)]
        return (t, *v)

    def mdc_batch(self, items) -> dict[str, np.ndarray]:
        """The 23 contract inputs padded to the batch maxima, plus per stage
        `v{k}_target`, `v{k}_tvalid`, `v{k}_pix`, `v{k}_boundary`, and
        `v2_nearest_z`, `z_ref`, `intr` [B, 4]."""
        a = self.a
        items = list(items)
        sizes = [self.mdc_sizes(j) for j in items]
        b = len(items)
        T = max(s[0] for s in sizes)
        V = [max(s[k + 1] for s in sizes) for k in range(3)]
        V[2] = max(V[2], 1)
        out = {
            "lidar_uv": np.zeros((b, T, 2), np.float32),
            "lidar_depth": np.zeros((b, T), np.float32),
            "lidar_kde": np.zeros((b, T), np.float32),
            "lidar_valid": np.zeros((b, T), np.float32),
            "v2_nearest_z": np.zeros((b, V[2]), np.float32),
        }
        for k in range(3):
            v = V[k]
            out[f"v{k}_uv"] = np.zeros((b, v, 2), np.float32)
            out[f"v{k}_valid"] = np.zeros((b, v), np.float32)
            out[f"v{k}_knn"] = np.zeros((b, v, 16), np.int64)
            out[f"v{k}_nbr"] = np.zeros((b, v, 8), np.int64)
            out[f"v{k}_nbr_valid"] = np.zeros((b, v, 8), np.float32)
            if k:
                out[f"v{k}_up"] = np.zeros((b, v, 4), np.int64)
                out[f"v{k}_up_w"] = np.zeros((b, v, 4), np.float32)
            out[f"v{k}_target"] = np.zeros((b, v), np.float32)
            out[f"v{k}_tvalid"] = np.zeros((b, v), np.float32)
            out[f"v{k}_pix"] = np.zeros((b, v, 2), np.float32)
            out[f"v{k}_boundary"] = np.zeros((b, v), np.float32)
        for r, (j, sz) in enumerate(zip(items, sizes)):
            lo = a["lidar_offset"]
            s, t = slice(lo[j], lo[j + 1]), sz[0]
            out["lidar_uv"][r, :t] = a["lidar_uv"][s]
            out["lidar_depth"][r, :t] = a["lidar_depth"][s]
            out["lidar_kde"][r, :t] = a["lidar_kde"][s]
            out["lidar_valid"][r, :t] = 1.0
            for k in range(3):
                vo = a[f"v{k}_offset"]
                s, n = slice(vo[j], vo[j + 1]), sz[k + 1]
                out[f"v{k}_uv"][r, :n] = a[f"v{k}_uv"][s]
                out[f"v{k}_valid"][r, :n] = 1.0
                out[f"v{k}_knn"][r, :n] = a[f"v{k}_knn"][s]
                out[f"v{k}_nbr"][r, :n] = a[f"v{k}_nbr"][s]
                out[f"v{k}_nbr_valid"][r, :n] = a[f"v{k}_nbr_valid"][s]
                if k:
                    out[f"v{k}_up"][r, :n] = a[f"v{k}_up"][s]
                    out[f"v{k}_up_w"][r, :n] = a[f"v{k}_up_w"][s]
                out[f"v{k}_target"][r, :n] = a[f"v{k}_target"][s]
                out[f"v{k}_tvalid"][r, :n] = a[f"v{k}_target_valid"][s]
                out[f"v{k}_pix"][r, :n] = a[f"v{k}_pix"][s]
                out[f"v{k}_boundary"][r, :n] = a[f"v{k}_boundary"][s]
                if k == 2:
                    out["v2_nearest_z"][r, :n] = a["v2_nearest_z"][s]
        sc = self.mdc_scalar
        out["z_ref"] = np.array([sc["z_ref"][j] for j in items], np.float32)
        out["intr"] = np.stack([np.array([sc[c][j] for c in ("fx", "fy", "cx", "cy")], np.float32) for j in items])
        return out


def bucket_of(n: int, buckets) -> int:
    for b in buckets:
        if b >= n:
            return b
    return n


def service_batches(lengths, buckets, max_cost: int = 8192):
    """How the Rust batcher groups one frame's items: per smallest bucket >= cost,
    at most max(1, max_cost // bucket) items per batch, in submission order."""
    groups: dict[int, list[int]] = {}
    for i, n in enumerate(lengths):
        groups.setdefault(bucket_of(n, buckets), []).append(i)
    out = []
    for bk in sorted(groups):
        cap = max(1, max_cost // bk)
        g = groups[bk]
        out += [(bk, g[s : s + cap]) for s in range(0, len(g), cap)]
    return out

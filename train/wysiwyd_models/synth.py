"""Contract-valid random inputs (numpy) for export checks, golden files and benchmarks.

This is NOT the preprocessing the service uses (that is Rust, and training
reads `wysiwyd export-samples`); it only builds tensors with the structure the
contract promises: valid index ranges, sorted neighbours, nested lattice
vertex sets, padding rows with valid = 0, index 0 and zeros elsewhere.
"""

from __future__ import annotations

import numpy as np

IFST_BINS = 8
IFST_NEIGHBOURS = 16
MDC_KNN = 16
MDC_NBR = 8
MDC_UP = 4
KDE_BANDWIDTH_M = 0.3


def _knn(query: np.ndarray, ref: np.ndarray, k: int) -> np.ndarray:
    d = ((query[:, None, :] - ref[None, :, :]) ** 2).sum(-1)
    order = np.argsort(d, axis=1, kind="stable")[:, :k]
    if order.shape[1] < k:  # fewer than k exist: repeat the last (farthest) one
        pad = np.repeat(order[:, -1:], k - order.shape[1], axis=1)
        order = np.concatenate([order, pad], axis=1)
    return order


def _kde(z: np.ndarray, h: float = KDE_BANDWIDTH_M) -> np.ndarray:
    u = (z[:, None] - z[None, :]) / h
    return np.exp(-0.5 * u * u).sum(1) / (len(z) * h * np.sqrt(2 * np.pi))


def ifst_inputs(lengths: list[int], p: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    b = len(lengths)
    out = {
        "xyz": np.zeros((b, p, 3), np.float32),
        "uv": np.zeros((b, p, 2), np.float32),
        "bin": np.zeros((b, p), np.int64),
        "nbr": np.zeros((b, p, IFST_NEIGHBOURS), np.int64),
        "valid": np.zeros((b, p), np.float32),
        "prior": np.zeros((b, 4), np.float32),
    }
    for i, n in enumerate(lengths):
        assert 1 <= n <= p
        n_fg = max(1, int(n * 0.7))
        fg = rng.normal(0, 0.8, (n_fg, 3)) + np.array([0, 0, 15.0])
        bg = rng.normal(0, 3.0, (n - n_fg, 3)) + np.array([0, 0, 25.0])
        pts = np.concatenate([fg, bg])
        xyz = np.clip((pts - np.median(pts, axis=0)) / 8.0, -2, 2)
        z = pts[:, 2]
        # equal-count depth bins: a stand-in for Algorithm 1 (Rust computes the real ones)
        ranks = np.argsort(np.argsort(z, kind="stable"), kind="stable")
        bins = np.minimum(ranks * IFST_BINS // n, IFST_BINS - 1)
        out["xyz"][i, :n] = xyz
        out["uv"][i, :n] = rng.uniform(-1, 1, (n, 2))
        out["bin"][i, :n] = bins
        out["nbr"][i, :n] = _knn(xyz, xyz, IFST_NEIGHBOURS)
        out["valid"][i, :n] = 1
        w, h = rng.uniform(20, 300, 2)
        out["prior"][i] = [np.log1p(w * h * 0.7) / 10, w / 1242, h / 375, np.median(z) / 80]
    return out


def _lattice(n_target: int, rng: np.random.Generator):
    """Ellipse mask sampled on a stride-g grid: the (i, j) lattice coords of V2, row-major by (j, i)."""
    for _ in range(100):
        a = rng.uniform(4, 40)
        bb = rng.uniform(4, 40)
        jj, ii = np.mgrid[0 : int(2 * bb) + 1, 0 : int(2 * a) + 1]
        inside = ((ii - a) / a) ** 2 + ((jj - bb) / bb) ** 2 <= 1.0
        coords = np.stack([ii[inside], jj[inside]], 1)
        if len(coords) >= n_target:
            break
    # keep the first n_target rows (row-major), still a valid connected-ish mask shape
    coords = coords[:n_target]
    return coords, a, bb


def _stage_nbr(coords: np.ndarray, offsets: list[tuple[int, int]]):
    lut = {(int(i), int(j)): n for n, (i, j) in enumerate(coords)}
    nbr = np.zeros((len(coords), MDC_NBR), np.int64)
    val = np.zeros((len(coords), MDC_NBR), np.float32)
    for n, (i, j) in enumerate(coords):
        for s, (di, dj) in enumerate(offsets):
            m = lut.get((int(i + di), int(j + dj)))
            nbr[n, s] = n if m is None else m
            val[n, s] = 0.0 if m is None else 1.0
    return nbr, val


def _stage_up(coords: np.ndarray, prev: np.ndarray, offsets: list[tuple[int, int]]):
    lut = {(int(i), int(j)): n for n, (i, j) in enumerate(prev)}
    up = np.zeros((len(coords), MDC_UP), np.int64)
    w = np.zeros((len(coords), MDC_UP), np.float32)
    for n, (i, j) in enumerate(coords):
        me = lut.get((int(i), int(j)))
        if me is not None:
            up[n, :] = me
            w[n, 0] = 1.0
            continue
        found = [lut[(int(i + di), int(j + dj))] for di, dj in offsets if (int(i + di), int(j + dj)) in lut]
        if not found:  # isolated: nearest coarser vertex
            found = [int(np.argmin(((prev - np.array([i, j])) ** 2).sum(1)))]
        up[n, : len(found)] = found
        up[n, len(found) :] = found[0]
        w[n, : len(found)] = 1.0 / len(found)
    return up, w


GRID8 = [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)]


def mdcnet_instance(n_v2: int, n_lidar: int, rng: np.random.Generator):
    coords2, a, bb = _lattice(n_v2, rng)
    g = 2.0  # pixel stride, only used for the uv normalisation
    i, j = coords2[:, 0], coords2[:, 1]
    in1 = (i + j) % 2 == 0
    coords1 = coords2[in1]
    in0 = (coords1[:, 0] % 2 == 0) & (coords1[:, 1] % 2 == 0)
    coords0 = coords1[in0]
    if len(coords0) == 0:  # tiny masks: keep at least one vertex per stage
        coords0 = coords1[:1]
    px = lambda c: c.astype(np.float64) * g  # noqa: E731
    allpx = px(coords2)
    cx, cy = (allpx[:, 0].min() + allpx[:, 0].max()) / 2, (allpx[:, 1].min() + allpx[:, 1].max()) / 2
    s = max(np.ptp(allpx[:, 0]) + 1, np.ptp(allpx[:, 1]) + 1) / 2
    norm = lambda p: ((p - np.array([cx, cy])) / s).astype(np.float32)  # noqa: E731
    # lidar: random mask pixels, depth a tilted plane + noise
    sel = rng.choice(len(allpx), size=min(n_lidar, len(allpx)), replace=False)
    lpx = allpx[sel] + rng.uniform(-0.5, 0.5, (len(sel), 2))
    z = 20 + 0.02 * lpx[:, 0] - 0.03 * lpx[:, 1] + rng.normal(0, 0.1, len(sel))
    zref = np.median(z)
    kde = _kde(z)
    lidar = {
        "uv": norm(lpx),
        "depth": np.clip((z - zref) / 2.0, -4, 4).astype(np.float32),
        "kde": (kde / kde.max()).astype(np.float32),
    }
    stages = []
    nbr_offsets = [
        [(2 * di, 2 * dj) for di, dj in GRID8],
        [(-1, -1), (1, -1), (-1, 1), (1, 1), (-2, 0), (2, 0), (0, -2), (0, 2)],
        GRID8,
    ]
    up_offsets = [None, [(-1, -1), (1, -1), (-1, 1), (1, 1)], [(0, -1), (-1, 0), (1, 0), (0, 1)]]
    levels = [coords0, coords1, coords2]
    for k, c in enumerate(levels):
        uvk = norm(px(c))
        st = {"uv": uvk, "knn": _knn(uvk, lidar["uv"], MDC_KNN)}
        st["nbr"], st["nbr_valid"] = _stage_nbr(c, nbr_offsets[k])
        if k > 0:
            st["up"], st["up_w"] = _stage_up(c, levels[k - 1], up_offsets[k])
        stages.append(st)
    return lidar, stages


def mdcnet_inputs(v2_lengths: list[int], t_lengths: list[int], rng: np.random.Generator, v2_pad: int | None = None):
    insts = [mdcnet_instance(n, t, rng) for n, t in zip(v2_lengths, t_lengths)]
    b = len(insts)
    T = max(len(x[0]["depth"]) for x in insts)
    vmax = [max(len(x[1][k]["uv"]) for x in insts) for k in range(3)]
    if v2_pad is not None:
        vmax[2] = max(vmax[2], v2_pad)
    out = {
        "lidar_uv": np.zeros((b, T, 2), np.float32),
        "lidar_depth": np.zeros((b, T), np.float32),
        "lidar_kde": np.zeros((b, T), np.float32),
        "lidar_valid": np.zeros((b, T), np.float32),
    }
    for k in range(3):
        v = vmax[k]
        out[f"v{k}_uv"] = np.zeros((b, v, 2), np.float32)
        out[f"v{k}_valid"] = np.zeros((b, v), np.float32)
        out[f"v{k}_knn"] = np.zeros((b, v, MDC_KNN), np.int64)
        out[f"v{k}_nbr"] = np.zeros((b, v, MDC_NBR), np.int64)
        out[f"v{k}_nbr_valid"] = np.zeros((b, v, MDC_NBR), np.float32)
        if k > 0:
            out[f"v{k}_up"] = np.zeros((b, v, MDC_UP), np.int64)
            out[f"v{k}_up_w"] = np.zeros((b, v, MDC_UP), np.float32)
    for bi, (lidar, stages) in enumerate(insts):
        t = len(lidar["depth"])
        out["lidar_uv"][bi, :t] = lidar["uv"]
        out["lidar_depth"][bi, :t] = lidar["depth"]
        out["lidar_kde"][bi, :t] = lidar["kde"]
        out["lidar_valid"][bi, :t] = 1
        for k, st in enumerate(stages):
            n = len(st["uv"])
            out[f"v{k}_uv"][bi, :n] = st["uv"]
            out[f"v{k}_valid"][bi, :n] = 1
            for key in ("knn", "nbr", "nbr_valid", "up", "up_w"):
                if key in st:
                    out[f"v{k}_{key}"][bi, :n] = st[key]
    return out


MDC_INPUT_ORDER = [
    "lidar_uv", "lidar_depth", "lidar_kde", "lidar_valid",
    "v0_uv", "v0_valid", "v0_knn", "v0_nbr", "v0_nbr_valid",
    "v1_uv", "v1_valid", "v1_knn", "v1_nbr", "v1_nbr_valid", "v1_up", "v1_up_w",
    "v2_uv", "v2_valid", "v2_knn", "v2_nbr", "v2_nbr_valid", "v2_up", "v2_up_w",
]  # fmt: skip
IFST_INPUT_ORDER = ["xyz", "uv", "bin", "nbr", "valid", "prior"]

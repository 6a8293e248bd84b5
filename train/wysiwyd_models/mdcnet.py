"""MDCNet: Mesh Depth Completion Network (paper section IV-C, Fig. 4), 3 stages V0 -> V1 -> V2.

Inputs/outputs follow docs/model-contract.md (`mdcnet.onnx`). Every discrete
structure (k nearest lidar per vertex, lattice neighbours, up-sampling parents)
arrives as an index tensor; this graph only gathers and computes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from .common import (
    SigmoidSelfAttention,
    SoftmaxCrossAttention,
    flat_index,
    gather_rows,
    mlp,
    sinusoidal,
)

MDC_KNN = 16
MDC_NBR = 8
N_STAGES = 3


@dataclass
class MDCNetConfig:
    t: int = MDC_KNN  # nearest lidar points per vertex in the contract
    # neighbours used per stage (the first knn_used[k] of the sorted t); chunks
    # of `chunk` neighbours give eta = knn_used / chunk distance rings
    knn_used: list[int] = field(default_factory=lambda: [8, 8, 4])
    chunk: int = 4
    c: int = 8  # per-neighbour feature width (c of eq. 7)
    dims: list[int] = field(default_factory=lambda: [24, 16, 12])  # per-vertex width per stage
    kde_dim: int = 4  # width of the KDE attention projections (eq. 8)
    n_freq_depth: int = 4  # eq. 6 frequencies for lidar depth (scaled to [-1, 1])
    n_freq_kde: int = 3  # eq. 6 frequencies for the KDE density mu
    n_freq_uv: int = 4  # eq. 6 frequencies for the vertex pixel
    # intra-cluster transformer layers per stage (paper: 2 everywhere)
    intra_layers: list[int] = field(default_factory=lambda: [1, 0, 0])
    intra_ffn_mult: int = 0  # 0 = attention + residual + LN only
    global_heads: int = 1
    global_ffn_mult: int = 2
    # stage k's global block: "self" = sigmoid self-attention over the stage's own
    # vertices; "coarse" = softmax cross-attention to the final stage-0 features;
    # "none" = no global block at that stage.
    global_mode: list[str] = field(default_factory=lambda: ["self", "none", "none"])
    # eq. 9 layers per stage (an int: the same at every stage), residual every 2
    gnn_layers: int | list[int] = field(default_factory=lambda: [4, 2, 2])
    # per stage: run eq. 8's KDE-guided attention inside the chunks (the costliest
    # part of the aggregation after the intra-cluster layers)
    kde_att: list[bool] = field(default_factory=lambda: [True, False, False])
    rel_dir: bool = True  # feed (du, dv) beside the distance into the distance MLP
    # what the depth head of stages 1, 2 adds its residual to: "nearest" = the
    # vertex's nearest kept lidar depth (as stage 0; the up-sampled coarser depth
    # is then an input feature), "upsampled" = the up-sampled coarser depth
    base: str = "nearest"

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def neighbour_index(nbr, nbr_valid):
    """Flat row indices for eq. 9's neighbour sum; a missing neighbour points at an
    appended zero row, so the sum needs no mask multiply over [V, 8, D]."""
    b, v, _ = nbr.shape
    flat = flat_index(nbr, v)
    return torch.where(nbr_valid.reshape(-1) > 0.5, flat, torch.zeros_like(flat) + b * v)


class GraphConv(nn.Module):
    """Eq. 9: f'_i = (W0 f_i + b0 + sum_{j in N(i)} (W1 f_j + b1)) / (1 + |N(i)|)."""

    def __init__(self, dim: int):
        super().__init__()
        self.w0 = nn.Linear(dim, dim)
        self.w1 = nn.Linear(dim, dim)

    def forward(self, f, flat, inv_deg):
        b, v, d = f.shape
        table = torch.cat([self.w1(f).reshape(b * v, d), torch.zeros_like(f[0, :1])], dim=0)
        nb = table.index_select(0, flat).reshape(b, v, -1, d).sum(2)
        return (self.w0(f) + nb) * inv_deg


class GResBlock(nn.Module):
    """Two eq. 9 layers with a residual around them (the paper's 'residual every 2')."""

    def __init__(self, dim: int):
        super().__init__()
        self.g1 = GraphConv(dim)
        self.g2 = GraphConv(dim)

    def forward(self, f, flat, inv_deg):
        h = torch.relu(self.g1(f, flat, inv_deg))
        h = self.g2(h, flat, inv_deg)
        return torch.relu(f + h)


class LidarAggregation(nn.Module):
    """Eq. 7-8: distance-weighted depth features, eta chunks, intra-cluster self-attention,
    KDE-guided attention, max-pool per chunk, flatten + MLP.

    Cost shaping (see models/README.md): every per-lidar quantity a vertex needs
    (depth MLP output with padding zeroed, the lidar-pixel half of the distance
    MLP's first layer, the two KDE projections) is computed once per lidar point
    and fetched with one row gather; the per-(vertex, neighbour) work is then a
    handful of small ops. No mask is needed per neighbour: the contract's knn
    only names real lidar points whenever the instance has any, and an instance
    without lidar has all-zero depth features (finite output).
    """

    def __init__(self, cfg: MDCNetConfig, k: int):
        super().__init__()
        self.cfg = cfg
        c = cfg.c
        self.n_used = cfg.knn_used[k]
        self.use_kde = cfg.kde_att[k]
        self.eta = self.n_used // cfg.chunk
        self.depth_mlp = mlp([1 + 2 * cfg.n_freq_depth, c, c])
        # distance MLP layer 1 on (dist, du, dv) = w_d*dist + W_uv uv_j - W_uv uv_v + b (exact split)
        self.dist_w = nn.Parameter(torch.randn(c) * 0.5)
        self.dist_uv = nn.Linear(2, c, bias=False) if cfg.rel_dir else None
        self.dist_b = nn.Parameter(torch.zeros(c))
        self.dist_l2 = nn.Linear(c, c)
        self.intra = nn.ModuleList(
            [SigmoidSelfAttention(c, heads=1, ffn_mult=cfg.intra_ffn_mult) for _ in range(cfg.intra_layers[k])]
        )
        mu_in = 1 + 2 * cfg.n_freq_kde
        if self.use_kde:
            self.kde_a = mlp([mu_in, cfg.kde_dim, cfg.kde_dim])
            self.kde_b = mlp([mu_in, cfg.kde_dim, cfg.kde_dim])
            self.norm = nn.LayerNorm(c)
        self.kde_scale = cfg.kde_dim**-0.5
        self.out = mlp([self.eta * c, cfg.dims[k], cfg.dims[k]], last_act=True)

    def lidar_table(self, lidar_uv, lidar_depth, lidar_kde, lidar_valid):
        """Per lidar point: [depth feat (c) | W_uv uv (c) | uv (2) | kde_a (m) | kde_b (m)]."""
        cfg = self.cfg
        d = lidar_depth.unsqueeze(-1)
        demb = torch.cat([d, sinusoidal(d * 0.25, cfg.n_freq_depth)], dim=-1)
        k = lidar_kde.unsqueeze(-1)
        mu = torch.cat([k, sinusoidal(k, cfg.n_freq_kde)], dim=-1)
        parts = [self.depth_mlp(demb) * lidar_valid.unsqueeze(-1)]
        if self.dist_uv is not None:
            parts.append(self.dist_uv(lidar_uv))
        parts.append(lidar_uv)
        if self.use_kde:
            parts += [self.kde_a(mu) * self.kde_scale, self.kde_b(mu)]
        return torch.cat(parts, dim=-1)

    def forward(self, table, v_uv, knn):
        cfg = self.cfg
        c, m, ch = cfg.c, cfg.kde_dim, cfg.chunk
        if knn.shape[-1] != self.n_used:
            knn = knn[:, :, : self.n_used]
        b, v, t = knn.shape
        g = gather_rows(table, knn)  # [B,V,t,C]
        fd = g[..., :c]
        o = c
        bias = self.dist_b
        if self.dist_uv is not None:
            bias = (bias - self.dist_uv(v_uv)).unsqueeze(2)  # per vertex
            h = g[..., o : o + c] + bias
            o += c
        else:
            h = bias
        rel = g[..., o : o + 2] - v_uv.unsqueeze(2)
        o += 2
        dist = torch.sqrt((rel * rel).sum(-1, keepdim=True) + 1e-12)
        h = torch.relu(h + dist * self.dist_w)
        fb = fd * self.dist_l2(h)  # eq. 7
        # eta chunks of consecutive neighbours: knn is sorted by distance, so
        # chunk i is the i-th distance ring
        fb = fb.reshape(b * v * self.eta, ch, c)
        for layer in self.intra:
            fb = layer(fb)
        if self.use_kde:
            ka = g[..., o : o + m].reshape(b * v * self.eta, ch, m)
            kb = g[..., o + m : o + 2 * m].reshape(b * v * self.eta, ch, m)
            att = torch.sigmoid(torch.matmul(ka, kb.transpose(-1, -2)))  # eq. 8, [.., ch, ch]
            fb = self.norm(fb + torch.matmul(att, fb) * (1.0 / ch))  # kept residual
        pooled = fb.amax(1)  # max-pool within each chunk -> [B*V*eta, c]
        return self.out(pooled.reshape(b, v, self.eta * c))  # flatten + MLP -> [B,V,dim]


class Stage(nn.Module):
    def __init__(self, cfg: MDCNetConfig, k: int):
        super().__init__()
        self.cfg = cfg
        self.k = k
        d = cfg.dims[k]
        self.agg = LidarAggregation(cfg, k)
        uv_dim = 2 * 2 * cfg.n_freq_uv
        fuse_in = d + uv_dim + (cfg.dims[k - 1] + 1 if k > 0 else 0)
        self.fuse = nn.Sequential(nn.Linear(fuse_in, d), nn.LayerNorm(d), nn.ReLU())
        mode = cfg.global_mode[k]
        self.global_mode = mode
        if mode == "self":
            self.glob = SigmoidSelfAttention(d, cfg.global_heads, cfg.global_ffn_mult)
        elif mode == "coarse":
            self.glob = SoftmaxCrossAttention(d, cfg.dims[0], cfg.global_heads, cfg.global_ffn_mult)
        elif mode == "none":
            self.glob = None
        else:
            raise ValueError(f"global_mode[{k}] = {mode!r}")
        layers = cfg.gnn_layers if isinstance(cfg.gnn_layers, int) else cfg.gnn_layers[k]
        self.gnn = nn.ModuleList([GResBlock(d) for _ in range(layers // 2)])
        self.head = mlp([d, max(d // 2, 4), 1])
        # zero last layer: an untrained stage returns its baseline (nearest kept
        # lidar at stage 0, the up-sampled coarser depth after), so training
        # starts from the MVP-style estimate and learns residuals
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, table, lidar_depth, v_uv, v_valid, knn, nbr, nbr_valid, prev=None, up=None, up_w=None, coarse=None):
        agg = self.agg(table, v_uv, knn)
        parts = [agg, sinusoidal(v_uv, self.cfg.n_freq_uv)]
        if prev is not None:
            # graph up-sampling: weighted average of the coarser stage's features and depth
            pf, pdepth = prev
            up_all = (gather_rows(torch.cat([pf, pdepth.unsqueeze(-1)], dim=-1), up) * up_w.unsqueeze(-1)).sum(2)
            dp = self.cfg.dims[self.k - 1]
            if self.cfg.base == "upsampled":
                base = up_all[..., dp : dp + 1]
            else:
                base = gather_rows(lidar_depth.unsqueeze(-1), knn[:, :, :1])[:, :, 0]
                # the coarser depth enters relative to this baseline
                up_all = torch.cat([up_all[..., :dp], up_all[..., dp : dp + 1] - base], dim=-1)
            parts.append(up_all)
        else:
            # stage 0 starts from the nearest kept lidar point's depth (the MVP-style
            # baseline); the network learns the correction
            base = gather_rows(lidar_depth.unsqueeze(-1), knn[:, :, :1])[:, :, 0]
        f = self.fuse(torch.cat(parts, dim=-1))
        if self.global_mode == "self":
            f = self.glob(f, v_valid)
        elif self.global_mode == "coarse":
            cf, cvalid = coarse
            f = self.glob(f, cf, cvalid)
        flat = neighbour_index(nbr, nbr_valid)
        inv_deg = 1.0 / (1.0 + nbr_valid.sum(-1, keepdim=True))
        for blk in self.gnn:
            f = blk(f, flat, inv_deg)
        depth = (base + self.head(f))[..., 0] * v_valid
        return f, depth


class MDCNet(nn.Module):
    def __init__(self, cfg: MDCNetConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or MDCNetConfig()
        self.stages = nn.ModuleList([Stage(cfg, k) for k in range(N_STAGES)])

    def forward(
        self,
        lidar_uv, lidar_depth, lidar_kde, lidar_valid,
        v0_uv, v0_valid, v0_knn, v0_nbr, v0_nbr_valid,
        v1_uv, v1_valid, v1_knn, v1_nbr, v1_nbr_valid, v1_up, v1_up_w,
        v2_uv, v2_valid, v2_knn, v2_nbr, v2_nbr_valid, v2_up, v2_up_w,
    ):  # fmt: skip
        ups = [(None, None), (v1_up, v1_up_w), (v2_up, v2_up_w)]
        vs = [
            (v0_uv, v0_valid, v0_knn, v0_nbr, v0_nbr_valid),
            (v1_uv, v1_valid, v1_knn, v1_nbr, v1_nbr_valid),
            (v2_uv, v2_valid, v2_knn, v2_nbr, v2_nbr_valid),
        ]
        lidar_depth = lidar_depth * lidar_valid
        outs = []
        prev = None
        coarse = None
        for k, stage in enumerate(self.stages):
            table = stage.agg.lidar_table(lidar_uv, lidar_depth, lidar_kde, lidar_valid)
            f, depth = stage(table, lidar_depth, *vs[k], prev, *ups[k], coarse)
            if k == 0:
                coarse = (f, v0_valid)
            prev = (f, depth)
            outs.append(depth)
        return tuple(outs)

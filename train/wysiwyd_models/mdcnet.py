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
    block_diag,
    flat_rows,
    item_offsets,
    slot_mix,
    sum_slots,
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
    # vertex's lidar depth (`lidar_base`, as stage 0; the up-sampled coarser depth
    # is then an input feature), "upsampled" = the up-sampled coarser depth
    base: str = "nearest"
    # what "the vertex's lidar depth" is, at every stage: "nearest" = the nearest kept
    # point's depth (the MVP-style estimate); "interp" = a softmax-weighted mean of the
    # interp_k nearest kept depths, logits -interp_p * log(pixel distance) (inverse-
    # distance weighting; measured 24 % below `nearest` at 0-20 m on val, models/README.md)
    # plus, with interp_learned, a small MLP of (distance, du, dv, depth - nearest depth)
    # whose last layer starts at zero, so the untrained net is exactly the IDW estimate.
    lidar_base: str = "nearest"
    interp_k: int = 4
    interp_p: float = 2.0
    interp_learned: bool = True

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def neighbour_index(nbr, nbr_valid, offs):
    """[8, B*V] (slot-major, for `sum_slots`) indices for eq. 9's neighbour sum into a row
    table with one zero row in front (row 0): a missing neighbour points at it, so the sum
    needs no mask multiply over [8, V, D]."""
    idx = (flat_rows(nbr, offs, MDC_NBR) + 1) * (nbr_valid.reshape(-1, MDC_NBR) > 0.5).to(torch.int64)
    return idx.t()


class GraphConv(nn.Module):
    """Eq. 9: f'_i = (W0 f_i + b0 + sum_{j in N(i)} (W1 f_j + b1)) / (1 + |N(i)|)."""

    def __init__(self, dim: int):
        super().__init__()
        self.w0 = nn.Linear(dim, dim)
        self.w1 = nn.Linear(dim, dim)

    def forward(self, f, idx, inv_deg):
        """Rows: f [B*V, D], idx from `neighbour_index`, inv_deg [B*V, 1]."""
        table = torch.cat([f.new_zeros(1, self.w1.out_features), self.w1(f)], dim=0)
        return (self.w0(f) + sum_slots(table[idx])) * inv_deg


class GResBlock(nn.Module):
    """Two eq. 9 layers with a residual around them (the paper's 'residual every 2')."""

    def __init__(self, dim: int):
        super().__init__()
        self.g1 = GraphConv(dim)
        self.g2 = GraphConv(dim)

    def forward(self, f, idx, inv_deg):
        h = torch.relu(self.g1(f, idx, inv_deg))
        h = self.g2(h, idx, inv_deg)
        return torch.relu(f + h)


class LidarAggregation(nn.Module):
    """Eq. 7-8: distance-weighted depth features, eta chunks, intra-cluster self-attention,
    KDE-guided attention, max-pool per chunk, flatten + MLP.

    Cost shaping (see models/README.md): every per-lidar quantity a vertex needs
    (depth MLP output with padding zeroed, the lidar-pixel half of the distance
    MLP's first layer, the lidar pixel, the two KDE projections) is computed once
    per lidar point, for all three stages together (`MDCNet.lidar_tables`), and
    fetched with one row gather; the per-vertex terms (the vertex half of the
    distance layer, minus the vertex pixel) are one small Gemm added to the
    gathered rows in one Add, and one Split cuts the parts. No mask is needed
    per neighbour: the contract's knn only names real lidar points whenever the
    instance has any, and an instance without lidar has all-zero depth features
    (finite output).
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

    def widths(self) -> list[int]:
        """Column widths of this stage's lidar table: [depth feat | W_uv uv | uv | kde_a | kde_b]."""
        c, m = self.cfg.c, self.cfg.kde_dim
        return [c] + ([c] if self.dist_uv is not None else []) + [2] + ([m, m] if self.use_kde else [])

    def vertex_terms(self, v_uv2):
        """[B*V, C_table]: what each gathered row gets added: 0 | b - W_uv uv_v | -uv_v | 0 | 0."""
        c, w = self.cfg.c, self.widths()
        eye = -torch.eye(2, dtype=v_uv2.dtype)
        blocks = [torch.zeros(c, 2)]
        bias = [torch.zeros(c)]
        if self.dist_uv is not None:
            blocks.append(-self.dist_uv.weight)
            bias.append(self.dist_b)
        blocks.append(eye)
        bias.append(torch.zeros(2))
        if self.use_kde:
            blocks.append(torch.zeros(2 * self.cfg.kde_dim, 2))
            bias.append(torch.zeros(2 * self.cfg.kde_dim))
        weight, b = torch.cat(blocks, 0), torch.cat(bias, 0)
        assert weight.shape[0] == sum(w)
        return nn.functional.linear(v_uv2, weight, b)

    def forward(self, table, v_uv2, knn_flat):
        """table [B*T, C_table] (this stage's, from `MDCNet.lidar_tables`), v_uv2 [B*V, 2],
        knn_flat [B*V, n_used] flat lidar rows -> [B*V, dim]."""
        cfg = self.cfg
        c, m, ch, eta = cfg.c, cfg.kde_dim, cfg.chunk, self.eta
        ct = sum(self.widths())
        # eta chunks of consecutive neighbours: knn is sorted by distance, so chunk e
        # is the e-th distance ring. Slot-major layout [ch, (vertex, chunk), C]: the
        # within-chunk attention and the max-pool then work on whole slot planes.
        idx = knn_flat.reshape(-1, eta, ch).permute(2, 0, 1).reshape(ch, -1)  # [ch, B*V*eta]
        s = table[idx].reshape(ch, -1, eta, ct) + self.vertex_terms(v_uv2).reshape(1, -1, 1, ct)
        parts = list(s.reshape(ch, -1, ct).split(self.widths(), dim=-1))
        fd = parts.pop(0)
        h = parts.pop(0) if self.dist_uv is not None else self.dist_b
        rel = parts.pop(0)
        dist = torch.sqrt((rel * rel).sum(-1, keepdim=True) + 1e-12)
        h = torch.relu(h + dist * self.dist_w)
        fb = (fd.reshape(-1, c) * self.dist_l2(h.reshape(-1, c))).reshape(ch, -1, c)  # eq. 7, [ch, M, c]
        for layer in self.intra:
            fb = layer.forward_slots(fb)
        if self.use_kde:
            mix = slot_mix(parts[0], parts[1], fb)  # eq. 8: sigmoid(ka . kb) within each chunk
            fb = self.norm((fb + mix * (1.0 / ch)).reshape(-1, c)).reshape(ch, -1, c)  # kept residual
        # max-pool within each chunk -> [B*V*eta, c]; elementwise Max of the slot planes (ORT's
        # ReduceMax over the leading axis of [4, 2816, 8] took 0.5 ms)
        slots = fb.unbind(0)
        pooled = slots[0]
        for x in slots[1:]:
            pooled = torch.maximum(pooled, x)
        return self.out(pooled.reshape(-1, eta * c))  # flatten + MLP -> [B*V, dim]


class InterpBase(nn.Module):
    """The vertex's lidar depth as a weighted mean of its `k` nearest kept points:
    w = softmax(-p log |duv| + MLP(|duv|, du, dv, d_j - d_0)), last MLP layer zero at init
    (pure inverse-distance weighting). Only real lidar is named by the contract's knn, so
    no mask is needed; an instance without lidar has zero depths and gets 0."""

    EPS2 = 1e-8  # squared distance floor (normalised pixels): a vertex on a lidar pixel takes its depth

    def __init__(self, cfg: MDCNetConfig):
        super().__init__()
        self.k, self.p = cfg.interp_k, cfg.interp_p
        self.mlp = mlp([4, 8, 1]) if cfg.interp_learned else None
        if self.mlp is not None:
            nn.init.zeros_(self.mlp[-1].weight)
            nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, depth_rows, uv_rows, v_uv2, knn_flat):
        """depth_rows [B*T], uv_rows [B*T, 2], v_uv2 [B*V, 2], knn_flat [B*V, >= k] -> [B*V, 1]."""
        kidx = knn_flat[:, : self.k]
        d = depth_rows[kidx]  # [B*V, k]
        rel = uv_rows[kidx] - v_uv2.unsqueeze(1)  # [B*V, k, 2]
        d2 = (rel * rel).sum(-1) + self.EPS2
        logit = (-0.5 * self.p) * torch.log(d2)
        if self.mlp is not None:
            feat = torch.cat([torch.sqrt(d2).unsqueeze(-1), rel, (d - d[:, :1]).unsqueeze(-1)], dim=-1)
            logit = logit + self.mlp(feat.reshape(-1, 4)).reshape(-1, self.k)
        w = torch.softmax(logit, dim=-1)
        return (w * d).sum(-1, keepdim=True)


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
        if cfg.lidar_base == "interp":
            self.interp = InterpBase(cfg)
        elif cfg.lidar_base == "nearest":
            self.interp = None
        else:
            raise ValueError(f"lidar_base = {cfg.lidar_base!r}")
        self.head = mlp([d, max(d // 2, 4), 1])
        # zero last layer: an untrained stage returns its baseline (the lidar
        # depth, or with base = "upsampled" the up-sampled coarser depth after stage 0), so training
        # starts from the MVP-style estimate and learns residuals
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, table, depth_rows, uv_rows, offs_t, v_uv, v_valid, knn, nbr, nbr_valid,
                prev=None, up=None, up_w=None, coarse=None):  # fmt: skip
        """Rows in, rows out: table [B*T, C], depth_rows [B*T] (masked lidar depth), uv_rows [B*T, 2],
        offs_t [B,1] = b*T; the contract's per-stage tensors; prev = (features
        [B*V', D'], depth [B*V', 1], offsets [B,1] = b*V') of the coarser stage.
        -> (features [B*V, D], depth [B*V, 1])."""
        cfg = self.cfg
        n = self.agg.n_used
        v_uv2 = v_uv.reshape(-1, 2)
        v_valid2 = v_valid.reshape(-1, 1)
        knn_flat = flat_rows(knn[:, :, :n] if n != MDC_KNN else knn, offs_t, n)  # [B*V, n]
        agg = self.agg(table, v_uv2, knn_flat)
        # the vertex's lidar depth: the nearest kept point's (the MVP-style baseline) or
        # the interpolation of its nearest few (`lidar_base`)
        if self.interp is None:
            lidar_d = depth_rows[knn_flat[:, 0]].unsqueeze(-1)  # [B*V, 1]
        else:
            ki = self.interp.k
            knn_i = knn_flat if ki <= n else flat_rows(knn[:, :, :ki], offs_t, ki)
            lidar_d = self.interp(depth_rows, uv_rows, v_uv2, knn_i)
        parts = [agg, sinusoidal(v_uv2, cfg.n_freq_uv)]
        base = lidar_d
        if prev is not None:
            # graph up-sampling: weighted average of the coarser stage's features and depth
            pf, pdepth, poffs = prev
            dp = cfg.dims[self.k - 1]
            g = torch.cat([pf, pdepth], dim=-1)[flat_rows(up, poffs, 4).t()]  # [4, B*V, D'+1]
            up_all = sum_slots(g * up_w.reshape(-1, 4).t().unsqueeze(-1))
            if cfg.base == "upsampled":
                base = up_all[:, dp:]
            else:
                # the coarser depth enters relative to this baseline: subtract it from the last column
                last = torch.cat([torch.zeros(dp), torch.ones(1)])
                up_all = up_all - lidar_d * last
            parts.append(up_all)
        f = self.fuse(torch.cat(parts, dim=-1))
        if self.global_mode == "self":
            f = self.glob(f, v_valid, v_valid)
        elif self.global_mode == "coarse":
            cf, cvalid = coarse
            f = self.glob(f, cf, cvalid, v_valid)
        offs_v = item_offsets(v_valid)
        idx = neighbour_index(nbr, nbr_valid, offs_v)
        inv_deg = 1.0 / (1.0 + nbr_valid.reshape(-1, MDC_NBR).sum(-1, keepdim=True))
        for blk in self.gnn:
            f = blk(f, idx, inv_deg)
        depth = (base + self.head(f)) * v_valid2
        return f, depth, offs_v


class MDCNet(nn.Module):
    def __init__(self, cfg: MDCNetConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or MDCNetConfig()
        self.stages = nn.ModuleList([Stage(cfg, k) for k in range(N_STAGES)])

    def lidar_tables(self, lidar_uv2, depth2, kde2, valid2) -> list[torch.Tensor]:
        """Every stage's per-lidar table [B*T, C_k] (`LidarAggregation.widths`), from one pair of
        Gemms for all stages: layer 1 of the three depth MLPs and both KDE MLPs side by side
        (block-diagonal on [depth embedding | KDE embedding]), layer 2 block-diagonal, the three
        W_uv in one matmul. Block-diagonal weights add exact zeros, so this is the stage-wise
        maths; the KDE scale is folded into kde_a's last layer."""
        cfg = self.cfg
        aggs = [st.agg for st in self.stages]
        kdes = [a for a in aggs if a.use_kde]
        demb = torch.cat([depth2, sinusoidal(depth2 * 0.25, cfg.n_freq_depth)], dim=-1)
        x = demb
        w1 = torch.cat([a.depth_mlp[0].weight for a in aggs], 0)
        b1 = [a.depth_mlp[0].bias for a in aggs]
        w2 = [a.depth_mlp[2].weight for a in aggs]
        b2 = [a.depth_mlp[2].bias for a in aggs]
        if kdes:
            mu = torch.cat([kde2, sinusoidal(kde2, cfg.n_freq_kde)], dim=-1)
            x = torch.cat([demb, mu], dim=-1)
            kw1 = torch.cat([w for a in kdes for w in (a.kde_a[0].weight, a.kde_b[0].weight)], 0)
            w1 = block_diag(w1, kw1)
            b1 += [b for a in kdes for b in (a.kde_a[0].bias, a.kde_b[0].bias)]
            for a in kdes:
                w2 += [a.kde_a[2].weight * a.kde_scale, a.kde_b[2].weight]
                b2 += [a.kde_a[2].bias * a.kde_scale, a.kde_b[2].bias]
        h = torch.relu(nn.functional.linear(x, w1, torch.cat(b1)))
        y = nn.functional.linear(h, block_diag(*w2), torch.cat(b2))
        ys = list(y.split([w.shape[0] for w in w2], dim=-1))
        uvs = [None] * len(aggs)
        if cfg.rel_dir:
            uvw = nn.functional.linear(lidar_uv2, torch.cat([a.dist_uv.weight for a in aggs], 0))
            uvs = list(uvw.split([cfg.c] * len(aggs), dim=-1))
        tables = []
        kde_parts = ys[len(aggs) :]
        for k, a in enumerate(aggs):
            cols = [ys[k] * valid2]
            if uvs[k] is not None:
                cols.append(uvs[k])
            cols.append(lidar_uv2)
            if a.use_kde:
                cols += [kde_parts.pop(0), kde_parts.pop(0)]
            tables.append(torch.cat(cols, dim=-1))
        return tables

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
        # all per-row work on [B*L, C] rows (see common.py)
        lvalid2 = lidar_valid.reshape(-1, 1)
        depth2 = lidar_depth.reshape(-1, 1) * lvalid2
        tables = self.lidar_tables(lidar_uv.reshape(-1, 2), depth2, lidar_kde.reshape(-1, 1), lvalid2)
        offs_t = item_offsets(lidar_valid)
        depth_rows = depth2.reshape(-1)
        uv_rows = lidar_uv.reshape(-1, 2)
        outs = []
        prev = None
        coarse = None
        for k, stage in enumerate(self.stages):
            f, depth, offs_v = stage(tables[k], depth_rows, uv_rows, offs_t, *vs[k], prev, *ups[k], coarse)
            if k == 0:
                coarse = (f, v0_valid)
            prev = (f, depth, offs_v)
            outs.append(depth.reshape_as(vs[k][1]))
        return tuple(outs)

"""IFST: Intra-Frustum Segmentation Transformer (paper section IV-B, Fig. 5).

Inputs/outputs follow docs/model-contract.md (`ifst.onnx`):
xyz [B,P,3], uv [B,P,2], bin [B,P] i64, nbr [B,P,16] i64, valid [B,P], prior [B,4]
-> fg_logit [B,P].
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import torch
from torch import nn

from .common import (
    LLR,
    NEG,
    SigmoidSelfAttention,
    SoftmaxCrossAttention,
    as_items,
    flat_rows,
    item_offsets,
    key_rows,
    mlp,
    sinusoidal,
)

IFST_BINS = 8
IFST_NEIGHBOURS = 16
PRIOR_DIM = 4


@dataclass
class IFSTConfig:
    n_freq_3d: int = 6  # L of eq. 6 for xyz (values in [-2, 2])
    n_freq_2d: int = 6  # L of eq. 6 for uv (values ~[-1, 1])
    bin_width: int = 16  # PointNet width of the per-sub-frustum encoder
    dim: int = 32  # width of the 3D stream (SA layer, attention)
    dim_2d: int = 16  # width of the 2D stream (LLR stack)
    llr_layers: int = 1
    att_dim: int = 16  # Q/K/V width of both attentions (their [P, P] matmuls dominate the cost)
    heads: int = 1
    ffn_mult: int = 2
    bins: int = IFST_BINS
    # keys of both attentions: all points (0) or at most this many, spread over the
    # instance's rows (`key_rows`), which makes the cost linear in P
    max_keys: int = 128

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


class BinEncoder(nn.Module):
    """PointNet per sub-frustum -> K(x), the foreground probability of each bin.

    Shared point MLP, masked max-pool per bin (the bin id comes from Algorithm 1
    in Rust), concatenated with the mask-size prior and the bin's point share,
    then a small MLP giving one logit per bin.
    """

    def __init__(self, cfg: IFSTConfig, cin: int):
        super().__init__()
        self.bins = cfg.bins
        self.point_mlp = mlp([cin, cfg.bin_width, cfg.bin_width], last_act=True)
        self.head = mlp([cfg.bin_width + PRIOR_DIM + 1, cfg.bin_width, 1])

    def forward(self, emb2: torch.Tensor, bin2: torch.Tensor, valid2: torch.Tensor, valid: torch.Tensor,
                prior: torch.Tensor):  # fmt: skip
        """Rows: emb2 [B*P, E], bin2 [B*P, 1] int64, valid2 [B*P, 1]; valid [B, P], prior [B, 4].
        -> (own bin's probability [B*P, 1], K vector [B, H])."""
        h, w = self.bins, self.point_mlp[-2].out_features
        f = self.point_mlp(emb2)  # [B*P, W], >= 0 (ends in a ReLU)
        ids = torch.arange(self.bins, dtype=bin2.dtype)
        member = (bin2 == ids).to(emb2.dtype) * valid2  # [B*P, H]
        # masked max over each bin's points: f >= 0, so max_p(member * f) is the max over
        # the members, and 0 for an empty bin (what the fill-and-zero max gave)
        pooled = as_items((member.unsqueeze(-1) * f.unsqueeze(1)).reshape(-1, h * w), valid, h * w).amax(1)
        member3 = as_items(member, valid, h)  # [B, P, H]
        n_valid = valid.sum(1, keepdim=True).clamp(min=1.0)  # [B,1]
        share = (member3.sum(1) / n_valid).unsqueeze(-1)  # [B,H,1]
        pri = prior.unsqueeze(1).expand(-1, h, PRIOR_DIM)
        k_in = torch.cat([pooled.reshape(-1, h, w), pri, share], dim=-1).reshape(-1, w + PRIOR_DIM + 1)
        k_prob = torch.sigmoid(self.head(k_in)).reshape(-1, h)  # [B,H]
        own = (member3 * k_prob.unsqueeze(1)).sum(-1).reshape(-1, 1)  # [B*P,1] prob of own bin
        return own, k_prob


class SALayer(nn.Module):
    """PointNet++ set-abstraction on the Rust-given 16 nearest neighbours, no down-sampling.

    Shared layer on concat(f_j, x_j - x_i), ReLU, max over the neighbours, then a
    Linear-LayerNorm-ReLU on the pooled feature (plus a skip). Because x_i does not
    depend on j and ReLU is monotone,
        max_j relu(W_f f_j + W_x (x_j - x_i) + b) = relu(max_j (W_f f_j + W_x x_j) - W_x x_i + b),
    so the [P, 16, D] tensor is only gathered and max-reduced (exact; no norm sits
    inside the neighbour MLP, as PointNet++'s inference-time BatchNorm folds into it).
    Rust only lists valid points as neighbours of valid points and padded rows
    name index 0, so no neighbour mask is needed.
    """

    def __init__(self, cin: int, dim: int):
        super().__init__()
        self.lin_f = nn.Linear(cin, dim)
        self.lin_x = nn.Linear(3, dim, bias=False)
        self.post = nn.Sequential(nn.Linear(dim, dim), nn.LayerNorm(dim), nn.ReLU())
        self.skip = nn.Linear(cin, dim)

    def forward(self, f2: torch.Tensor, xyz2: torch.Tensor, nbr_flat: torch.Tensor):
        """Rows: f2 [B*P, C], xyz2 [B*P, 3], nbr_flat [B*P, 16] (flat row indices) -> [B*P, D]."""
        hx = self.lin_x(xyz2)
        g = self.lin_f(f2) + hx  # [B*P, D]
        pooled = torch.relu(g[nbr_flat].amax(1) - hx)  # Gather [B*P, 16, D] -> max
        return self.post(pooled) + self.skip(f2)


class IFST(nn.Module):
    def __init__(self, cfg: IFSTConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or IFSTConfig()
        e3 = 3 * 2 * cfg.n_freq_3d
        e2 = 2 * 2 * cfg.n_freq_2d
        self.bin_enc = BinEncoder(cfg, e3)
        self.sa = SALayer(e3 + 1 + cfg.bins, cfg.dim)
        self.self_att = SigmoidSelfAttention(cfg.dim, cfg.heads, cfg.ffn_mult, cfg.att_dim)
        llr = [LLR(e2, cfg.dim_2d)] + [LLR(cfg.dim_2d, cfg.dim_2d) for _ in range(cfg.llr_layers - 1)]
        self.stream_2d = nn.Sequential(*llr)
        self.cross = SoftmaxCrossAttention(cfg.dim, cfg.dim_2d, cfg.heads, cfg.ffn_mult, cfg.att_dim)
        self.head = mlp([cfg.dim + cfg.dim_2d, cfg.dim, 1])

    def forward(self, xyz, uv, bin, nbr, valid, prior):  # noqa: A002 - names are the contract's
        cfg = self.cfg
        # every per-point step runs on [B*P, C] rows (see common.py)
        valid2 = valid.reshape(-1, 1)
        xyz2 = xyz.reshape(-1, 3)
        offs = item_offsets(valid)  # [B,1]: b * P
        emb3 = sinusoidal(xyz2, cfg.n_freq_3d)  # [B*P, 6L]
        own, k_prob = self.bin_enc(emb3, bin.reshape(-1, 1), valid2, valid, prior)
        k_rows = k_prob.unsqueeze(1).expand(-1, valid.shape[1], -1).reshape(-1, cfg.bins)  # [B*P,H]
        kx = torch.cat([own, k_rows], dim=-1)
        f3 = self.sa(torch.cat([emb3, kx], dim=-1), xyz2, flat_rows(nbr, offs, IFST_NEIGHBOURS))
        keys = None
        if cfg.max_keys > 0:
            idx, kmask = key_rows(valid, cfg.max_keys)
            keys = ((idx + offs).reshape(-1), kmask)
        f3 = self.self_att(f3, valid, valid, keys)
        f2 = self.stream_2d(sinusoidal(uv.reshape(-1, 2), cfg.n_freq_2d))
        f3 = self.cross(f3, f2, valid, valid, keys)
        logit = self.head(torch.cat([f3, f2], dim=-1))  # [B*P, 1]
        # Padded points: a fixed, finite, very negative logit (never kept).
        logit = logit * valid2 + (1.0 - valid2) * (NEG * 1e-3)
        return logit.reshape_as(valid)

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
    gather_rows,
    key_rows,
    masked_max,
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

    def forward(self, emb: torch.Tensor, bin_id: torch.Tensor, valid: torch.Tensor, prior: torch.Tensor):
        b = emb.shape[0]
        f = self.point_mlp(emb)  # [B,P,W]
        ids = torch.arange(self.bins, dtype=bin_id.dtype)
        member = (bin_id.unsqueeze(-1) == ids).to(emb.dtype) * valid.unsqueeze(-1)  # [B,P,H]
        pooled = masked_max(f.unsqueeze(2), member.unsqueeze(-1), dim=1)  # [B,H,W]
        n_valid = valid.sum(1, keepdim=True).clamp(min=1.0)  # [B,1]
        share = (member.sum(1) / n_valid).unsqueeze(-1)  # [B,H,1]
        pri = prior.unsqueeze(1).expand(b, self.bins, PRIOR_DIM)
        k_logit = self.head(torch.cat([pooled, pri, share], dim=-1)).squeeze(-1)  # [B,H]
        k_prob = torch.sigmoid(k_logit)
        own = (member * k_prob.unsqueeze(1)).sum(-1, keepdim=True)  # [B,P,1] prob of own bin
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

    def forward(self, f: torch.Tensor, xyz: torch.Tensor, nbr: torch.Tensor):
        hx = self.lin_x(xyz)
        g = self.lin_f(f) + hx  # [B,P,D]
        pooled = torch.relu(gather_rows(g, nbr).amax(2) - hx)  # [B,P,D]
        return self.post(pooled) + self.skip(f)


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
        b, p, _ = xyz.shape
        emb3 = sinusoidal(xyz, self.cfg.n_freq_3d)  # [B,P,6L]
        own, k_prob = self.bin_enc(emb3, bin, valid, prior)
        kx = torch.cat([own, k_prob.unsqueeze(1).expand(b, p, self.cfg.bins)], dim=-1)
        f3 = self.sa(torch.cat([emb3, kx], dim=-1), xyz, nbr)
        keys = key_rows(valid, self.cfg.max_keys) if self.cfg.max_keys > 0 else None
        f3 = self.self_att(f3, valid, keys)
        f2 = self.stream_2d(sinusoidal(uv, self.cfg.n_freq_2d))
        f3 = self.cross(f3, f2, valid, keys)
        logit = self.head(torch.cat([f3, f2], dim=-1)).squeeze(-1)
        # Padded points: a fixed, finite, very negative logit (never kept).
        return logit * valid + (1.0 - valid) * NEG * 1e-3

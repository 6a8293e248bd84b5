"""Building blocks shared by IFST and MDCNet.

Everything here is plain tensor maths (Gather, MatMul, masked reductions), so the
ONNX graph has dynamic batch / length axes and no data-dependent control flow.
The formulations are chosen for ONNX Runtime on 2 CPU cores: masks are folded
into small tensors (values, or an extra key column) instead of the big score
tensors, gathers are row gathers (ONNX `Gather`) rather than `GatherElements`
with an expanded index, and single-head attention has no head transposes.
"""

from __future__ import annotations

import math

import torch
from torch import nn

NEG = -1.0e4  # fill value for masked max-pools / logits; finite so padded rows stay finite


def sinusoidal(x: torch.Tensor, n_freq: int) -> torch.Tensor:
    """Eq. 6: [sin(2^l pi x), cos(2^l pi x)] for l < n_freq, for every input dim.

    x: [..., D] -> [..., D * 2 * n_freq].
    """
    freqs = (2.0 ** torch.arange(n_freq, dtype=x.dtype)) * math.pi  # constant-folded
    ang = (x.unsqueeze(-1) * freqs).flatten(-2)  # [..., D*L]
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


def flat_index(idx: torch.Tensor, n: int) -> torch.Tensor:
    """idx [B, M, K] into rows of a [B, N, C] tensor -> indices into its [B*N, C] view."""
    b = idx.shape[0]
    offs = (torch.arange(b, dtype=idx.dtype) * n).reshape(b, 1, 1)
    return (idx + offs).reshape(-1)


def gather_rows(feat: torch.Tensor, idx: torch.Tensor, flat: torch.Tensor | None = None) -> torch.Tensor:
    """Per-batch row gather: feat [B, N, C], idx [B, M, K] (values < N) -> [B, M, K, C].

    `flat` (from `flat_index`) may be passed to reuse the offset indices.
    """
    b, m, k = idx.shape
    n, c = feat.shape[1], feat.shape[2]
    if flat is None:
        flat = flat_index(idx, n)
    return feat.reshape(b * n, c).index_select(0, flat).reshape(b, m, k, c)


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over `dim` of x where mask == 1; all-masked slices give 0 (not -inf)."""
    filled = x + (1.0 - mask) * NEG
    out = filled.amax(dim=dim)
    any_valid = mask.amax(dim=dim)
    return out * any_valid


def key_rows(valid: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """At most `k` key rows per item, spread evenly over its real rows: [B, k] int64 and their mask.

    Row j is floor(j * n / k) when the item has n > k real rows, else j itself
    (j < n real, the rest masked and pointing at row min(j, n - 1)). `k` is a
    constant, so the graph has no shape logic and every index stays below n
    (or is 0 for an all-padding row). Attention to these keys costs P * k
    instead of P * P.
    """
    n = valid.sum(1, keepdim=True)  # [B,1]
    j = torch.arange(k, dtype=valid.dtype).unsqueeze(0)  # [1,k]
    spread = torch.floor(j * n / k)
    dense = torch.minimum(j, (n - 1.0).clamp(min=0.0))
    idx = torch.where(n > k, spread, dense).to(torch.int64)
    mask = (j < n).to(valid.dtype)
    return idx, mask


def take_rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x [B, N, C], idx [B, K] -> [B, K, C]. A GatherElements on a small [B, K, C]
    index: it reads no shape in Python, so N stays dynamic in the traced graph
    (a flattened row gather froze N after ConvLN's unbind)."""
    return x.gather(1, idx.unsqueeze(-1).expand(-1, -1, x.shape[-1]))


class LLR(nn.Sequential):
    """Linear - LayerNorm - ReLU, the paper's 'LLR' block."""

    def __init__(self, cin: int, cout: int):
        super().__init__(nn.Linear(cin, cout), nn.LayerNorm(cout), nn.ReLU())


def mlp(dims: list[int], last_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class ConvLN(nn.Module):
    """Conv1d(kernel 1) + LayerNorm over channels: the paper's Q/K/V projection, `n` at once.

    A kernel-1 Conv1d over the point axis is exactly a per-point linear map, so the
    `n` projections are one Linear (cin -> n*cout) on channel-last tensors,
    followed by a LayerNorm per projection (one LayerNormalization op over
    [..., n, cout] plus each projection's own gain and bias). The maths is that
    of `n` separate Conv1d + LayerNorm pairs.
    """

    def __init__(self, cin: int, cout: int, n: int = 3):
        super().__init__()
        self.n, self.cout = n, cout
        self.conv = nn.Linear(cin, n * cout)
        self.weight = nn.Parameter(torch.ones(n, cout))
        self.bias = nn.Parameter(torch.zeros(n, cout))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        y = self.conv(x).unflatten(-1, (self.n, self.cout))
        y = nn.functional.layer_norm(y, (self.cout,)) * self.weight + self.bias
        return list(y.unbind(-2))


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    # [..., N, C] -> [..., H, N, C/H]
    if heads == 1:
        return x
    return x.unflatten(-1, (heads, x.shape[-1] // heads)).transpose(-2, -3)


def _merge_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    if heads == 1:
        return x
    return x.transpose(-2, -3).flatten(-2)


class SigmoidSelfAttention(nn.Module):
    """Self-attention with sigmoid scores and Conv-LN Q/K/V (the paper's choice).

    Sigmoid scores are not normalised across keys, so their sum grows with the
    number of keys; the output is divided by the count of valid keys, so one model
    serves frusta of 100 and of 2000 points alike. Padded keys contribute
    nothing because their values are zeroed (sum_j s_ij m_j v_j = s @ (m * v)),
    which keeps the mask off the [N, N] score tensor.
    x [..., N, C], key_mask [..., N] or None.
    """

    def __init__(self, dim: int, heads: int, ffn_mult: int = 2, att_dim: int | None = None):
        super().__init__()
        att_dim = att_dim or dim
        self.heads = heads
        self.qkv = ConvLN(dim, att_dim, 3)
        self.out = nn.Linear(att_dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = mlp([dim, dim * ffn_mult, dim]) if ffn_mult > 0 else None
        self.norm2 = nn.LayerNorm(dim) if ffn_mult > 0 else None
        self.scale = 1.0 / math.sqrt(att_dim // heads)

    def forward(
        self, x: torch.Tensor, key_mask: torch.Tensor | None = None, keys: tuple | None = None
    ) -> torch.Tensor:
        """`keys` = (row idx [B, K], mask [B, K]) from `key_rows`: attend to those rows only."""
        q, k, v = self.qkv(x)
        if keys is not None:
            k, v = take_rows(k, keys[0]), take_rows(v, keys[0])
            key_mask = keys[1]
        if key_mask is None:
            inv_n = 1.0 / x.shape[-2]
        else:
            m = key_mask.unsqueeze(-1)
            v = v * m
            inv_n = 1.0 / key_mask.sum(-1, keepdim=True).clamp(min=1.0).unsqueeze(-1)
        q = _split_heads(q * self.scale, self.heads)
        k = _split_heads(k, self.heads)
        v = _split_heads(v, self.heads)
        att = torch.sigmoid(torch.matmul(q, k.transpose(-1, -2)))
        y = _merge_heads(torch.matmul(att, v), self.heads) * inv_n
        x = self.norm1(x + self.out(y))
        if self.ffn is not None:
            x = self.norm2(x + self.ffn(x))
        return x


class SoftmaxCrossAttention(nn.Module):
    """Cross-attention with softmax scores (the paper keeps softmax here).

    q_in [B, Nq, Cq], kv_in [B, Nk, Ck], key_mask [B, Nk]. The padding bias rides
    in one extra channel (q gets a 1, k gets 0 or NEG) so the mask costs nothing
    on the [Nq, Nk] logits; an all-padding row still gives a finite uniform
    softmax, so padded outputs stay finite.
    """

    def __init__(self, dim: int, kv_dim: int, heads: int, ffn_mult: int = 2, att_dim: int | None = None):
        super().__init__()
        att_dim = att_dim or dim
        self.heads = heads
        self.q = ConvLN(dim, att_dim, 1)
        self.kv = ConvLN(kv_dim, att_dim, 2)
        self.out = nn.Linear(att_dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = mlp([dim, dim * ffn_mult, dim]) if ffn_mult > 0 else None
        self.norm2 = nn.LayerNorm(dim) if ffn_mult > 0 else None
        self.scale = 1.0 / math.sqrt(att_dim // heads)

    def forward(self, q_in: torch.Tensor, kv_in: torch.Tensor, key_mask: torch.Tensor, keys: tuple | None = None):
        """`keys` = (row idx [B, K], mask [B, K]): attend to those rows of kv_in only."""
        (q,) = self.q(q_in)
        if keys is not None:
            kv_in, key_mask = take_rows(kv_in, keys[0]), keys[1]
        k, v = self.kv(kv_in)
        q = _split_heads(q * self.scale, self.heads)
        k = _split_heads(k, self.heads)
        v = _split_heads(v, self.heads)
        bias = ((1.0 - key_mask) * NEG).unsqueeze(-1)  # [B, Nk, 1]
        if self.heads > 1:
            bias = bias.unsqueeze(1).expand(-1, self.heads, -1, -1)
        q = nn.functional.pad(q, (0, 1), value=1.0)
        k = torch.cat([k, bias], dim=-1)
        att = torch.softmax(torch.matmul(q, k.transpose(-1, -2)), dim=-1)
        y = _merge_heads(torch.matmul(att, v), self.heads)
        x = self.norm1(q_in + self.out(y))
        if self.ffn is not None:
            x = self.norm2(x + self.ffn(x))
        return x

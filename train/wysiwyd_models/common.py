"""Building blocks shared by IFST and MDCNet.

Everything here is plain tensor maths (Gather, MatMul, masked reductions), so the
ONNX graph has dynamic batch / length axes and no data-dependent control flow.
The formulations are chosen for ONNX Runtime on 2 CPU cores, where both graphs
are bound by memory traffic and per-node overhead, not by arithmetic:

- Per-row work runs on 2-D `[rows, C]` tensors (rows = batch x length): a
  Linear is then one `Gemm` (bias included, ReLU fused by ORT) instead of a
  MatMul + Add pair, and every reshape between `[rows, C]` and `[rows, k, C]`
  has a constant shape (`-1` plus widths from the config), so the graph
  carries no Shape/Gather/Unsqueeze/Concat chains. Only attention views rows
  as `[B, L, C]` (`as_items`).
- Row gathers are ONNX `Gather`s on the flat `[rows, C]` view with per-item
  offsets added to the index once (`item_offsets`), with a 2-D index so the
  result is `[rows, k, C]` without a reshape.
- Masks are folded into small tensors (values, or an extra key column)
  instead of the big score tensors.
- Where a module's parameters serve several inputs, the forward code slices
  or concatenates the *parameters* (constant-folded by ORT when it loads the
  file) rather than the activations: e.g. attention projects keys and values
  only on the key rows. The state_dict layout is the one the models were
  trained with.
"""

from __future__ import annotations

import math

import torch
from torch import nn

NEG = -1.0e4  # fill value for masked max-pools / logits; finite so padded rows stay finite


def block_diag(*ws: torch.Tensor) -> torch.Tensor:
    """torch.block_diag for 2-D blocks, written with cat (the ONNX exporter lacks block_diag)."""
    cols = sum(int(w.shape[1]) for w in ws)
    rows, at = [], 0
    for w in ws:
        r, c = int(w.shape[0]), int(w.shape[1])
        rows.append(torch.cat([w.new_zeros(r, at), w, w.new_zeros(r, cols - at - c)], 1))
        at += c
    return torch.cat(rows, 0)


def freq_matrix(d: int, n_freq: int, dtype=torch.float32) -> torch.Tensor:
    """[d, d * n_freq]: x @ F = the angles 2^l pi x_i at column i * n_freq + l (eq. 6's order).

    Each column has one non-zero entry, so the matmul is exact (one product, the
    other terms add zeros): one MatMul instead of Unsqueeze + Mul + Reshape.
    """
    freqs = (2.0 ** torch.arange(n_freq, dtype=dtype)) * math.pi
    return block_diag(*([freqs.unsqueeze(0)] * d))


def sinusoidal(x: torch.Tensor, n_freq: int) -> torch.Tensor:
    """Eq. 6: [sin(2^l pi x), cos(2^l pi x)] for l < n_freq, for every input dim.

    x: [..., D] -> [..., D * 2 * n_freq]; D must be a constant (the last axis).
    """
    d = int(x.shape[-1])  # a constant width: int() keeps the traced graph free of shape ops
    if d == 1:
        ang = x * ((2.0 ** torch.arange(n_freq, dtype=x.dtype)) * math.pi)
    else:
        ang = torch.matmul(x, freq_matrix(d, n_freq, x.dtype))
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


def item_offsets(like: torch.Tensor) -> torch.Tensor:
    """[B, 1]: b * L for a [B, L, ...] tensor, added to per-item row indices to index its
    flat [B*L, C] row view."""
    b, n = like.shape[0], like.shape[1]
    return (torch.arange(b, dtype=torch.int64) * n).unsqueeze(1)


def flat_rows(idx: torch.Tensor, offs: torch.Tensor, k: int) -> torch.Tensor:
    """idx [B, M, k] (row indices within each item) -> [B*M, k] indices into the flat rows."""
    return (idx + offs.unsqueeze(-1)).reshape(-1, k)


def as_items(x2: torch.Tensor, like: torch.Tensor, c: int) -> torch.Tensor:
    """Rows [B*L, c] -> [B, L, c], B taken from `like` ([B, ...])."""
    return x2.reshape(like.shape[0], -1, c)


def sum_slots(g: torch.Tensor) -> torch.Tensor:
    """g [K, N, C] -> [N, C], the sum over the K slots, as ones[1, K] @ g.reshape(K, N*C).

    ORT's ReduceSum over a small middle axis of [N, K, C] costs about twice the
    gather that made the tensor (measured 0.45 ms for [2816, 8, 24]); the same sum
    as one matrix-vector product over the slot-major layout is ~10x cheaper.
    Callers gather with a transposed [K, N] index to get this layout.
    """
    k, c = int(g.shape[0]), int(g.shape[-1])
    return torch.matmul(g.new_ones(1, k), g.reshape(k, -1)).reshape(-1, c)


def slot_mix(qa: torch.Tensor, kb: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Sigmoid attention inside groups of S slots, slot-major: qa, kb [S, M, a], v [S, M, c]
    -> y [S, M, c], y[i] = sum_j sigmoid(qa[i] . kb[j]) v[j] for each of the M groups.

    The groups are tiny (S = 4), and ORT runs a batched MatMul over M 4x4 matrices
    at ~0.3 ms per node for M ~ 1300 (per-matrix overhead); the same sums as
    broadcast products over the [S, S, M, .] slot pairs, reduced with `sum_slots`'
    matrix-vector product, cost a fraction of that.
    """
    s, a, c = int(qa.shape[0]), int(qa.shape[-1]), int(v.shape[-1])
    prod = kb.unsqueeze(1) * qa.unsqueeze(0)  # [S_j, S_i, M, a]
    att = torch.sigmoid(torch.matmul(prod.reshape(-1, a), qa.new_ones(a, 1)))  # [S_j*S_i*M, 1]
    mixed = att.reshape(s, s, -1, 1) * v.unsqueeze(1)  # [S_j, S_i, M, c]
    return sum_slots(mixed.reshape(s, -1, c)).reshape(s, -1, c)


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
    followed by a LayerNorm per projection with that projection's own gain and
    bias. The maths is that of `n` separate Conv1d + LayerNorm pairs, and
    `proj(i, x)` runs projection i alone (a Gemm on the slice of the weight,
    then one LayerNormalization with its gain and bias), so each projection
    can run on the rows it is needed for.
    """

    def __init__(self, cin: int, cout: int, n: int = 3):
        super().__init__()
        self.n, self.cout = n, cout
        self.conv = nn.Linear(cin, n * cout)
        self.weight = nn.Parameter(torch.ones(n, cout))
        self.bias = nn.Parameter(torch.zeros(n, cout))

    def proj(self, i: int, x: torch.Tensor) -> torch.Tensor:
        c = self.cout
        y = nn.functional.linear(x, self.conv.weight[i * c : (i + 1) * c], self.conv.bias[i * c : (i + 1) * c])
        return nn.functional.layer_norm(y, (c,), self.weight[i], self.bias[i])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return [self.proj(i, x) for i in range(self.n)]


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
    which keeps the mask off the [N, N] score tensor; the 1 / count rides on
    the values too.

    `forward(x2, like, ...)`: x2 [B*L, C] rows, `like` [B, L] (gives B); with
    `keys` = (flat row indices [B*K], mask [B, K]) the keys and values are the
    projections of those rows only (per-row maths, so projecting after the
    gather is the same as gathering after the projection). `forward_groups(x3)`
    attends within each group of a [G, S, C] tensor, all keys valid.
    """

    def __init__(self, dim: int, heads: int, ffn_mult: int = 2, att_dim: int | None = None):
        super().__init__()
        att_dim = att_dim or dim
        self.heads = heads
        self.dim, self.att_dim = dim, att_dim
        self.qkv = ConvLN(dim, att_dim, 3)
        self.out = nn.Linear(att_dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = mlp([dim, dim * ffn_mult, dim]) if ffn_mult > 0 else None
        self.norm2 = nn.LayerNorm(dim) if ffn_mult > 0 else None
        self.scale = 1.0 / math.sqrt(att_dim // heads)

    def _attend(self, q3, k3, v3):
        q3 = _split_heads(q3 * self.scale, self.heads)
        att = torch.sigmoid(torch.matmul(q3, _split_heads(k3, self.heads).transpose(-1, -2)))
        return _merge_heads(torch.matmul(att, _split_heads(v3, self.heads)), self.heads)

    def _post(self, x2, y2):
        x2 = self.norm1(x2 + self.out(y2))
        if self.ffn is not None:
            x2 = self.norm2(x2 + self.ffn(x2))
        return x2

    def forward(self, x2: torch.Tensor, like: torch.Tensor, key_mask: torch.Tensor | None = None,
                keys: tuple | None = None) -> torch.Tensor:  # fmt: skip
        """x2 [B*L, C]; key_mask [B, L] (all rows are keys) or `keys` (see the class doc)."""
        a = self.att_dim
        q3 = as_items(self.qkv.proj(0, x2), like, a)
        xk = x2 if keys is None else x2[keys[0]]
        if keys is not None:
            key_mask = keys[1]
        k3 = as_items(self.qkv.proj(1, xk), like, a)
        v3 = as_items(self.qkv.proj(2, xk), like, a)
        if key_mask is None:
            v3 = v3 * (1.0 / v3.shape[-2])
        else:
            m = key_mask.unsqueeze(-1)
            v3 = v3 * (m / key_mask.sum(-1, keepdim=True).clamp(min=1.0).unsqueeze(-1))
        y2 = self._attend(q3, k3, v3).reshape(-1, a)
        return self._post(x2, y2)

    def forward_slots(self, x3: torch.Tensor) -> torch.Tensor:
        """x3 [S, M, C], slot-major groups of a constant size S (`slot_mix`): attention within
        each group, all keys valid. Heads > 1 are not supported here."""
        assert self.heads == 1, "slot attention runs one head"
        s, c, a = int(x3.shape[0]), self.dim, self.att_dim
        x2 = x3.reshape(-1, c)
        q3, k3, v3 = (self.qkv.proj(i, x2).reshape(s, -1, a) for i in range(3))
        y2 = slot_mix(q3 * self.scale, k3, v3 * (1.0 / s)).reshape(-1, a)
        return self._post(x2, y2).reshape(s, -1, c)


class SoftmaxCrossAttention(nn.Module):
    """Cross-attention with softmax scores (the paper keeps softmax here).

    Rows: q_in [B*Lq, Cq], kv_in [B*Lk, Ck], key_mask [B, Lk], `like` [B, Lq].
    The padding bias rides in one extra channel (q gets a 1, k gets 0 or NEG) so
    the mask costs nothing on the [Lq, Lk] logits; an all-padding row still
    gives a finite uniform softmax, so padded outputs stay finite. With `keys`
    (flat row indices [B*K], mask [B, K]) only those rows of kv_in are
    projected and attended to.
    """

    def __init__(self, dim: int, kv_dim: int, heads: int, ffn_mult: int = 2, att_dim: int | None = None):
        super().__init__()
        att_dim = att_dim or dim
        self.heads = heads
        self.att_dim = att_dim
        self.q = ConvLN(dim, att_dim, 1)
        self.kv = ConvLN(kv_dim, att_dim, 2)
        self.out = nn.Linear(att_dim, dim)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = mlp([dim, dim * ffn_mult, dim]) if ffn_mult > 0 else None
        self.norm2 = nn.LayerNorm(dim) if ffn_mult > 0 else None
        self.scale = 1.0 / math.sqrt(att_dim // heads)

    def forward(self, q_in, kv_in, key_mask, like, keys: tuple | None = None):
        a = self.att_dim
        if keys is not None:
            kv_in, key_mask = kv_in[keys[0]], keys[1]
        q3 = _split_heads(as_items(self.q.proj(0, q_in) * self.scale, like, a), self.heads)
        k3 = _split_heads(as_items(self.kv.proj(0, kv_in), like, a), self.heads)
        v3 = _split_heads(as_items(self.kv.proj(1, kv_in), like, a), self.heads)
        bias = ((1.0 - key_mask) * NEG).unsqueeze(-1)  # [B, Nk, 1]
        if self.heads > 1:
            bias = bias.unsqueeze(1).expand(-1, self.heads, -1, -1)
        q3 = nn.functional.pad(q3, (0, 1), value=1.0)
        k3 = torch.cat([k3, bias], dim=-1)
        att = torch.softmax(torch.matmul(q3, k3.transpose(-1, -2)), dim=-1)
        y2 = _merge_heads(torch.matmul(att, v3), self.heads).reshape(-1, a)
        x2 = self.norm1(q_in + self.out(y2))
        if self.ffn is not None:
            x2 = self.norm2(x2 + self.ffn(x2))
        return x2

"""Training losses: eq. 10 (IFST BCE) and eq. 11 (MDCNet mesh loss). Used in phase 2.

Shapes follow the contract tensors; every term is masked by the padding masks,
so padded rows never contribute.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# eq. 11 weights: omega1 = omega2 = 2.0 (paper); lambda_i larger for earlier stages,
# as the paper says, without giving numbers: ours.
OMEGA_EDGE = 2.0
OMEGA_CON = 2.0
LAMBDA_STAGE = (1.0, 0.75, 0.5)
LAMBDA_MESH = 1.0
MDC_DEPTH_SCALE_M = 2.0


IFST_REDUCTIONS = ("point", "item")


def ifst_loss(
    fg_logit: torch.Tensor,
    label: torch.Tensor,
    valid: torch.Tensor,
    reduction: str = "point",
    focal_gamma: float = 0.0,
) -> torch.Tensor:
    """Eq. 10: BCE over the real points (label 1 = foreground).

    reduction = "point" (the default, eq. 10 as trained so far): mean over all real
    points of the batch, so an item of 1,000 points weighs 200 times a 5-point one.
    reduction = "item": each item's mean over its own real points, then the mean over
    the items that have any: a small far frustum, where IFST keeps background
    (models/README.md, *Error analysis*), counts as much as a near car in the batch.
    (train.py batches items of similar size, so it also scales each batch by its item
    count for equal weight across batches.)
    focal_gamma > 0 multiplies each point's BCE by (1 - p_t)^gamma (focal loss), which
    shrinks the many easy points and leaves the hard ones.
    """
    y = label.to(fg_logit.dtype)
    bce = F.binary_cross_entropy_with_logits(fg_logit, y, reduction="none")
    if focal_gamma > 0:
        # p_t = exp(-bce) exactly (the probability given to the true label)
        bce = bce * (1.0 - torch.exp(-bce)).clamp(min=0.0) ** focal_gamma
    if reduction == "point":
        return (bce * valid).sum() / valid.sum().clamp(min=1.0)
    if reduction == "item":
        n = valid.sum(-1)
        per_item = (bce * valid).sum(-1) / n.clamp(min=1.0)
        has = (n > 0).to(bce.dtype)
        return (per_item * has).sum() / has.sum().clamp(min=1.0)
    raise ValueError(f"reduction = {reduction!r}")


LOC_LOSSES = ("mse", "huber", "l1")
HUBER_DELTA_M = 0.2


def _masked_loc(pred, gt, mask, kind: str = "mse", delta: float = HUBER_DELTA_M):
    """Masked mean of the per-vertex location error (inputs in metres).

    mse (default, eq. 11): squared error, dominated by the rare metre-scale errors.
    huber: 2 * F.huber_loss, i.e. the squared error below `delta` metres (exactly the
    mse term there, so the balance with the edge/normal terms of eq. 11 is unchanged
    for the usual centimetre errors) and linear beyond (slope 2 delta), so a rare
    metre-scale error no longer outweighs the rest. l1: absolute error, the quantity
    the MAE reports."""
    if kind == "mse":
        e = (pred - gt) ** 2
    elif kind == "huber":
        e = 2.0 * F.huber_loss(pred, gt, reduction="none", delta=delta)
    elif kind == "l1":
        e = (pred - gt).abs()
    else:
        raise ValueError(f"loc loss = {kind!r}")
    return (e * mask).sum() / mask.sum().clamp(min=1.0)


def _masked_mse(pred, gt, mask):
    return _masked_loc(pred, gt, mask, "mse")


def unproject(
    depth_norm: torch.Tensor,
    pix: torch.Tensor | None,
    intr: torch.Tensor | None,
    z_ref: torch.Tensor | None,
    v_uv: torch.Tensor,
) -> torch.Tensor:
    """Vertex positions in metres for the shape terms.

    With the absolute pixel `pix` [B,V,2], intrinsics `intr` [B,4] = (fx, fy, cx, cy)
    and `z_ref` [B] (the sample's median kept depth), this is the camera-frame point
    (x, y, z) = ((u - cx) z / fx, (v - cy) z / fy, z), z = z_ref + 2.0 * depth_norm.
    Without them (samples that lack calibration) it falls back to a 2.5-D proxy
    (v_uv, 2.0 * depth_norm): lateral units are then box-relative, not metres,
    so the edge/normal terms only see relative depth changes. Phase 2 should
    export pix/intr/z_ref with every training sample.
    """
    if pix is None or intr is None or z_ref is None:
        return torch.cat([v_uv, (MDC_DEPTH_SCALE_M * depth_norm).unsqueeze(-1)], dim=-1)
    z = z_ref[:, None] + MDC_DEPTH_SCALE_M * depth_norm
    fx, fy, cx, cy = (intr[:, i : i + 1] for i in range(4))
    x = (pix[..., 0] - cx) * z / fx
    y = (pix[..., 1] - cy) * z / fy
    return torch.stack([x, y, z], dim=-1)


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    b, v, k = idx.shape
    c = x.shape[-1]
    return x.gather(1, idx.reshape(b, v * k, 1).expand(b, v * k, c)).reshape(b, v, k, c)


NORMAL_EPS = 1e-4  # m^2 of summed triangle area (lattice edges are centimetres to decimetres)


def vertex_normals(loc: torch.Tensor, nbr: torch.Tensor, nbr_valid: torch.Tensor) -> torch.Tensor:
    """Area-weighted normal per vertex from the triangles (i, a, b) over all pairs of its
    valid lattice neighbours, each oriented towards the camera (-z) (the slot order of
    `v{k}_nbr` is not part of the contract, so no fixed triangle fan is assumed)."""
    e = _gather(loc, nbr) - loc.unsqueeze(2)  # [B,V,8,3]
    e = e * nbr_valid.unsqueeze(-1)
    ea = e.unsqueeze(3).expand(-1, -1, -1, e.shape[2], -1)
    eb = e.unsqueeze(2).expand(-1, -1, e.shape[2], -1, -1)
    cr = torch.cross(ea, eb, dim=-1)  # [B,V,8,8,3]
    # orient towards the camera (n_z <= 0), which also holds for the 2.5-D proxy
    cr = torch.where(cr[..., 2:3] > 0, -cr, cr)
    n = cr.sum((2, 3))
    # smooth normalisation: a vertex whose edges are collinear has a zero normal, and
    # F.normalize's 1/|n| gradient there was measured at 1e4 x the usual gradient norm
    # (one such batch then froze Adam's step sizes for the rest of training)
    return n * torch.rsqrt((n * n).sum(-1, keepdim=True) + NORMAL_EPS**2)


SHAPE_MODE = "truth"  # "truth": shape terms against the true mesh; "paper": plain regularisers


def mesh_loss(
    preds: list[torch.Tensor],
    gts: list[torch.Tensor],
    gt_masks: list[torch.Tensor],
    v_uv: list[torch.Tensor],
    nbr: list[torch.Tensor],
    nbr_valid: list[torch.Tensor],
    pix: list[torch.Tensor] | None = None,
    intr: torch.Tensor | None = None,
    z_ref: torch.Tensor | None = None,
    shape: str = SHAPE_MODE,
    loc_loss: str = "mse",
    huber_delta: float = HUBER_DELTA_M,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 11: sum_k lambda_k MSE_k + omega1 L_edge + omega2 L_con, on the finest stage's mesh
    (`loc_loss` = "huber" or "l1" replaces MSE_k by that error; `parts["mse{k}"]` is then it).

    preds/gts: normalised depths per stage [B,Vk] (gt in the contract's
    normalisation; the MSE is taken in metres); gt_masks: 1 where the vertex is
    real and has ground truth.

    shape = "paper": L_edge = mean Euclidean length of the predicted mesh's
    lattice edges, L_con = mean 1 - cos between the normals of adjacent
    vertices, both pure regularisers. Measured on our data with omega1 = omega2
    = 2 (models/README.md), they outweigh the data term and flatten the finest
    mesh: its MSE rises while L_con falls.
    shape = "truth" (default): the same two quantities measured against the true
    mesh (the ground-truth depths at the same vertices): L_edge = mean
    | |e_pred| - |e_true| | over edges whose both ends have truth, L_con = mean
    1 - cos(n_pred, n_true) per vertex. They still punish long edges and normal
    flips (the long-tail outliers the paper names) but vanish at the truth, so
    they no longer fight the location term.
    """
    # Location error in metres (the contract's normalised depth times MDC_DEPTH_SCALE_M),
    # the unit the edge term is in; `loc_loss` picks mse (eq. 11), huber or l1.
    loc_terms = [
        _masked_loc(MDC_DEPTH_SCALE_M * p, MDC_DEPTH_SCALE_M * g, m, loc_loss, huber_delta)
        for p, g, m in zip(preds, gts, gt_masks)
    ]
    l_loc = sum(lam * t for lam, t in zip(LAMBDA_STAGE, loc_terms))
    k = len(preds) - 1
    valid = gt_masks[k]
    p_k = None if pix is None else pix[k]
    loc = unproject(preds[k], p_k, intr, z_ref, v_uv[k])
    if shape == "paper":
        nv = nbr_valid[k] * valid.unsqueeze(-1)
        edge = (_gather(loc, nbr[k]) - loc.unsqueeze(2)).norm(dim=-1)  # [B,V,8]
        l_edge = (edge * nv).sum() / nv.sum().clamp(min=1.0)
        n = vertex_normals(loc, nbr[k], nbr_valid[k])
        cos = (_gather(n, nbr[k]) * n.unsqueeze(2)).sum(-1)
        l_con = ((1.0 - cos) * nv).sum() / nv.sum().clamp(min=1.0)
    elif shape == "truth":
        true = unproject(gts[k], p_k, intr, z_ref, v_uv[k])
        both = nbr_valid[k] * valid.unsqueeze(-1) * _gather(valid.unsqueeze(-1), nbr[k])[..., 0]
        e_pred = (_gather(loc, nbr[k]) - loc.unsqueeze(2)).norm(dim=-1)
        e_true = (_gather(true, nbr[k]) - true.unsqueeze(2)).norm(dim=-1)
        l_edge = ((e_pred - e_true).abs() * both).sum() / both.sum().clamp(min=1.0)
        n_pred = vertex_normals(loc, nbr[k], both)
        n_true = vertex_normals(true, nbr[k], both)
        has = (both.sum(-1) >= 2).to(valid.dtype)  # a normal needs two edges
        l_con = ((1.0 - (n_pred * n_true).sum(-1)) * has).sum() / has.sum().clamp(min=1.0)
    else:
        raise ValueError(f"shape = {shape!r}")
    total = l_loc + OMEGA_EDGE * l_edge + OMEGA_CON * l_con
    parts = {"loc": float(l_loc.detach()), "edge": float(l_edge.detach()), "con": float(l_con.detach())}
    parts.update({f"mse{i}": float(t.detach()) for i, t in enumerate(loc_terms)})
    return LAMBDA_MESH * total, parts


def total_loss(l_seg: torch.Tensor, l_mesh: torch.Tensor) -> torch.Tensor:
    """L = L_seg + lambda_m L_mesh (lambda_m already applied in mesh_loss)."""
    return l_seg + l_mesh

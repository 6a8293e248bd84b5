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


def ifst_loss(fg_logit: torch.Tensor, label: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Eq. 10: mean BCE over the real points of the batch (label 1 = foreground)."""
    bce = F.binary_cross_entropy_with_logits(fg_logit, label.to(fg_logit.dtype), reduction="none")
    return (bce * valid).sum() / valid.sum().clamp(min=1.0)


def _masked_mse(pred, gt, mask):
    return (((pred - gt) ** 2) * mask).sum() / mask.sum().clamp(min=1.0)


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
) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 11: sum_k lambda_k MSE_k + omega1 L_edge + omega2 L_con, on the finest stage's mesh.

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
    # MSE in metres (the contract's normalised depth times MDC_DEPTH_SCALE_M), the
    # unit the edge term is in.
    loc_terms = [_masked_mse(MDC_DEPTH_SCALE_M * p, MDC_DEPTH_SCALE_M * g, m) for p, g, m in zip(preds, gts, gt_masks)]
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

"""Train IFST (eq. 10) and MDCNet (eq. 11) on samples from `wysiwyd export-samples`.

    PY=/root/.venvs/torch/bin/python
    $PY train/train.py --stage ifst   --train S/train --val S/val --ckpt train/checkpoints
    $PY train/train.py --stage mdcnet --train S/train_ifst --val S/val_ifst --ckpt train/checkpoints

(`train/run.sh` runs the whole chain.) Seeds are fixed; the script logs the
loss per epoch, evaluates on val after every epoch (IFST: mIoU of eq. 12 with
c = 2 over all val rows; MDCNet: depth MAE in metres over vertices with truth,
boundary vertices separately, next to the `nearest` baseline on the same
vertices), keeps the best epoch and writes `<ckpt>/<model>.pt` =
{config, state_dict, facts} and `<ckpt>/<model>_log.json`. CUDA is used when
present, else CPU with `--threads` threads.

Options beyond the first release (defaults = the first release's training):
- `--init-onnx FILE`: fine-tune from an exported model (e.g. the shipped models/*.onnx).
- `--ifst-loss item` (default `point`): each item's mean BCE, every item of the epoch
  weighted equally (the size-sorted batches otherwise give a 1,000-point item about 15
  times the weight of a 5-point one); `--focal-gamma G`: focal factor (1 - p_t)^G.
- `--loc-loss huber|l1` (default `mse`): MDCNet's location term; `--huber-delta` (m).
- `--select item_bce` (IFST), `--seed`, `--save-epochs` (every epoch's weights).
IFST val also reports per-item fallbacks (< 3 kept rows) and kept background (kept
precision < 0.9), the `wysiwyd eval` buckets over the IFST rows; MDCNet val reports
the MAE per z_ref bin (0-20 / 20-40 / 40+ m).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from samples import IFST_INPUTS, MDC_INPUTS, Samples  # noqa: E402
from wysiwyd_models import IFST, IFSTConfig, MDCNet, MDCNetConfig  # noqa: E402
from wysiwyd_models.losses import (  # noqa: E402
    IFST_REDUCTIONS,
    LAMBDA_STAGE,
    LOC_LOSSES,
    OMEGA_CON,
    OMEGA_EDGE,
    ifst_loss,
    mesh_loss,
)

SEED = 20240601
DEPTH_SCALE = 2.0  # MDC_DEPTH_SCALE_M


def log(msg: str):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def batches_by_size(sizes: np.ndarray, max_cost: int, max_b: int, rng: np.random.Generator | None):
    """Groups of items of similar size (sorted, then cut when B * max size would pass
    max_cost), in shuffled order when rng is given. Padding per batch stays small."""
    order = np.argsort(sizes, kind="stable")
    out, cur, cur_max = [], [], 0
    for i in order:
        m = max(cur_max, int(sizes[i]))
        if cur and (m * (len(cur) + 1) > max_cost or len(cur) >= max_b):
            out.append(cur)
            cur, m = [], int(sizes[i])
        cur.append(int(i))
        cur_max = m
    if cur:
        out.append(cur)
    if rng is not None:
        rng.shuffle(out)
    return out


def init_model(a, kind: str, fresh):
    """The model to train: `fresh()` (seeded init of the --cfg config), or the module
    rebuilt from an exported file (--init-onnx: its config and weights, e.g. the
    shipped models/*.onnx) to fine-tune from."""
    if not a.init_onnx:
        return fresh(), None
    import onnx_weights  # noqa: PLC0415

    if a.cfg:
        raise SystemExit("--cfg and --init-onnx: the config comes from the file")
    model = onnx_weights.load_from_onnx(a.init_onnx)
    if not isinstance(model, IFST if kind == "ifst" else MDCNet):
        raise SystemExit(f"--init-onnx {a.init_onnx}: not an {kind} model")
    return model, os.path.relpath(a.init_onnx)


def save_epoch(a, kind: str, cfg, model, ep: int):
    """--save-epochs: every epoch's weights beside the best one (to pick by another metric)."""
    if a.save_epochs:
        os.makedirs(a.ckpt, exist_ok=True)
        sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        torch.save({"config": asdict(cfg), "state_dict": sd, "facts": None}, os.path.join(a.ckpt, f"{kind}_ep{ep}.pt"))


def to_t(x: dict, device, names) -> dict:
    return {n: torch.from_numpy(x[n]).to(device) for n in names}


def cosine_lr(opt, base: float, step: int, total: int, warm: int):
    if step < warm:
        f = (step + 1) / warm
    else:
        f = 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warm) / max(1, total - warm))))
        f = 0.02 + 0.98 * f
    for g in opt.param_groups:
        g["lr"] = base * f


# ---------------------------------------------------------------- IFST


# Per item, as `wysiwyd eval`'s breakdown sorts instances (crates/wysiwyd-data/src/eval/breakdown.rs):
# fewer than MIN_KEPT kept rows -> the service falls back; else kept precision below
# KEPT_BG_PRECISION -> "kept background". Here over the item's IFST rows (the frustum,
# subsampled to IFST_MAX_POINTS only for large items), so a val-side proxy of those counts.
MIN_KEPT = 3
KEPT_BG_PRECISION = 0.9


def eval_ifst(model, s: Samples, device, max_cost: int) -> dict:
    """Eq. 12 (c = 2) over every real row of the val set, threshold sigmoid > 0.5; the
    item-mean BCE; per-item counts of fallbacks (< 3 kept) and kept background
    (>= 3 kept, precision < 0.9), also among items whose rows hold < 3 foreground
    points (where keeping nothing is the right answer)."""
    model.eval()
    tp = fp = fn = tn = 0
    loss_sum = n_sum = 0.0
    item_bce = 0.0
    n_fallback = n_kept_bg = n_items = n_fg_lt3 = n_fg_lt3_bg = 0
    sizes = np.array([s.ifst_len(i) for i in range(s.n_ifst)])
    with torch.no_grad():
        for items in batches_by_size(sizes, max_cost, 64, None):
            x = s.ifst_batch(items)
            t = to_t(x, device, IFST_INPUTS + ["label"])
            logit = model(*[t[n] for n in IFST_INPUTS])
            v = t["valid"] > 0.5
            loss_sum += float(ifst_loss(logit, t["label"], t["valid"])) * float(v.sum())
            n_sum += float(v.sum())
            pred = (logit > 0) & v
            lab = (t["label"] > 0.5) & v
            tp += int((pred & lab).sum())
            fp += int((pred & ~lab).sum())
            fn += int((~pred & lab & v).sum())
            tn += int((~pred & ~lab & v).sum())
            item_bce += float(ifst_loss(logit, t["label"], t["valid"], "item")) * len(items)
            kept = pred.sum(-1)
            ktp = (pred & lab).sum(-1)
            nfg = lab.sum(-1)
            fb = kept < MIN_KEPT
            bg = ~fb & (ktp.float() < KEPT_BG_PRECISION * kept.float())
            n_items += len(items)
            n_fallback += int(fb.sum())
            n_kept_bg += int(bg.sum())
            n_fg_lt3 += int((nfg < MIN_KEPT).sum())
            n_fg_lt3_bg += int((bg & (nfg < MIN_KEPT)).sum())
    iou_fg = tp / max(1, tp + fp + fn)
    iou_bg = tn / max(1, tn + fp + fn)
    return {
        "loss": loss_sum / max(1.0, n_sum),
        "miou": 0.5 * (iou_fg + iou_bg),
        "iou_fg": iou_fg,
        "iou_bg": iou_bg,
        "acc": (tp + tn) / max(1, tp + tn + fp + fn),
        "rows": tp + tn + fp + fn,
        "fg_share": (tp + fn) / max(1, tp + tn + fp + fn),
        "item_bce": item_bce / max(1, n_items),
        "items": n_items,
        "fallback": n_fallback,
        "kept_bg": n_kept_bg,
        "fg_lt3_items": n_fg_lt3,
        "fg_lt3_kept_bg": n_fg_lt3_bg,
    }


def train_ifst(a, device) -> dict:
    tr, va = Samples(a.train), Samples(a.val)
    cfg = IFSTConfig(**json.loads(a.cfg or "{}"))
    torch.manual_seed(a.seed)
    model, init_from = init_model(a, "ifst", lambda: IFST(cfg))
    cfg = model.cfg
    model = model.to(device)
    n_params = sum(p.numel() for p in model.parameters())
    log(f"IFST {cfg.to_json()} params {n_params}; train {tr.n_ifst} items / {len(tr.a['ifst_label'])} rows, "
        f"val {va.n_ifst} items / {len(va.a['ifst_label'])} rows, fg share {tr.a['ifst_label'].mean():.3f}")
    sizes = np.array([tr.ifst_len(i) for i in range(tr.n_ifst)])
    rng = np.random.default_rng(a.seed)
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    steps_per_epoch = len(batches_by_size(sizes, a.max_cost, a.max_b, None))
    total = steps_per_epoch * a.epochs
    # --ifst-loss item: batches hold items of similar size (128 items of <= 10 points, 8 of
    # 1,000), so a mean per batch, over points or over items alike, gives each step equal
    # weight and a large item ~15 times a small one's. Scaling the batch's item mean by
    # its item count over the mean count per batch gives every item of the epoch the
    # same weight, whatever batch it lands in.
    items_per_step = tr.n_ifst / max(1, steps_per_epoch)
    best, hist, step, t0 = None, [], 0, time.time()
    ev0 = None
    if init_from:
        ev0 = eval_ifst(model, va, device, a.max_cost)
        log(f"ifst before training ({init_from}): val bce {ev0['loss']:.4f}  item bce {ev0['item_bce']:.4f}  "
            f"val mIoU {ev0['miou']:.4f} (fg {ev0['iou_fg']:.4f} bg {ev0['iou_bg']:.4f})  "
            f"items {ev0['items']}: fallback {ev0['fallback']} kept-bg {ev0['kept_bg']} "
            f"(fg<3: {ev0['fg_lt3_items']} items, kept-bg {ev0['fg_lt3_kept_bg']})")
    for ep in range(a.epochs):
        model.train()
        tl, tn = 0.0, 0
        for items in batches_by_size(sizes, a.max_cost, a.max_b, rng):
            x = tr.ifst_batch(items)
            t = to_t(x, device, IFST_INPUTS + ["label"])
            cosine_lr(opt, a.lr, step, total, warm=min(200, total // 10))
            loss = ifst_loss(model(*[t[n] for n in IFST_INPUTS]), t["label"], t["valid"], a.ifst_loss, a.focal_gamma)
            if a.ifst_loss == "item":
                loss = loss * (len(items) / items_per_step)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            tl += loss.item() * (items_per_step if a.ifst_loss == "item" else len(items))
            tn += len(items)
            step += 1
            if a.time_limit and time.time() - t0 > a.time_limit:
                break
        ev = eval_ifst(model, va, device, a.max_cost)
        rec = {"epoch": ep + 1, "train_loss": tl / max(1, tn), **{f"val_{k}": v for k, v in ev.items()}, "elapsed_s": time.time() - t0}
        hist.append(rec)
        log(f"ifst epoch {ep + 1}: train loss {rec['train_loss']:.4f}  val bce {ev['loss']:.4f}  item bce {ev['item_bce']:.4f}  "
            f"val mIoU {ev['miou']:.4f} (fg {ev['iou_fg']:.4f} bg {ev['iou_bg']:.4f})  acc {ev['acc']:.4f}  "
            f"fallback {ev['fallback']} kept-bg {ev['kept_bg']} (fg<3: {ev['fg_lt3_kept_bg']})  {rec['elapsed_s']:.0f}s")
        save_epoch(a, "ifst", cfg, model, ep + 1)
        if best is None or (ev["miou"] > best["val_miou"] if a.select == "miou" else ev["item_bce"] < best["val_item_bce"]):
            best = rec
            best_sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if a.time_limit and time.time() - t0 > a.time_limit:
            log("time limit reached")
            break
    loss_name = "eq. 10 BCE" + (", each item's mean, every item weighted equally" if a.ifst_loss == "item" else "")
    if a.focal_gamma > 0:
        loss_name += f", focal gamma {a.focal_gamma}"
    facts = {
        "loss": loss_name,
        "init": init_from or "seeded init",
        "train_samples": os.path.relpath(a.train),
        "val_samples": os.path.relpath(a.val),
        "train_source": tr.index.get("source"),
        "val_source": va.index.get("source"),
        "train_items": tr.n_ifst,
        "train_rows": int(len(tr.a["ifst_label"])),
        "epochs": len(hist),
        "best_epoch": best["epoch"],
        "selected_by": "val mIoU" if a.select == "miou" else "val item-mean BCE",
        "optimizer": f"AdamW lr {a.lr} cosine, wd 1e-4, clip 1.0, batch <= {a.max_b} items / {a.max_cost} padded points",
        "seed": a.seed,
        "device": str(device),
        "machine": machine(),
        "train_seconds": round(time.time() - t0, 1),
        "final_train_loss": round(hist[-1]["train_loss"], 5),
        "val_bce": round(best["val_loss"], 5),
        "val_miou": round(best["val_miou"], 5),
        "params": n_params,
    }
    return {"model": "ifst", "config": asdict(cfg), "state_dict": best_sd, "facts": facts, "history": hist,
            "before_training": ev0}  # fmt: skip


def machine() -> dict:
    """What a run's floating point depends on besides its code and data: two
    machines with different vector units take different kernels, and the
    same recipe then follows another trajectory (models/README.md, "The
    quality issue's goals, one by one"), so every checkpoint records it."""
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "cpu": cpu,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }


# ---------------------------------------------------------------- MDCNet

MDC_EXTRA = [f"v{k}_{n}" for k in range(3) for n in ("target", "tvalid", "pix", "boundary")] + ["v2_nearest_z", "z_ref", "intr"]


def mdc_forward(model, t):
    return model(*[t[n] for n in MDC_INPUTS])


# Vertices whose true depth lies beyond the contract's lidar depth clip (|z - z_ref| >
# MDC_DEPTH_CLIP * MDC_DEPTH_SCALE_M = 8 m) are left out of the loss: there IFST kept
# mostly background, z_ref sits on it, every lidar input saturates, and no model of
# these inputs can reach the truth. Measured: 1 % of the val items carried 82 % of
# the squared error and stopped MDCNet from learning anything. They stay in the MAE.
TARGET_CLIP = 4.0


def mdc_loss(preds, t, loc_loss: str = "mse", huber_delta: float = 0.2):
    gts = [t[f"v{k}_target"] for k in range(3)]
    masks = [t[f"v{k}_tvalid"] * t[f"v{k}_valid"] * (t[f"v{k}_target"].abs() <= TARGET_CLIP) for k in range(3)]
    return mesh_loss(
        list(preds), gts, masks,
        [t[f"v{k}_uv"] for k in range(3)],
        [t[f"v{k}_nbr"] for k in range(3)],
        [t[f"v{k}_nbr_valid"] for k in range(3)],
        pix=[t[f"v{k}_pix"] for k in range(3)], intr=t["intr"], z_ref=t["z_ref"],
        loc_loss=loc_loss, huber_delta=huber_delta,
    )  # fmt: skip


def eval_mdc(model, s: Samples, device, max_cost: int, loc_loss: str = "mse", huber_delta: float = 0.2) -> dict:
    """Depth MAE (m) over V2 vertices with truth, boundary ones separately, next to the
    `nearest` baseline and the nearest-kept-lidar init on the same vertices; also per
    item distance bin (by z_ref, the median kept depth: a proxy of the eval's bins)."""
    model.eval()
    acc = {k: 0.0 for k in ("err", "n", "berr", "bn", "near", "bnear", "nn", "bnn", "init", "loss", "items",
                            "rerr", "rinit", "rn")}  # fmt: skip
    bins = {"0-20m": (0.0, 20.0), "20-40m": (20.0, 40.0), "40m+": (40.0, float("inf"))}
    for b in bins:
        acc[f"err_{b}"] = acc[f"n_{b}"] = acc[f"init_{b}"] = 0.0
    sizes = np.array([s.mdc_sizes(j)[3] for j in range(s.n_mdc)])
    with torch.no_grad():
        for items in batches_by_size(sizes, max_cost, 64, None):
            x = s.mdc_batch(items)
            t = to_t(x, device, MDC_INPUTS + MDC_EXTRA)
            preds = mdc_forward(model, t)
            loss, _ = mdc_loss(preds, t, loc_loss, huber_delta)
            acc["loss"] += float(loss) * len(items)
            acc["items"] += len(items)
            m = t["v2_tvalid"] * t["v2_valid"]
            bm = m * t["v2_boundary"]
            err = (preds[2] - t["v2_target"]).abs() * DEPTH_SCALE
            acc["err"] += float((err * m).sum())
            acc["n"] += float(m.sum())
            acc["berr"] += float((err * bm).sum())
            acc["bn"] += float(bm.sum())
            z_true = t["z_ref"][:, None] + DEPTH_SCALE * t["v2_target"]
            near = t["v2_nearest_z"]
            ok = torch.isfinite(near)
            nm = m * ok
            nerr = torch.where(ok, (near - z_true).abs(), torch.zeros_like(near))
            acc["near"] += float((nerr * nm).sum())
            acc["nn"] += float(nm.sum())
            acc["bnear"] += float((nerr * nm * t["v2_boundary"]).sum())
            acc["bnn"] += float((nm * t["v2_boundary"]).sum())
            knn0 = t["v2_knn"][:, :, 0]
            init = torch.gather(t["lidar_depth"], 1, knn0)
            ierr = (init - t["v2_target"]).abs() * DEPTH_SCALE
            acc["init"] += float((ierr * m).sum())
            # reachable: truth inside the contract's depth clip (what the loss trains on)
            rm = m * (t["v2_target"].abs() <= TARGET_CLIP)
            acc["rerr"] += float((err * rm).sum())
            acc["rinit"] += float((ierr * rm).sum())
            acc["rn"] += float(rm.sum())
            for b, (lo, hi) in bins.items():
                bm_ = m * ((t["z_ref"] >= lo) & (t["z_ref"] < hi)).to(m.dtype)[:, None]
                acc[f"err_{b}"] += float((err * bm_).sum())
                acc[f"init_{b}"] += float((ierr * bm_).sum())
                acc[f"n_{b}"] += float(bm_.sum())
    f = lambda a_, b_: a_ / max(1.0, b_)  # noqa: E731
    return {
        "loss": f(acc["loss"], acc["items"]),
        "mae_m": f(acc["err"], acc["n"]),
        "mae_boundary_m": f(acc["berr"], acc["bn"]),
        "nearest_mae_m": f(acc["near"], acc["nn"]),
        "nearest_mae_boundary_m": f(acc["bnear"], acc["bnn"]),
        "kept_nearest_mae_m": f(acc["init"], acc["n"]),
        "mae_reachable_m": f(acc["rerr"], acc["rn"]),
        "kept_nearest_mae_reachable_m": f(acc["rinit"], acc["rn"]),
        "reachable_vertices": int(acc["rn"]),
        **{f"mae_{b}_m": f(acc[f"err_{b}"], acc[f"n_{b}"]) for b in bins},
        **{f"kept_nearest_mae_{b}_m": f(acc[f"init_{b}"], acc[f"n_{b}"]) for b in bins},
        "vertices": int(acc["n"]),
        "boundary_vertices": int(acc["bn"]),
    }


def mdc_train_batches(trs, max_cost: int, max_b: int):
    """Batches of similar size within each training folder (a folder is one set of caps, so
    its items share a lattice scale), every folder's batches in one list: (folder index,
    items). Built once; each epoch shuffles a copy (the same order batches_by_size's own
    shuffle gave for one folder)."""
    out = []
    for k, s in enumerate(trs):
        sizes = np.array([s.mdc_sizes(j)[3] for j in range(s.n_mdc)])
        out.extend((k, items) for items in batches_by_size(sizes, max_cost, max_b, None))
    return out


def train_mdc(a, device) -> dict:
    # Several training folders (comma-separated): the same instances cut at other caps
    # (export-samples --mdc-max-vertices), so one set of weights serves every lattice size.
    trs = [Samples(p) for p in a.train.split(",")]
    tr, va = trs[0], Samples(a.val)
    extra = [(os.path.basename(os.path.normpath(p)), Samples(p)) for p in (a.val_extra or "").split(",") if p]
    cfg = MDCNetConfig(**json.loads(a.cfg or "{}"))
    torch.manual_seed(a.seed + 1)
    model, init_from = init_model(a, "mdcnet", lambda: MDCNet(cfg))
    cfg = model.cfg
    model = model.to(device)
    n_params = sum(p.numel() for p in model.parameters())
    n_train = sum(s.n_mdc for s in trs)
    log(f"MDCNet {cfg.to_json()} params {n_params}; train {n_train} items ({len(trs)} folder(s)), "
        f"val {va.n_mdc} items; train V2 with truth {np.mean([s.a['v2_target_valid'].mean() for s in trs]):.3f}")
    rng = np.random.default_rng(a.seed + 1)
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    batches = mdc_train_batches(trs, a.max_cost, a.max_b)
    steps_per_epoch = len(batches)
    total = steps_per_epoch * a.epochs
    best, hist, step, t0 = None, [], 0, time.time()
    ev0 = eval_mdc(model, va, device, a.max_cost, a.loc_loss, a.huber_delta)
    log(f"mdcnet before training ({init_from or 'seeded init'}): val MAE {ev0['mae_m']:.4f} m; "
        f"nearest baseline {ev0['nearest_mae_m']:.4f} m "
        f"(boundary {ev0['nearest_mae_boundary_m']:.4f}); nearest kept lidar {ev0['kept_nearest_mae_m']:.4f} m; "
        f"by z_ref 0-20/20-40/40+ {ev0['mae_0-20m_m']:.4f}/{ev0['mae_20-40m_m']:.4f}/{ev0['mae_40m+_m']:.4f} m; "
        f"reachable {ev0['mae_reachable_m']:.4f} m vs nearest kept {ev0['kept_nearest_mae_reachable_m']:.4f} m")
    for ep in range(a.epochs):
        model.train()
        tl, tn, parts_sum = 0.0, 0, {}
        order = list(batches)
        rng.shuffle(order)
        for k, items in order:
            x = trs[k].mdc_batch(items)
            t = to_t(x, device, MDC_INPUTS + MDC_EXTRA)
            cosine_lr(opt, a.lr, step, total, warm=min(200, total // 10))
            loss, parts = mdc_loss(mdc_forward(model, t), t, a.loc_loss, a.huber_delta)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            tl += loss.item() * len(items)
            tn += len(items)
            for k, v in parts.items():
                parts_sum[k] = parts_sum.get(k, 0.0) + v * len(items)
            step += 1
            if a.time_limit and time.time() - t0 > a.time_limit:
                break
        ev = eval_mdc(model, va, device, a.max_cost, a.loc_loss, a.huber_delta)
        parts_mean = {k: v / max(1, tn) for k, v in parts_sum.items()}
        rec = {"epoch": ep + 1, "train_loss": tl / max(1, tn), "train_parts": parts_mean,
               **{f"val_{k}": v for k, v in ev.items()}, "elapsed_s": time.time() - t0}  # fmt: skip
        hist.append(rec)
        log(f"mdcnet epoch {ep + 1}: train L {rec['train_loss']:.4f} (loc {parts_mean['loc']:.4f} edge {parts_mean['edge']:.4f} "
            f"con {parts_mean['con']:.4f})  val L {ev['loss']:.4f}  val MAE {ev['mae_m']:.4f} m (boundary {ev['mae_boundary_m']:.4f}) "
            f"vs nearest {ev['nearest_mae_m']:.4f} m; by z_ref 0-20/20-40/40+ {ev['mae_0-20m_m']:.4f}/{ev['mae_20-40m_m']:.4f}/"
            f"{ev['mae_40m+_m']:.4f} m; reachable {ev['mae_reachable_m']:.4f} m  {rec['elapsed_s']:.0f}s")
        for name, s in extra:
            ex = eval_mdc(model, s, device, a.max_cost, a.loc_loss, a.huber_delta)
            rec[f"extra_{name}"] = ex
            log(f"  {name}: val MAE {ex['mae_m']:.4f} m vs nearest kept {ex['kept_nearest_mae_m']:.4f} m; "
                f"reachable {ex['mae_reachable_m']:.4f} m vs {ex['kept_nearest_mae_reachable_m']:.4f} m")
        save_epoch(a, "mdcnet", cfg, model, ep + 1)
        if best is None or ev["mae_m"] < best["val_mae_m"]:
            best = rec
            best_sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if a.time_limit and time.time() - t0 > a.time_limit:
            log("time limit reached")
            break
    loc_name = {"mse": "MSE", "huber": f"Huber(delta {a.huber_delta} m)", "l1": "L1"}[a.loc_loss]
    facts = {
        "loss": f"eq. 11: sum_k lambda_k {loc_name}_k (lambda {list(LAMBDA_STAGE)}) + {OMEGA_EDGE} L_edge "
                f"+ {OMEGA_CON} L_con, lambda_m 1.0",
        "init": init_from or "seeded init",
        "train_samples": ",".join(os.path.relpath(p) for p in a.train.split(",")),
        "val_samples": os.path.relpath(a.val),
        "train_source": tr.index.get("source"),
        "val_source": va.index.get("source"),
        "kept_from": tr.index.get("kept_from"),
        "train_items": n_train,
        "epochs": len(hist),
        "best_epoch": best["epoch"],
        "optimizer": f"AdamW lr {a.lr} cosine, wd 1e-4, clip 1.0, batch <= {a.max_b} items / {a.max_cost} padded V2",
        "seed": a.seed + 1,
        "device": str(device),
        "machine": machine(),
        "train_seconds": round(time.time() - t0, 1),
        "final_train_loss": round(hist[-1]["train_loss"], 5),
        "val_mae_m": round(best["val_mae_m"], 5),
        "val_mae_boundary_m": round(best["val_mae_boundary_m"], 5),
        "val_nearest_mae_m": round(best["val_nearest_mae_m"], 5),
        "params": n_params,
    }
    return {"model": "mdcnet", "config": asdict(cfg), "state_dict": best_sd, "facts": facts, "history": hist,
            "before_training": ev0}  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stage", choices=["ifst", "mdcnet"], required=True)
    ap.add_argument("--train", required=True,
                    help="sample folder (export-samples --out); MDCNet: several, comma-separated (e.g. the same "
                         "frames cut at two --mdc-max-vertices)")  # fmt: skip
    ap.add_argument("--val", required=True, help="val sample folder (chooses the best epoch)")
    ap.add_argument("--val-extra", help="MDCNet: more val folders, comma-separated, scored and logged each epoch")
    ap.add_argument("--ckpt", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "checkpoints"))
    ap.add_argument("--cfg", help="JSON overrides of the model config")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--max-cost", type=int, default=16384, help="padded points (IFST) / V2 vertices (MDCNet) per batch")
    ap.add_argument("--max-b", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--time-limit", type=float, default=0.0, help="stop after this many seconds (0 = none)")
    ap.add_argument("--init-onnx", metavar="FILE.onnx", help="start from an exported model's config and weights (fine-tune)")
    ap.add_argument("--ifst-loss", choices=IFST_REDUCTIONS, default="point",
                    help="IFST BCE: mean over all points of the batch (eq. 10), or each item's mean with every "
                         "item of the epoch weighted equally")  # fmt: skip
    ap.add_argument("--focal-gamma", type=float, default=0.0, help="IFST: focal term (1 - p_t)^gamma on the BCE (0 = off)")
    ap.add_argument("--loc-loss", choices=LOC_LOSSES, default="mse", help="MDCNet location term of eq. 11")
    ap.add_argument("--huber-delta", type=float, default=0.2, help="MDCNet: Huber threshold in metres (--loc-loss huber)")
    ap.add_argument("--select", choices=["miou", "item_bce"], default="miou",
                    help="IFST: keep the epoch with the best val mIoU over all rows, or the lowest val item-mean BCE")  # fmt: skip
    ap.add_argument("--seed", type=int, default=SEED, help="init and batch-order seed (MDCNet uses seed + 1)")
    ap.add_argument("--save-epochs", action="store_true", help="also write <ckpt>/<model>_ep<N>.pt after every epoch")
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    np.random.seed(a.seed)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cpu":
        torch.set_num_threads(a.threads)
    if a.stage == "ifst" and "," in a.train:
        ap.error("--train takes one folder for --stage ifst")
    out = train_ifst(a, device) if a.stage == "ifst" else train_mdc(a, device)
    os.makedirs(a.ckpt, exist_ok=True)
    path = os.path.join(a.ckpt, f"{out['model']}.pt")
    torch.save({"config": out["config"], "state_dict": out["state_dict"], "facts": out["facts"]}, path)
    with open(os.path.join(a.ckpt, f"{out['model']}_log.json"), "w") as f:
        json.dump({k: v for k, v in out.items() if k != "state_dict"}, f, indent=1)
    log(f"wrote {path}: {json.dumps(out['facts'])}")


if __name__ == "__main__":
    main()

"""Latency of IFST + MDCNet on the reference frame's real tensors, batched as the Rust batcher does.

    wysiwyd export-samples --reference --out /tmp/ref
    /root/.venvs/torch/bin/python train/bench_ref.py --samples /tmp/ref [--models models] [--reps 20]

Per model: the frame's items grouped by size class (cap max(1, 8192 // class)
per batch, as `BatchConfig::*_default`), each batch padded to its largest item
(as the service has since 2026-12-21; `contract::IFST_BUCKETS`, `MDC_BUCKETS`),
run in ONNX Runtime (CPU EP, `--threads` intra-op threads, default 2; the
service runs two sessions of 1 each), inter-op 1, sequential. Reports per batch
the min and median wall ms over `reps` and the frame total (sum of batch
medians, as one worker runs them back to back). `--ifst-cfg/--mdc-cfg` JSON
time an untrained variant instead (exported to a temp dir), for sizing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np
import onnxruntime as ort

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from samples import IFST_INPUTS, MDC_INPUTS, Samples, service_batches  # noqa: E402

# The service's size classes (crates/wysiwyd-core/src/contract/mod.rs).
IFST_BUCKETS = [32, 64, 128, 256, 384, 512, 768, 1024, 1536, 2048]
MDC_BUCKETS = [64, 128, 192, 256, 384, 512, 768, 1024]


def session(path: str, threads: int = 2):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def time_batches(sess, batches, names, outputs, reps: int):
    rows = []
    for bucket, feeds in batches:
        x = {n: feeds[n] for n in names}
        sess.run(outputs, x)  # warm
        ts, cs = [], []
        for _ in range(reps):
            c0, t0 = time.process_time(), time.perf_counter()
            sess.run(outputs, x)
            ts.append((time.perf_counter() - t0) * 1e3)
            cs.append((time.process_time() - c0) * 1e3)
        rows.append((bucket, len(feeds[names[0]]), float(np.min(ts)), float(np.median(ts)), float(np.min(cs))))
    return rows


def ifst_batches(s: Samples, max_cost: int):
    lens = [s.ifst_len(i) for i in range(s.n_ifst)]
    return [(bk, s.ifst_batch(items)) for bk, items in service_batches(lens, IFST_BUCKETS, max_cost)]


def mdc_batches(s: Samples, max_cost: int):
    v2 = [s.mdc_sizes(j)[3] for j in range(s.n_mdc)]
    return [(bk, s.mdc_batch(items)) for bk, items in service_batches(v2, MDC_BUCKETS, max_cost)]


def export_variant(kind: str, cfg_json: str, out_dir: str) -> str:
    import export
    from wysiwyd_models import IFST, IFSTConfig, MDCNet, MDCNetConfig

    cfg = json.loads(cfg_json)
    rng = np.random.default_rng(0)
    from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs

    if kind == "ifst":
        m = IFST(IFSTConfig(**cfg)).eval()
        p = os.path.join(out_dir, "ifst.onnx")
        export.export_one(m, ifst_inputs([100, 60], 128, rng), IFST_INPUT_ORDER, ["fg_logit"], export.ifst_dynamic_axes(), p)
    else:
        m = MDCNet(MDCNetConfig(**cfg)).eval()
        p = os.path.join(out_dir, "mdcnet.onnx")
        export.export_one(m, mdcnet_inputs([120, 50], [40, 10], rng), MDC_INPUT_ORDER, export.MDC_OUTPUTS, export.mdc_dynamic_axes(), p)
    return p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", required=True)
    ap.add_argument("--models", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "models"))
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-cost", type=int, default=8192)
    ap.add_argument("--ifst-cfg", help="JSON of IFSTConfig fields: time this untrained variant")
    ap.add_argument("--mdc-cfg", help="JSON of MDCNetConfig fields: time this untrained variant")
    ap.add_argument("--only", choices=["ifst", "mdcnet"])
    a = ap.parse_args()
    s = Samples(a.samples)
    tmp = tempfile.mkdtemp()
    total = {}
    for kind in ["ifst", "mdcnet"]:
        if a.only and a.only != kind:
            continue
        cfg = a.ifst_cfg if kind == "ifst" else a.mdc_cfg
        path = export_variant(kind, cfg, tmp) if cfg else os.path.join(a.models, f"{kind}.onnx")
        sess = session(path, a.threads)
        if kind == "ifst":
            rows = time_batches(sess, ifst_batches(s, a.max_cost), IFST_INPUTS, ["fg_logit"], a.reps)
        else:
            rows = time_batches(sess, mdc_batches(s, a.max_cost), MDC_INPUTS, ["depth0", "depth1", "depth2"], a.reps)
        for bk, b, mn, med, cpu in rows:
            print(f"{kind:6} bucket {bk:5} B {b:2}: wall min {mn:7.2f} ms  median {med:7.2f} ms  cpu min {cpu:7.2f} ms")
        total[kind] = tuple(sum(r[i] for r in rows) for i in (2, 3, 4))
        w, m, c = total[kind]
        print(f"{kind:6} frame total: wall min-sum {w:.1f} ms, median-sum {m:.1f} ms, cpu min-sum {c:.1f} ms")
    if len(total) == 2:
        w, m, c = (total["ifst"][i] + total["mdcnet"][i] for i in range(3))
        print(f"both: wall min-sum {w:.1f} ms, median-sum {m:.1f} ms, cpu min-sum {c:.1f} ms")
    print(json.dumps({"load_avg": os.getloadavg()}))


if __name__ == "__main__":
    main()

"""Latency of the exported ONNX files in onnxruntime (CPU, intra-op threads 2).

    /root/.venvs/torch/bin/python train/bench.py [--models models] [--reps 10] [--quick]

Prints a markdown table: model, B, bucket, median and min ms. Inputs come from
synth.py (contract-valid; IFST rows filled to the bucket, MDCNet V2 filled to
the bucket with T = 200 lidar points per instance).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import onnxruntime as ort

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from wysiwyd_models.synth import IFST_INPUT_ORDER, MDC_INPUT_ORDER, ifst_inputs, mdcnet_inputs  # noqa: E402


def session(path, threads):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # no spin-waiting: the process CPU time then measures real work, which is far
    # less disturbed than wall time when other jobs share the 2 cores
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def timeit(sess, feed, reps):
    sess.run(None, feed)  # warm-up
    ts, cs = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        sess.run(None, feed)
        ts.append((time.perf_counter() - t0) * 1e3)
        cs.append((time.process_time() - c0) * 1e3)
    return float(np.median(ts)), float(np.min(ts)), float(np.min(cs))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default=os.path.join(os.path.dirname(__file__), "..", "models"))
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="only the budget workload")
    a = ap.parse_args()
    rng = np.random.default_rng(1)
    si = session(os.path.join(a.models, "ifst.onnx"), a.threads)
    sm = session(os.path.join(a.models, "mdcnet.onnx"), a.threads)
    print(f"onnxruntime {ort.__version__}, intra-op threads {a.threads}, load avg {os.getloadavg()[0]:.2f}")
    print("CPU-time = process CPU time (all threads); wall ~ CPU-time / threads on idle cores")
    print("| model | B | bucket | T | wall median ms | wall min ms | CPU-time min ms |")
    print("|---|---|---|---|---|---|---|")
    ifst_grid = [(12, 512)] if a.quick else [(b, p) for b in (1, 4, 12) for p in (128, 256, 512, 1024, 2048)]
    for b, p in ifst_grid:
        x = ifst_inputs([p] * b, p, rng)
        med, mn, cpu = timeit(si, {n: x[n] for n in IFST_INPUT_ORDER}, a.reps)
        print(f"| ifst | {b} | P={p} | - | {med:.1f} | {mn:.1f} | {cpu:.1f} |", flush=True)
    mdc_grid = [(12, 512), (12, 1024)] if a.quick else [(b, v) for b in (1, 4, 12) for v in (64, 128, 256, 512, 1024)]
    for b, v in mdc_grid:
        if a.quick is False and b * v > 12 * 1024:
            continue
        x = mdcnet_inputs([v] * b, [200] * b, rng)
        med, mn, cpu = timeit(sm, {n: x[n] for n in MDC_INPUT_ORDER}, a.reps)
        shapes = "/".join(str(x[f"v{k}_uv"].shape[1]) for k in range(3))
        print(f"| mdcnet | {b} | V2={v} (V0/V1/V2 {shapes}) | {x['lidar_uv'].shape[1]} | {med:.1f} | {mn:.1f} | {cpu:.1f} |", flush=True)


if __name__ == "__main__":
    main()

"""Per-op and per-scope ONNX Runtime profile of the models on the reference frame's batches.

    wysiwyd export-samples --reference --out /tmp/ref
    /root/.venvs/torch/bin/python train/profile_ops.py --samples /tmp/ref [--models models] [--passes 20]

Runs each model's batches (grouped and padded as `bench_ref.py` does, i.e. as
the service batches one frame) `--passes` times in a session with ORT's
profiler on (1 intra-op thread unless `--threads`), then sums the node kernel
times per op type and per torch module scope (the node names the TorchScript
exporter writes, `/stages.0/agg/...`), per frame. The profiler inflates
absolute times; read the shares. Also prints the node count after ORT's
optimisation, which is what each run pays per-node overhead on.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile

import onnx
import onnxruntime as ort

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_ref import ifst_batches, mdc_batches  # noqa: E402
from samples import IFST_INPUTS, MDC_INPUTS, Samples  # noqa: E402


def optimised_nodes(path: str, level=ort.GraphOptimizationLevel.ORT_ENABLE_ALL) -> collections.Counter:
    """Op-type counts of the graph ORT runs at `level` (the service's is ALL), from the
    optimised model ORT writes out at session creation."""
    with tempfile.TemporaryDirectory() as tmp:
        so = ort.SessionOptions()
        so.graph_optimization_level = level
        so.optimized_model_filepath = os.path.join(tmp, "opt.onnx")
        so.log_severity_level = 3
        ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        m = onnx.load(so.optimized_model_filepath)
    return collections.Counter(n.op_type for n in m.graph.node)


def scope_of(name: str, depth: int) -> str:
    parts = [p for p in name.split("/") if p]
    return "/".join(parts[: min(depth, max(len(parts) - 1, 1))]) or name


def profile(path: str, batches, names, outputs, passes: int, threads: int, depth: int):
    with tempfile.TemporaryDirectory() as tmp:
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(tmp, "prof")
        sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        feeds = [{n: f[n] for n in names} for _, f in batches]
        for x in feeds:  # warm-up, dropped below
            sess.run(outputs, x)
        for _ in range(passes):
            for x in feeds:
                sess.run(outputs, x)
        prof = sess.end_profiling()
        with open(prof) as f:
            events = json.load(f)
    runs = [e for e in events if e.get("name") == "model_run"]
    warm = len(feeds)
    t0 = runs[warm]["ts"] if len(runs) > warm else 0
    by_op: collections.Counter = collections.Counter()
    n_op: collections.Counter = collections.Counter()
    by_scope: collections.Counter = collections.Counter()
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time") or e["ts"] < t0:
            continue
        op = e["args"].get("op_name", "?")
        by_op[op] += e["dur"]
        n_op[op] += 1
        by_scope[scope_of(e["name"][: -len("_kernel_time")], depth)] += e["dur"]
    run_us = sum(r["dur"] for r in runs[warm:])
    return by_op, n_op, by_scope, run_us


def report(kind, path, by_op, n_op, by_scope, run_us, passes, top):
    total = sum(by_op.values())
    nodes = optimised_nodes(path)
    print(f"## {kind}: {path}")
    print(f"nodes after ORT optimisation: {sum(nodes.values())}  ({', '.join(f'{k} {v}' for k, v in nodes.most_common(8))})")
    print(f"kernels {total / passes / 1e3:.2f} ms / frame, model_run {run_us / passes / 1e3:.2f} ms / frame")
    print("| op | share | ms / frame | nodes / frame |\n|---|---|---|---|")
    for op, us in by_op.most_common(top):
        print(f"| {op} | {100 * us / total:.1f} % | {us / passes / 1e3:.2f} | {n_op[op] // passes} |")
    print("| scope | share | ms / frame |\n|---|---|---|")
    for sc, us in by_scope.most_common(top):
        print(f"| {sc} | {100 * us / total:.1f} % | {us / passes / 1e3:.2f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", required=True, help="folder from `wysiwyd export-samples --reference`")
    ap.add_argument("--models", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "models"))
    ap.add_argument("--passes", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--depth", type=int, default=3, help="scope depth of the per-scope table")
    ap.add_argument("--top", type=int, default=14)
    ap.add_argument("--only", choices=["ifst", "mdcnet"])
    a = ap.parse_args()
    s = Samples(a.samples)
    for kind in ["ifst", "mdcnet"]:
        if a.only and a.only != kind:
            continue
        path = os.path.join(a.models, f"{kind}.onnx")
        if kind == "ifst":
            batches, names, outputs = ifst_batches(s, 8192), IFST_INPUTS, ["fg_logit"]
        else:
            batches, names, outputs = mdc_batches(s, 8192), MDC_INPUTS, ["depth0", "depth1", "depth2"]
        res = profile(path, batches, names, outputs, a.passes, a.threads, a.depth)
        report(kind, path, *res, a.passes, a.top)
    print(json.dumps({"load_avg": os.getloadavg()}))


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""The hostile requests of the overload work (README "Under load"), measured.

Spawns `wysiwyd serve` on free loopback ports, sends each request below over
gRPC (unary) and HTTP (application/x-protobuf), and prints per request and
transport: the wall time to the answer, the status, the field and reason the
error names, and at the end the server's peak RSS (VmHWM). Every request is
legal field by field; the service must refuse it up front, on its estimated
work or response size, rather than compute it.

    .venv/bin/python scripts/hostile.py [--bin target/release/wysiwyd] [--calib CALIB.txt]

Needs the Python client installed in the interpreter (clients/python/run-tests.sh
makes .venv with it) and a KITTI calib file (default: the first in
../shared/data/kitti/training/calib).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import grpc
import numpy as np

from wysiwyd_client import WysiwydError, build_request
from wysiwyd_client._common import MAX_MESSAGE_BYTES
from wysiwyd_client._proto import densify_pb2_grpc as rpc

H, W = 375, 1242


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def band_masks(n: int) -> list:
    m = np.zeros((H, W), dtype=bool)
    m[100:260, :] = True
    return [{"id": i, "mask": m, "class_name": "Car", "score": 0.9} for i in range(n)]


def requests(calib: str) -> list:
    same = np.tile(np.array([[10.0, 0.0, 0.0, 0.5]], dtype=np.float32), (400_000, 1))
    rng = np.random.default_rng(0)
    cloud = np.c_[rng.uniform(5, 60, 120_000), rng.uniform(-20, 20, 120_000), rng.uniform(-2, 1, 120_000),
                  rng.uniform(0, 1, 120_000)].astype(np.float32)
    return [
        ("400,000 identical points, 64 full-width masks, wysiwyd, return_kept",
         build_request(same, calib, band_masks(64), image_size=(H, W), method="wysiwyd", return_kept=True)),
        ("64 full-width masks, pixel_stride 1, return_merged, nearest",
         build_request(cloud, calib, band_masks(64), image_size=(H, W), method="nearest", pixel_stride=1,
                       return_merged=True)),
    ]


def wait_ready(http: int, proc: subprocess.Popen) -> None:
    end = time.monotonic() + 120
    while time.monotonic() < end:
        if proc.poll() is not None:
            sys.exit(f"the server exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{http}/health/ready", timeout=1) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(0.2)
    sys.exit("the server did not become ready in 120 s")


def peak_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def over_grpc(port: int, req) -> tuple:
    opts = [("grpc.max_send_message_length", MAX_MESSAGE_BYTES), ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES)]
    with grpc.insecure_channel(f"127.0.0.1:{port}", options=opts) as ch:
        stub = rpc.DensifierStub(ch)
        t = time.monotonic()
        try:
            stub.Densify(req, timeout=120)
            return time.monotonic() - t, "OK", "", ""
        except grpc.RpcError as e:
            dt = time.monotonic() - t
            err = WysiwydError.from_rpc_error(e, attempts=1)
            return dt, e.code().name, err.field or "", err.reason or ""


def over_http(port: int, req) -> tuple:
    body = req.SerializeToString()
    r = urllib.request.Request(f"http://127.0.0.1:{port}/v1/densify", data=body,
                               headers={"content-type": "application/x-protobuf", "accept": "application/json"})
    t = time.monotonic()
    try:
        with urllib.request.urlopen(r, timeout=120) as resp:
            resp.read()
            return time.monotonic() - t, str(resp.status), "", ""
    except urllib.error.HTTPError as e:
        dt = time.monotonic() - t
        text = e.read().decode(errors="replace")
        field = reason = ""
        try:
            for d in json.loads(text)["error"]["details"]:
                if d.get("@type", "").endswith("BadRequest"):
                    field = d["fieldViolations"][0]["field"]
                if d.get("@type", "").endswith("ErrorInfo"):
                    reason = d.get("reason", "")
        except (ValueError, KeyError, IndexError, TypeError):
            pass
        return dt, str(e.code), field, reason


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default="target/release/wysiwyd")
    ap.add_argument("--calib", default=next(iter(sorted(glob.glob("../shared/data/kitti/training/calib/*.txt"))), ""))
    args = ap.parse_args()
    if not args.calib:
        sys.exit("no KITTI calib file: give --calib")
    grpc_port, http_port = free_port(), free_port()
    proc = subprocess.Popen([args.bin, "serve", "--grpc-addr", f"127.0.0.1:{grpc_port}", "--http-addr",
                             f"127.0.0.1:{http_port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_ready(http_port, proc)
        ready_mb = peak_rss_mb(proc.pid)
        print(f"server ready, peak RSS so far {ready_mb:.0f} MB")
        print(f"{'request':<70} {'transport':<10} {'seconds':>8}  status / field / reason")
        for name, req in requests(args.calib):
            for transport, send in (("grpc", lambda r: over_grpc(grpc_port, r)), ("http", lambda r: over_http(http_port, r))):
                dt, status, field, reason = send(req)
                print(f"{name:<70} {transport:<10} {dt:>8.3f}  {status} / {field} / {reason}")
        print(f"server peak RSS (VmHWM) {peak_rss_mb(proc.pid):.0f} MB")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Densify a KITTI folder through a running wysiwyd server into OpenPCDet-ready .bin files.

Reads ``<kitti>/velodyne/<id>.bin``, ``<kitti>/calib/<id>.txt`` and the image
size from ``<kitti>/image_2/<id>.png`` (or ``--image-size``), takes the masks
of each frame from a COCO json (a dataset file with images/annotations/
categories, or the bare results list detectron2 and mmdetection write:
``[{"image_id", "category_id", "segmentation", "score"}, ...]``, where
``image_id`` is the frame number), and writes ``<out>/velodyne/<id>.bin``:

* default: N x 4 float32 (x, y, z, intensity), the original points first,
  bit-identical and in their order, then the virtual points (their
  intensity is the server's ``--virtual-intensity``, 0 by default);
* ``--flag-channel``: N x 5 float32, a fifth value 0 for real and 1 for
  virtual points (MVP's layout), written to ``<out>/velodyne_5ch/<id>.bin``
  instead, as ``wysiwyd densify-dataset`` does: OpenPCDet reads
  ``velodyne/<id>.bin`` with ``reshape(-1, 4)`` and would misread N x 5
  silently (the repository README says what to change in OpenPCDet).

Frames go over one DensifyStream with ``--in-flight`` frames outstanding.
Each file is written to a temp name and renamed, so a rerun skips finished
frames (``--overwrite`` redoes them). A frame without masks is written with
its original points only. A frame the server refuses is reported and the run
goes on; the exit status is 1 if any frame failed.

    python densify_kitti.py --kitti data/kitti/training --masks segm.json \\
        --out data/kitti_dense --target 127.0.0.1:50051 --category 1=Car --category 2=Pedestrian
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from wysiwyd_client import Client, CocoMasks, Frame, KittiFolder, WysiwydError


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti", required=True, type=Path, help="folder with velodyne/, calib/, image_2/")
    p.add_argument("--masks", required=True, type=Path, help="COCO dataset json or COCO results list")
    p.add_argument("--out", required=True, type=Path, help="writes <out>/velodyne/<id>.bin (velodyne_5ch/ with --flag-channel)")
    p.add_argument("--target", default=os.environ.get("WYSIWYD_TARGET", "127.0.0.1:50051"), help="gRPC host:port")
    p.add_argument("--frames", help="comma-separated frame ids (default: every velodyne/*.bin)")
    p.add_argument("--category", action="append", default=[], metavar="ID=NAME", help="class name of a category id")
    p.add_argument("--min-score", type=float, default=0.0, help="drop detections scored below this")
    p.add_argument("--method", choices=["wysiwyd", "nearest", "ipbasic"], default=None)
    p.add_argument("--pixel-stride", type=int, default=0, help="0: lattice vertices; k: every k-th mask pixel")
    p.add_argument("--flag-channel", action="store_true", help="write N x 5 with a real(0)/virtual(1) flag")
    p.add_argument("--image-size", help="HEIGHT,WIDTH when image_2/ is absent")
    p.add_argument("--in-flight", type=int, default=4, help="frames outstanding on the stream")
    p.add_argument("--overwrite", action="store_true", help="redo frames whose output exists")
    return p.parse_args(argv)


def categories(pairs: List[str]) -> Dict[int, str]:
    out = {}
    for pair in pairs:
        key, sep, name = pair.partition("=")
        if not sep:
            raise SystemExit(f"--category {pair!r}: expected ID=NAME")
        out[int(key)] = name
    return out


def write_atomically(path: Path, cloud: np.ndarray) -> None:
    tmp = path.with_name(path.name + ".tmp")
    cloud.astype("<f4", copy=False).tofile(tmp)
    os.replace(tmp, path)


def output_cloud(points: np.ndarray, virtual: np.ndarray, flag: bool) -> np.ndarray:
    cloud = np.concatenate([points, virtual.astype(np.float32)], axis=0)
    if flag:
        flags = np.r_[np.zeros(len(points), np.float32), np.ones(len(virtual), np.float32)]
        cloud = np.c_[cloud, flags]
    return np.ascontiguousarray(cloud, dtype=np.float32)


def main(argv: Optional[List[str]] = None) -> int:
    args = parse_args(argv)
    kitti = KittiFolder(args.kitti)
    coco = CocoMasks(args.masks, categories=categories(args.category), min_score=args.min_score)
    ids = args.frames.split(",") if args.frames else kitti.frame_ids()
    out_dir = args.out / ("velodyne_5ch" if args.flag_channel else "velodyne")
    out_dir.mkdir(parents=True, exist_ok=True)
    fixed_size: Optional[Tuple[int, int]] = None
    if args.image_size:
        h, w = (int(v) for v in args.image_size.split(","))
        fixed_size = (h, w)

    todo = [i for i in ids if args.overwrite or not (out_dir / f"{i}.bin").exists()]
    skipped = len(ids) - len(todo)
    points_of: Dict[str, np.ndarray] = {}
    failed: List[str] = []
    written = 0
    virtual_total = 0

    def frames() -> Iterator[Frame]:
        nonlocal written
        for fid in todo:
            points = kitti.points(fid)
            instances = coco.instances_for(fid)
            if not instances:
                # Nothing to densify: the file still exists, with the originals alone.
                write_atomically(out_dir / f"{fid}.bin", output_cloud(points, np.zeros((0, 4), np.float32), args.flag_channel))
                written += 1
                continue
            points_of[fid] = points
            size = fixed_size or kitti.image_size(fid)
            yield Frame(
                points,
                kitti.calibration(fid),
                instances,
                image_size=size,
                frame_id=fid,
                method=args.method,
                pixel_stride=args.pixel_stride,
            )

    t0 = time.monotonic()
    with Client(args.target) as client:
        for item in client.densify_stream(frames(), in_flight=args.in_flight):
            fid = item.frame_id or ""
            points = points_of.pop(fid)
            if isinstance(item, WysiwydError):
                print(f"{fid}: FAILED {item.code.name} {item.field or ''}: {item.message}", file=sys.stderr)
                failed.append(fid)
                continue
            virtual = item.virtual_points()
            write_atomically(out_dir / f"{fid}.bin", output_cloud(points, virtual, args.flag_channel))
            written += 1
            virtual_total += len(virtual)
            fallbacks = sum(1 for i in item.instances if i.fallback_reason)
            print(
                f"{fid}: {len(points)} points + {len(virtual)} virtual from {len(item.instances)} instances "
                f"({fallbacks} fell back), server {item.timings.ms('total'):.1f} ms"
            )
    dt = time.monotonic() - t0
    print(
        f"wrote {written} frames ({virtual_total} virtual points) to {out_dir} in {dt:.1f} s; "
        f"{skipped} already done, {len(failed)} failed"
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

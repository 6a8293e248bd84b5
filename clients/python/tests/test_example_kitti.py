"""examples/densify_kitti.py on the shared KITTI frames, with masks derived from label_2 boxes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wysiwyd_client import KittiFolder

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "densify_kitti.py"
CATEGORIES = {"Car": 1, "Van": 1, "Pedestrian": 2, "Person_sitting": 2, "Cyclist": 3, "Truck": 4, "Tram": 4}


def boxes_as_coco_results(kitti: KittiFolder) -> list:
    """The 2D box of every label_2 object as a rectangle polygon, in the COCO results-list form detectors write.

    The shared frames have no segmenter masks; a box is a coarse stand-in
    (background included) that still exercises the whole path.
    """
    out = []
    for fid in kitti.frame_ids():
        for lab in kitti.labels(fid):
            if lab.type not in CATEGORIES:
                continue
            l, t, r, b = lab.bbox
            out.append(
                {
                    "image_id": int(fid),
                    "category_id": CATEGORIES[lab.type],
                    "segmentation": [[l, t, r, t, r, b, l, b]],
                    "score": 0.99,
                    "bbox": [l, t, r - l, b - t],
                }
            )
    return out


def run_example(server, kitti_dir, out, masks, *extra):
    cmd = [
        sys.executable, str(EXAMPLE), "--kitti", str(kitti_dir), "--masks", str(masks), "--out", str(out),
        "--target", server.target, "--category", "1=Car", "--category", "2=Pedestrian",
        "--category", "3=Cyclist", "--category", "4=Truck", *extra,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


@pytest.mark.kitti
@pytest.mark.parametrize("flag", [False, True], ids=["xyzi", "flag-channel"])
def test_densify_shared_kitti_frames(server, kitti_dir, tmp_path, flag):
    kitti = KittiFolder(kitti_dir)
    masks = tmp_path / "segm.json"
    results = boxes_as_coco_results(kitti)
    masks.write_text(json.dumps(results))
    out = tmp_path / "dense"
    run = run_example(server, kitti_dir, out, masks, *(["--flag-channel"] if flag else []))
    assert run.returncode == 0, run.stdout + run.stderr
    columns = 5 if flag else 4
    # OpenPCDet's KITTI loader: np.fromfile(velodyne/<id>.bin, np.float32).reshape(-1, 4). N x 5 files
    # must not be where it looks: they go to velodyne_5ch/, read with reshape(-1, 5) once configured.
    folder = out / ("velodyne_5ch" if flag else "velodyne")
    assert (out / "velodyne").exists() == (not flag)
    for fid in kitti.frame_ids():
        original = kitti.points(fid)
        cloud = np.fromfile(str(folder / f"{fid}.bin"), dtype=np.float32)
        assert cloud.size % columns == 0
        cloud = cloud.reshape(-1, columns)
        # OpenPCDet reads the same file back: originals first, bit-identical.
        assert cloud[: len(original), :4].tobytes() == original.tobytes()
        virtual = cloud[len(original) :]
        assert len(virtual) > 0, f"{fid}: no virtual points"
        assert np.isfinite(virtual).all()
        if flag:
            assert (cloud[: len(original), 4] == 0).all() and (virtual[:, 4] == 1).all()
        # Every virtual point projects into the image, inside one of the frame's boxes.
        h, w = kitti.image_size(fid)
        uvw = np.c_[virtual[:, :3].astype(np.float64), np.ones(len(virtual))] @ kitti.calibration(fid).lidar_to_image().T
        assert (uvw[:, 2] > 0).all()
        uv = uvw[:, :2] / uvw[:, 2:3]
        assert ((uv[:, 0] >= -1) & (uv[:, 0] <= w + 1) & (uv[:, 1] >= -1) & (uv[:, 1] <= h + 1)).all()
        boxes = np.array([r["bbox"] for r in results if r["image_id"] == int(fid)])
        inside = np.zeros(len(uv), bool)
        for x, y, bw, bh in boxes:
            inside |= (uv[:, 0] >= x - 2) & (uv[:, 0] <= x + bw + 2) & (uv[:, 1] >= y - 2) & (uv[:, 1] <= y + bh + 2)
        assert inside.all(), f"{fid}: {int((~inside).sum())} virtual points outside every box"
    assert f"wrote {len(kitti.frame_ids())} frames" in run.stdout

    # A rerun skips what is done.
    again = run_example(server, kitti_dir, out, masks, *(["--flag-channel"] if flag else []))
    assert again.returncode == 0 and f"{len(kitti.frame_ids())} already done" in again.stdout


@pytest.mark.kitti
def test_failed_frame_is_reported_and_the_run_goes_on(server, kitti_dir, tmp_path):
    kitti = KittiFolder(kitti_dir)
    results = boxes_as_coco_results(kitti)
    first = kitti.frame_ids()[0]
    # One RLE of the wrong size for the first frame: the server refuses that frame only.
    results.append({"image_id": int(first), "category_id": 1, "segmentation": {"size": [10, 10], "counts": [100]}, "score": 1.0})
    masks = tmp_path / "segm.json"
    masks.write_text(json.dumps(results))
    out = tmp_path / "dense"
    run = run_example(server, kitti_dir, out, masks)
    assert run.returncode == 1
    assert f"{first}: FAILED INVALID_ARGUMENT instances[" in run.stderr and ".mask.rle.size" in run.stderr
    assert not (out / "velodyne" / f"{first}.bin").exists()
    assert all((out / "velodyne" / f"{fid}.bin").exists() for fid in kitti.frame_ids()[1:])

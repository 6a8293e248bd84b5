"""Unary Densify against the real server: every mask form, the reference frame, options."""

from __future__ import annotations

import json
import urllib.request

import numpy as np
import pytest
from pycocotools import mask as mask_util

from wysiwyd_client import BitmapCrop, Client, CocoMasks, Instance, KittiFolder

from _frames import CALIB, HEIGHT, WIDTH, box_frame, inside_box, project


@pytest.fixture(scope="module")
def client(server):
    with Client(server.target, timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def frame():
    return box_frame()


def _lattice_cap(server) -> int:
    """MDCNet's largest instance as this server serves it (`/v1/info`: its `--mdc-max-vertices`)."""
    with urllib.request.urlopen(f"{server.http}/v1/info", timeout=10) as r:
        models = json.load(r)["models"]
    (mdcnet,) = [m for m in models if m["name"] == "mdcnet"]
    return mdcnet["max_instance_size"]


def _masks(frame):
    rle = mask_util.encode(np.asfortranarray(frame.mask.astype(np.uint8)))
    left, top, right, bottom = frame.box_px
    crop = frame.mask[top:bottom, left:right]
    return {
        "rle_bytes": rle,  # what pycocotools.mask.encode returns
        "rle_str": {"size": rle["size"], "counts": rle["counts"].decode("ascii")},  # after a JSON round trip
        "rle_runs": {"size": rle["size"], "counts": _runs(frame.mask)},
        "bool_array": frame.mask,
        "crop": BitmapCrop(left, top, crop),
        "polygon": [[left, top, right, top, right, bottom, left, bottom]],
    }


def _runs(mask):
    """Uncompressed COCO runs (column-major, starting with background), computed here independently of pycocotools."""
    flat = mask.T.ravel().astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    edges = np.r_[0, change, flat.size]
    runs = np.diff(edges).tolist()
    return runs if flat[0] == 0 else [0] + runs


def test_ready(client):
    assert client.ready()


@pytest.mark.parametrize("form", ["rle_bytes", "rle_str", "rle_runs", "bool_array", "crop", "polygon"])
def test_mask_forms(server, client, frame, form):
    mask = _masks(frame)[form]
    r = client.densify(
        frame.points, CALIB, [Instance(7, mask, "Car", 0.9)], image_size=(HEIGHT, WIDTH), frame_id=form, return_kept=True
    )
    assert r.frame_id == form and r.attempts == 1 and r.contract.startswith("wysiwyd-v1")
    (inst,) = r.instances
    assert (inst.id, inst.class_name, inst.method, inst.fallback_reason) == (7, "Car", "wysiwyd", None)
    v = inst.virtual_points
    # One point per lattice vertex: at most the server's cap (serve offers up to 1024 as time allows).
    assert v.dtype == np.float32 and v.ndim == 2 and v.shape[1] == 4 and 0 < len(v) <= _lattice_cap(server)
    assert np.isfinite(v).all()
    # Virtual points lie on the mask, at the box's depth (its front face is 12 m ahead).
    assert inside_box(project(v), frame.box_px).all()
    assert abs(float(np.median(v[:, 0])) - 12.0) < 0.5
    # The frustum holds the box and the ground behind it; IFST keeps part of it.
    assert inst.kept_points is not None and 0 < len(inst.kept_points) < inst.frustum_count
    assert r.merged_points is None


def test_exact_forms_agree(client, frame):
    """RLE (three spellings), full bitmap and crop describe the same pixels: the same frustum, the same points."""
    masks = _masks(frame)
    results = {}
    for form in ("rle_bytes", "rle_str", "rle_runs", "bool_array", "crop"):
        results[form] = client.densify(frame.points, CALIB, [masks[form]], image_size=(HEIGHT, WIDTH)).instances[0]
    ref = results["rle_bytes"]
    for form, inst in results.items():
        assert inst.frustum_count == ref.frustum_count, form
        assert inst.virtual_points.shape == ref.virtual_points.shape, form
        np.testing.assert_allclose(inst.virtual_points, ref.virtual_points, atol=1e-3, err_msg=form)


def test_methods_and_pixel_stride(client, frame):
    for method in ("nearest", "ipbasic"):
        inst = client.densify(frame.points, CALIB, [frame.mask], method=method).instances[0]
        assert inst.method == method and len(inst.virtual_points) > 0
    lattice = client.densify(frame.points, CALIB, [frame.mask]).instances[0]
    dense = client.densify(frame.points, CALIB, [frame.mask], pixel_stride=2, edge_trim_px=0).instances[0]
    left, top, right, bottom = frame.box_px
    expected = len(range(left, right, 2)) * len(range(top, bottom, 2))
    # One point per 2nd mask pixel in x and y (a pixel whose depth cannot be blended may be missing).
    assert 0.9 * expected <= len(dense.virtual_points) <= expected + (right - left) + (bottom - top)
    assert len(dense.virtual_points) > len(lattice.virtual_points)


def test_edge_trim(client, frame):
    """By default (the server's --edge-trim-px 1) the points at the mask's edge are left out; wider trims leave out more."""
    counts = [
        len(client.densify(frame.points, CALIB, [frame.mask], pixel_stride=1, edge_trim_px=r).instances[0].virtual_points)
        for r in (0, None, 3)
    ]
    left, top, right, bottom = frame.box_px
    assert counts[0] > counts[1] > counts[2] > 0, counts
    # The box mask loses its outer ring of pixels, at most.
    assert counts[0] - counts[1] <= 2 * ((right - left) + (bottom - top)), counts


def test_reference_frame(client, reference_dir):
    kitti = KittiFolder(reference_dir)
    (fid,) = kitti.frame_ids()
    coco = CocoMasks(reference_dir / "masks" / f"{fid}.json")
    instances = coco.instances_for(fid)
    points = kitti.points(fid)
    assert points.shape == (127_091, 4) and len(instances) == 13
    r = client.densify(points, reference_dir / "calib" / f"{fid}.txt", instances, frame_id=fid, return_merged=True)
    assert [i.id for i in r.instances] == [i.id for i in instances]
    assert {i.class_name for i in r.instances} == {"Car", "Van", "Pedestrian", "Cyclist"}
    total_virtual = sum(len(i.virtual_points) for i in r.instances)
    assert all(len(i.virtual_points) > 0 for i in r.instances)
    # The merged cloud: the originals unchanged, then every virtual point flagged 1.
    merged = r.merged_points
    assert merged is not None and merged.shape == (len(points) + total_virtual, 5)
    np.testing.assert_array_equal(merged[: len(points), :4], points)
    assert (merged[: len(points), 4] == 0).all() and (merged[len(points) :, 4] == 1).all()
    np.testing.assert_array_equal(merged[len(points) :, :4], r.virtual_points())
    t = r.timings
    assert t.total_us > 0 and t.ifst_compute_us > 0 and t.mdcnet_compute_us > 0
    assert t.ms("total") == pytest.approx(t.total_us / 1000)
    assert set(t.as_ms()) >= {"receive", "decode", "ifst_queue", "mdcnet_compute", "total"}
    assert t.total_us >= t.split_us + t.mesh_us


def test_too_little_evidence_abstains_or_falls_back(client, frame):
    """A mask with almost no lidar points in it: by default the server abstains (no virtual points, the
    reason and the low confidence given); with min_confidence=0 IFST keeps too few and nearest serves it."""
    in_mask = inside_box(project(frame.points), frame.box_px, slack=0)
    sparse = frame.points[np.r_[np.flatnonzero(~in_mask), np.flatnonzero(in_mask)[:2]]]
    inst = client.densify(sparse, CALIB, [frame.mask], method="wysiwyd").instances[0]
    assert inst.frustum_count == 2
    assert inst.abstained and inst.method == "wysiwyd" and len(inst.virtual_points) == 0
    assert inst.confidence is not None and inst.confidence < 0.5
    assert inst.fallback_reason and "abstained" in inst.fallback_reason and "min_confidence" in inst.fallback_reason
    inst = client.densify(sparse, CALIB, [frame.mask], method="wysiwyd", min_confidence=0).instances[0]
    assert not inst.abstained and inst.confidence is not None
    assert inst.method == "nearest" and inst.fallback_reason and "IFST kept" in inst.fallback_reason
    assert len(inst.virtual_points) > 0
    # A geometric method has no IFST, so no confidence.
    inst = client.densify(sparse, CALIB, [frame.mask], method="nearest").instances[0]
    assert inst.confidence is None and not inst.abstained

"""Client-side conversions that need no server: masks, calibration, COCO files, retry delays."""

from __future__ import annotations

import json
import random

import grpc
import numpy as np
import pytest
from pycocotools import mask as mask_util

from wysiwyd_client import CocoMasks, KittiCalibration, RetryPolicy, WysiwydError, build_request, pb
from wysiwyd_client.calibration import to_calibration
from wysiwyd_client.masks import mask_to_proto

from _frames import CALIB, HEIGHT, WIDTH, box_frame

KITTI_CALIB = """P0: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
P2: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
R0_rect: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
Tr_velo_to_cam: 7.533745e-03 -9.999714e-01 -6.166020e-04 -4.069766e-03 1.480249e-02 7.280733e-04 -9.998902e-01 -7.631618e-02 9.998621e-01 7.523790e-03 1.480755e-02 -2.717806e-01
Tr_imu_to_velo: 9.999976e-01 7.553071e-04 -2.035826e-03 -8.086759e-01 -7.854027e-04 9.998898e-01 -1.482298e-02 3.195559e-01 2.024406e-03 1.482454e-02 9.998881e-01 -7.997231e-01
"""


def test_kitti_calib_file(tmp_path):
    path = tmp_path / "000001.txt"
    path.write_text(KITTI_CALIB)
    c = KittiCalibration.from_file(path)
    assert c.p2.shape == (3, 4) and c.r0_rect.shape == (3, 3) and c.tr_velo_to_cam.shape == (3, 4)
    assert c.p2[0, 3] == pytest.approx(44.85728) and c.tr_velo_to_cam[2, 3] == pytest.approx(-0.2717806)
    # A point 10 m ahead on the lidar's axis lands near the principal point (609.6, 172.9).
    u, v, w = c.lidar_to_image() @ np.array([10.0, 0.0, 0.0, 1.0])
    assert 600 < u / w < 625 and 160 < v / w < 190
    proto = to_calibration(str(path)).to_proto()
    assert proto.WhichOneof("kind") == "kitti"
    assert list(proto.kitti.p2) == pytest.approx(c.p2.ravel().tolist())
    assert len(proto.kitti.r0_rect) == 9 and len(proto.kitti.tr_velo_to_cam) == 12


def test_kitti_calib_missing_matrix(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("P2: " + " ".join(["1"] * 12) + "\n")
    with pytest.raises(ValueError, match="R0_rect, Tr_velo_to_cam"):
        KittiCalibration.from_file(path)


def test_calibration_dicts():
    kitti = to_calibration({"P2": np.eye(3, 4), "R0_rect": np.eye(3), "Tr_velo_to_cam": np.eye(3, 4)})
    assert isinstance(kitti, KittiCalibration)
    generic = to_calibration({"K": np.eye(3), "lidar_to_camera": np.eye(4)[:3]}).to_proto()
    assert generic.WhichOneof("kind") == "generic" and list(generic.generic.lidar_to_camera)[-4:] == [0, 0, 0, 1]
    with pytest.raises(ValueError, match="3x3"):
        to_calibration({"K": np.eye(4), "lidar_to_camera": np.eye(4)})


def test_bitmap_is_sent_as_its_box():
    f = box_frame()
    m = mask_to_proto(f.mask).bitmap
    left, top, right, bottom = f.box_px
    assert (m.x, m.y, m.width, m.height) == (left, top, right - left, bottom - top)
    crop = np.frombuffer(m.data, np.uint8).reshape(m.height, m.width)
    back = np.zeros_like(f.mask)
    back[m.y : m.y + m.height, m.x : m.x + m.width] = crop != 0
    assert np.array_equal(back, f.mask)


def test_rle_forms():
    f = box_frame()
    rle = mask_util.encode(np.asfortranarray(f.mask.astype(np.uint8)))
    assert isinstance(rle["counts"], bytes)
    as_bytes = mask_to_proto(rle).rle
    as_str = mask_to_proto({"size": rle["size"], "counts": rle["counts"].decode()}).rle
    assert as_bytes == as_str and as_bytes.counts_compressed == rle["counts"].decode()
    assert list(as_bytes.size) == [HEIGHT, WIDTH]
    runs = mask_to_proto({"size": [2, 3], "counts": [1, 4, 1]}).rle
    assert list(runs.counts) == [1, 4, 1] and runs.counts_compressed == ""


def test_polygons_forms():
    flat = mask_to_proto([10, 10, 20, 10, 20, 20]).polygons
    nested = mask_to_proto([[10, 10, 20, 10, 20, 20], [1, 1, 2, 1, 2, 2]]).polygons
    assert len(flat.polygons) == 1 and list(flat.polygons[0].xy) == [10, 10, 20, 10, 20, 20]
    assert len(nested.polygons) == 2
    with pytest.raises(ValueError, match="x, y pairs"):
        mask_to_proto([[1, 2, 3]])


def test_request_infers_image_size_and_checks_bitmaps():
    f = box_frame()
    req = build_request(f.points, CALIB, [f.mask])
    assert (req.image_height, req.image_width) == (HEIGHT, WIDTH)
    assert len(req.points) == f.points.shape[0] * 16
    assert np.array_equal(np.frombuffer(req.points, "<f4").reshape(-1, 4), f.points)
    with pytest.raises(ValueError, match="image_size"):
        build_request(f.points, CALIB, [[[1, 1, 5, 1, 5, 5]]])
    with pytest.raises(ValueError, match="shape"):
        build_request(f.points, CALIB, [f.mask[:100]], image_size=(HEIGHT, WIDTH))
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        build_request(f.points[:, :3], CALIB, [f.mask])
    with pytest.raises(ValueError, match="unknown method"):
        build_request(f.points, CALIB, [f.mask], method="bilinear")


def test_coco_dataset_and_results(tmp_path):
    rle = {"size": [3, 4], "counts": "11133M"}
    dataset = {
        "images": [{"id": 7, "file_name": "000008.png"}],
        "categories": [{"id": 1, "name": "Car"}],
        "annotations": [{"id": 11, "image_id": 7, "category_id": 1, "segmentation": rle, "score": 0.9}],
    }
    p = tmp_path / "coco.json"
    p.write_text(json.dumps(dataset))
    inst = CocoMasks(p).instances_for("000008")
    assert [(i.id, i.class_name, i.score) for i in inst] == [(11, "Car", 0.9)]
    assert CocoMasks(p).instances_for("000007") == CocoMasks(p).instances_for("7")  # numeric id matches too
    results = [
        {"image_id": 8, "category_id": 3, "segmentation": rle, "score": 0.8},
        {"image_id": 8, "category_id": 1, "segmentation": [[0, 0, 2, 0, 2, 2]], "score": 0.2},
        {"image_id": 1, "category_id": 3, "segmentation": rle, "score": 0.7},
    ]
    coco = CocoMasks(results, categories={3: "Car"}, min_score=0.5)
    got = coco.instances_for("000008")
    assert [(i.id, i.class_name) for i in got] == [(0, "Car")]
    assert [i.id for i in coco.instances_for("000001")] == [2]


def _err(code, retry_delay=None, message="busy"):
    return WysiwydError(code, message, retry_delay=retry_delay)


def test_retry_policy_backoff_and_retry_info():
    policy = RetryPolicy(max_attempts=4, initial_backoff_s=0.1, max_backoff_s=0.25, multiplier=2.0, jitter=0.2)
    rng = random.Random(1)
    busy = _err(grpc.StatusCode.RESOURCE_EXHAUSTED)
    for attempt, cap in ((1, 0.1), (2, 0.2), (3, 0.25)):
        delays = [policy.delay(attempt, busy, rng) for _ in range(200)]
        assert all(0 <= d <= cap for d in delays) and max(delays) > 0.8 * cap
    assert policy.delay(4, busy, rng) is None  # max_attempts reached
    hinted = [policy.delay(1, _err(grpc.StatusCode.UNAVAILABLE, retry_delay=1.5), rng) for _ in range(100)]
    assert all(1.5 <= d <= 1.5 * 1.2 for d in hinted)  # the server's delay, above max_backoff_s
    assert policy.delay(1, _err(grpc.StatusCode.UNAVAILABLE, retry_delay=60.0), rng) is None
    assert policy.delay(1, _err(grpc.StatusCode.INVALID_ARGUMENT), rng) is None
    local = _err(grpc.StatusCode.RESOURCE_EXHAUSTED, message="Received message larger than max (5 vs. 4)")
    assert not local.retryable and policy.delay(1, local, rng) is None


def test_frame_error_maps_code_names():
    e = WysiwydError.from_frame_error("f1", "INVALID_ARGUMENT", "instances[0].mask", "empty mask")
    assert e.code == grpc.StatusCode.INVALID_ARGUMENT and e.field == "instances[0].mask" and e.frame_id == "f1"
    assert WysiwydError.from_frame_error("f", "NO_SUCH_CODE", "", "x").code == grpc.StatusCode.UNKNOWN


def test_method_enum_names():
    assert pb.Method.Name(build_request(box_frame().points, CALIB, [box_frame().mask], method="ipbasic").options.method) == "METHOD_IPBASIC"

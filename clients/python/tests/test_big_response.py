"""Responses above grpc's default 4 MiB receive limit: the client's limit is the server's."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

from wysiwyd_client import Client, CocoMasks, KittiFolder, WysiwydError

FOUR_MIB = 4 << 20


@pytest.fixture(scope="module")
def reference(reference_dir):
    kitti = KittiFolder(reference_dir)
    (fid,) = kitti.frame_ids()
    return kitti.points(fid), kitti.calibration(fid), CocoMasks(reference_dir / "masks" / f"{fid}.json").instances_for(fid)


def test_pixel_stride_1_with_merged_cloud(server, reference):
    points, calib, instances = reference
    with Client(server.target, timeout=120) as c:
        r = c.densify(points, calib, instances, pixel_stride=1, return_merged=True, return_kept=True)
    virtual = r.virtual_points()
    payload = r.merged_points.nbytes + virtual.nbytes + sum(i.kept_points.nbytes for i in r.instances)
    assert payload > FOUR_MIB, f"only {payload} bytes: the test no longer exercises the limit"
    assert len(virtual) > 20 * 1024  # far more than the lattice's at most 1024 per instance (serve's cap)
    assert np.isfinite(virtual).all()
    assert r.merged_points.shape == (len(points) + len(virtual), 5)
    np.testing.assert_array_equal(r.merged_points[: len(points), :4], points)


def test_grpc_default_limit_would_refuse_it(server, reference):
    """The same call with grpc's 4 MiB default fails locally, and is not retried (it cannot get smaller)."""
    points, calib, instances = reference
    retries = []
    with Client(server.target, max_message_bytes=FOUR_MIB, on_retry=lambda *a: retries.append(a)) as c:
        with pytest.raises(WysiwydError) as info:
            c.densify(points, calib, instances, pixel_stride=1, return_merged=True, return_kept=True)
    assert info.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED and not info.value.retryable
    assert retries == [] and info.value.attempts == 1

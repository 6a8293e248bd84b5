"""DensifyStream through the sync helper: order, in-band errors, frames in flight."""

from __future__ import annotations

import grpc
import numpy as np
import pytest
from pycocotools import mask as mask_util

from wysiwyd_client import Client, Frame, WysiwydError

from _frames import CALIB, box_frame


def _frames(n, bad_at=None):
    out = []
    for i in range(n):
        f = box_frame(distance=12.0 + 2 * i, seed=i)
        mask = mask_util.encode(np.asfortranarray(f.mask.astype(np.uint8)))
        if i == bad_at:
            mask = {"size": mask["size"], "counts": mask["counts"][:-3]}  # cut inside a run
        out.append(Frame(f.points, CALIB, [mask], frame_id=f"f{i:03d}"))
    return out


@pytest.fixture(scope="module")
def client(server):
    with Client(server.target) as c:
        yield c


def test_stream_in_order_with_bad_frame(client):
    frames = _frames(7, bad_at=3)
    items = list(client.densify_stream(frames, in_flight=3))
    assert [getattr(x, "frame_id") for x in items] == [f.frame_id for f in frames]
    bad = items[3]
    assert isinstance(bad, WysiwydError)
    assert bad.code == grpc.StatusCode.INVALID_ARGUMENT and bad.frame_id == "f003"
    assert bad.field == "instances[0].mask.rle.counts_compressed"
    # FrameError.status_details: the google.rpc details a unary call would carry.
    assert bad.reason == "INVALID_MASK" and bad.domain == "wysiwyd"
    assert bad.violations and bad.violations[0][0] == "instances[0].mask.rle.counts_compressed"
    for i, item in enumerate(items):
        if i == 3:
            continue
        assert not isinstance(item, WysiwydError), item
        v = item.instances[0].virtual_points
        # Frame i's box stands 12 + 2i metres ahead: the results are not shuffled.
        assert abs(float(np.median(v[:, 0])) - (12.0 + 2 * i)) < 0.6


def test_stream_bounds_frames_in_flight(client):
    frames = _frames(10)
    pulled = 0
    most_ahead = 0

    def source():
        nonlocal pulled
        for f in frames:
            pulled += 1
            yield f

    got = 0
    for item in client.densify_stream(source(), in_flight=2):
        assert not isinstance(item, WysiwydError)
        # Frames taken from the source and not yet seen here: this answer,
        # the (at most 2) in flight after its slot was freed, and the one
        # the sender holds while it waits for the next slot. Unbounded, the
        # sender would have drained all 10 small frames at once.
        most_ahead = max(most_ahead, pulled - got)
        got += 1
    assert got == 10 and 1 <= most_ahead <= 2 + 2


def test_stream_raises_what_the_client_cannot_build(client):
    frames = _frames(2)
    frames.insert(1, Frame(np.zeros((5, 3), np.float32), CALIB, [frames[0].instances[0]], frame_id="broken"))
    seen = []
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        for item in client.densify_stream(frames, in_flight=1):
            seen.append(item.frame_id)
    assert seen == ["f000"]

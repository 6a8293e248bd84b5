"""The asyncio client: unary (concurrent) and the streaming helper."""

from __future__ import annotations

import asyncio

import grpc
import numpy as np
import pytest
from pycocotools import mask as mask_util

from wysiwyd_client import AsyncClient, Frame, Instance, WysiwydError

from _frames import CALIB, box_frame, inside_box, project


@pytest.mark.asyncio
async def test_async_unary_concurrent(server):
    frames = [box_frame(distance=12.0 + 2 * i, seed=i) for i in range(4)]
    async with AsyncClient(server.target, timeout=60) as c:
        assert await c.ready()
        results = await asyncio.gather(
            *(c.densify(f.points, CALIB, [Instance(i, f.mask, "Car")], frame_id=str(i)) for i, f in enumerate(frames))
        )
    for i, (f, r) in enumerate(zip(frames, results)):
        assert r.frame_id == str(i) and r.instances[0].id == i
        v = r.instances[0].virtual_points
        assert len(v) > 0 and inside_box(project(v), f.box_px).all()
        assert abs(float(np.median(v[:, 0])) - (12.0 + 2 * i)) < 0.6


@pytest.mark.asyncio
async def test_async_error_has_field(server):
    f = box_frame()
    async with AsyncClient(server.target) as c:
        with pytest.raises(WysiwydError) as info:
            await c.densify(f.points, CALIB, [{"size": [10, 10], "counts": [100]}], image_size=(375, 1242))
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.field == "instances[0].mask.rle.size"


@pytest.mark.asyncio
async def test_async_stream_with_bad_frame(server):
    async def frames():
        for i in range(5):
            f = box_frame(distance=12.0 + 2 * i, seed=i)
            rle = mask_util.encode(np.asfortranarray(f.mask.astype(np.uint8)))
            mask = np.zeros_like(f.mask) if i == 2 else rle  # an empty mask in the middle
            yield Frame(f.points, CALIB, [mask], frame_id=f"a{i}")
            await asyncio.sleep(0)

    async with AsyncClient(server.target) as c:
        items = [x async for x in c.densify_stream(frames(), in_flight=2)]
    assert [x.frame_id for x in items] == [f"a{i}" for i in range(5)]
    assert isinstance(items[2], WysiwydError) and items[2].field == "instances[0].mask"
    assert "empty mask" in items[2].message
    assert all(not isinstance(x, WysiwydError) and len(x.instances[0].virtual_points) > 0 for j, x in enumerate(items) if j != 2)

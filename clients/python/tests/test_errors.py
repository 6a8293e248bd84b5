"""Errors: the field path of a bad request, in the wysiwyd-field metadata and the google.rpc details."""

from __future__ import annotations

import grpc
import pytest
from grpc_status import rpc_status

from wysiwyd_client import Client, WysiwydError, build_request

from _frames import CALIB, box_frame


@pytest.fixture(scope="module")
def client(server):
    with Client(server.target) as c:
        yield c


def test_bad_request_names_the_field(client):
    f = box_frame()
    calls = []
    client.on_retry = lambda *a: calls.append(a)
    try:
        with pytest.raises(WysiwydError) as info:
            # Runs summing to 10 pixels on a 375 x 1242 image.
            client.densify(f.points, CALIB, [{"size": [375, 1242], "counts": [4, 6]}], frame_id="bad")
    finally:
        client.on_retry = None
    e = info.value
    assert e.code == grpc.StatusCode.INVALID_ARGUMENT
    assert e.field == "instances[0].mask.rle.counts"
    assert "465750" in e.message  # 375 x 1242, the sum the runs should have
    assert e.attempts == 1 and calls == []  # never retried
    assert e.frame_id == "bad" and not e.retryable


def test_bad_calibration_and_points(client):
    f = box_frame()
    req = build_request(f.points, CALIB, [f.mask])
    req.calibration.generic.k.pop()
    with pytest.raises(WysiwydError) as info:
        client.densify_request(req)
    assert info.value.field is not None and info.value.field.startswith("calibration")
    req = build_request(f.points, CALIB, [f.mask])
    req.points = req.points[:-2]  # not a whole number of float32 x 4
    with pytest.raises(WysiwydError) as info:
        client.densify_request(req)
    assert info.value.field == "points"


def test_google_rpc_details_from_the_server(server):
    """Reads the details with grpc_status directly, as any other gRPC client would."""
    from google.rpc import error_details_pb2

    from wysiwyd_client._proto import densify_pb2_grpc

    f = box_frame()
    req = build_request(f.points, CALIB, [{"size": [375, 1242], "counts": [4, 6]}])
    with grpc.insecure_channel(server.target) as ch:
        with pytest.raises(grpc.RpcError) as info:
            densify_pb2_grpc.DensifierStub(ch).Densify(req, timeout=30)
    status = rpc_status.from_call(info.value)
    assert status is not None, "no grpc-status-details-bin trailer"
    bad_request, error_info = error_details_pb2.BadRequest(), error_details_pb2.ErrorInfo()
    kinds = {d.type_url.rsplit("/", 1)[-1] for d in status.details}
    assert {"google.rpc.BadRequest", "google.rpc.ErrorInfo"} <= kinds
    for d in status.details:
        if d.Is(bad_request.DESCRIPTOR):
            d.Unpack(bad_request)
        elif d.Is(error_info.DESCRIPTOR):
            d.Unpack(error_info)
    assert [v.field for v in bad_request.field_violations] == ["instances[0].mask.rle.counts"]
    assert error_info.reason == "INVALID_MASK" and error_info.domain == "wysiwyd"
    assert status.code == grpc.StatusCode.INVALID_ARGUMENT.value[0] and status.message == info.value.details()
    # And the client surfaces them.
    with Client(server.target) as c, pytest.raises(WysiwydError) as err:
        c.densify_request(req)
    assert err.value.reason == error_info.reason and err.value.violations[0][0] == "instances[0].mask.rle.counts"

"""HTTP /v1/densify from Python: protobuf bodies and canonical proto3 JSON (json_format), Google's error body."""

from __future__ import annotations

import base64
import json
import urllib.error
import urllib.request

import numpy as np
import pytest
from google.protobuf import json_format
from google.rpc import status_pb2

from wysiwyd_client import Instance, build_request, pb

from _frames import CALIB, box_frame


def _post(url: str, body: bytes, content_type: str):
    req = urllib.request.Request(url, data=body, method="POST", headers={"Content-Type": content_type})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type", ""), e.read()


def _request():
    f = box_frame()
    return build_request(f.points, CALIB, [Instance(7, f.mask, "Car", 0.9)], frame_id="http", method="wysiwyd", return_kept=True)


def _check(resp: pb.DensifyResponse):
    assert resp.frame_id == "http" and len(resp.instances) == 1
    inst = resp.instances[0]
    assert inst.id == 7 and inst.method == pb.METHOD_WYSIWYD and inst.virtual_count > 0
    v = np.frombuffer(inst.virtual_points, "<f4").reshape(-1, 4)
    assert len(v) == inst.virtual_count and np.isfinite(v).all()
    assert inst.kept_count > 0 and resp.timings.total_us > 0


def test_protobuf_body(server):
    status, ctype, body = _post(f"{server.http}/v1/densify", _request().SerializeToString(), "application/x-protobuf")
    assert status == 200, body[:300]
    assert ctype.startswith("application/x-protobuf")
    _check(pb.DensifyResponse.FromString(body))


@pytest.mark.parametrize("preserving", [False, True], ids=["lowerCamelCase", "proto_field_names"])
def test_canonical_proto3_json(server, preserving):
    request = _request()
    body = json_format.MessageToJson(request, preserving_proto_field_name=preserving)
    if not preserving:
        assert '"imageWidth"' in body and '"frameId"' in body
    assert '"METHOD_WYSIWYD"' in body and '"id": "7"' in body  # enum names, uint64 as a string
    status, ctype, answer = _post(f"{server.http}/v1/densify", body.encode(), "application/json")
    assert status == 200, answer[:400]
    assert ctype.startswith("application/json")
    resp = json_format.Parse(answer, pb.DensifyResponse(), ignore_unknown_fields=True)  # canonical JSON back, too
    _check(resp)
    raw = json.loads(answer)
    first = raw["instances"][0]
    assert "virtualPoints" in first and first["method"] == "METHOD_WYSIWYD" and isinstance(first["id"], str)
    assert len(base64.b64decode(first["virtualPoints"])) == 16 * resp.instances[0].virtual_count


@pytest.mark.parametrize("preserving", [False, True], ids=["lowerCamelCase", "proto_field_names"])
def test_json_error_names_the_field_as_sent(server, preserving):
    request = _request()
    request.image_height = 0  # omitted from the JSON: a default value
    body = json_format.MessageToJson(request, preserving_proto_field_name=preserving)
    status, ctype, answer = _post(f"{server.http}/v1/densify", body.encode(), "application/json")
    assert status == 400 and ctype.startswith("application/json")
    err = json.loads(answer)["error"]
    assert err["code"] == 400 and err["status"] == "INVALID_ARGUMENT"
    # Google's error body: the proto3 JSON of google.rpc.Status.
    st = json_format.ParseDict(err, status_pb2.Status(), ignore_unknown_fields=True)
    kinds = {d.type_url.rsplit("/", 1)[-1] for d in st.details}
    assert {"google.rpc.BadRequest", "google.rpc.ErrorInfo"} <= kinds
    field = err["details"][0]["fieldViolations"][0]["field"]
    assert field == ("image_height" if preserving else "imageHeight")

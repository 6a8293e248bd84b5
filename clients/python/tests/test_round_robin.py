"""Scale-out on one machine: two real replicas behind one client that balances
round-robin (gRPC's own ``round_robin`` policy over a list of addresses, as a
client reaches the pods behind the headless Service), the load per replica
read from each replica's ``/metrics``."""

from __future__ import annotations

import re
import urllib.request

import pytest

from wysiwyd_client import Client

from _frames import CALIB, HEIGHT, WIDTH, box_frame
from _server import start_server

FRAMES = 24


def served(http: str) -> int:
    """``wysiwyd_requests_total{transport="grpc_unary",outcome="ok"}`` of one replica."""
    with urllib.request.urlopen(f"{http}/metrics", timeout=5) as r:
        text = r.read().decode()
    pattern = r'^wysiwyd_requests_total\{[^}]*\} (\d+)$'
    total = 0
    for line in text.splitlines():
        m = re.match(pattern, line)
        if m and 'transport="grpc_unary"' in line and 'outcome="ok"' in line:
            total += int(m.group(1))
    return total


@pytest.fixture(scope="module")
def replicas(binary, ort_lib, tmp_path_factory):
    servers = [start_server(binary, ort_lib, tmp_path_factory.mktemp(f"replica{i}"), name=f"replica{i}") for i in range(2)]
    yield servers
    for s in servers:
        s.stop()


def test_a_round_robin_client_spreads_frames_over_both_replicas(replicas):
    target = "ipv4:" + ",".join(s.target for s in replicas)
    # One authority for both: the address list itself is not a valid :authority.
    options = [("grpc.lb_policy_name", "round_robin"), ("grpc.default_authority", "wysiwyd")]
    frame = box_frame()
    with Client(target, timeout=60, options=options) as c:
        for i in range(FRAMES):
            r = c.densify(frame.points, CALIB, [frame.mask], image_size=(HEIGHT, WIDTH), frame_id=str(i))
            assert r.instances and len(r.instances[0].virtual_points) > 0
    per_replica = [served(s.http) for s in replicas]
    assert sum(per_replica) == FRAMES, per_replica
    # Round-robin alternates once both subchannels are connected; the first
    # calls may all go to whichever connected first.
    assert min(per_replica) >= FRAMES // 4, per_replica
    print(f"frames per replica: {per_replica}")

"""Retries: a real server with a one-instance queue, and google.rpc.RetryInfo from a stand-in server."""

from __future__ import annotations

import threading
import time
from concurrent import futures

import grpc
import pytest
from google.protobuf import any_pb2, duration_pb2
from google.rpc import code_pb2, error_details_pb2, status_pb2
from grpc_status import rpc_status

from wysiwyd_client import NO_RETRY, Client, RetryPolicy, WysiwydError, pb
from wysiwyd_client._proto import densify_pb2_grpc

from _frames import CALIB, box_frame
from _server import start_server


@pytest.fixture(scope="module")
def tiny_queue_server(binary, ort_lib, tmp_path_factory):
    """A second server whose batchers hold one waiting instance: concurrent frames get RESOURCE_EXHAUSTED."""
    s = start_server(binary, ort_lib, tmp_path_factory.mktemp("tiny"), ["--ifst-queue", "1", "--mdcnet-queue", "1"], name="tiny")
    yield s
    s.stop()


def test_retries_until_the_queue_has_room(tiny_queue_server):
    f = box_frame()
    retries = []
    lock = threading.Lock()

    def on_retry(attempt, err, delay):
        with lock:
            retries.append((attempt, err.code, delay))

    policy = RetryPolicy(max_attempts=40, initial_backoff_s=0.01, max_backoff_s=0.2)
    with Client(tiny_queue_server.target, retry=policy, on_retry=on_retry, timeout=120) as c:
        with futures.ThreadPoolExecutor(8) as pool:
            results = list(pool.map(lambda i: c.densify(f.points, CALIB, [f.mask], frame_id=str(i)), range(24)))
    assert sorted(r.frame_id for r in results) == sorted(str(i) for i in range(24))
    assert all(len(r.instances[0].virtual_points) > 0 for r in results)
    # Eight frames in flight against a one-instance queue: some were refused and retried.
    assert retries, "no RESOURCE_EXHAUSTED was retried"
    assert {code for _, code, _ in retries} == {grpc.StatusCode.RESOURCE_EXHAUSTED}
    assert sum(r.attempts - 1 for r in results) == len(retries)
    assert all(0 <= d <= 0.2 for _, _, d in retries)


def test_gives_up_after_max_attempts(tiny_queue_server):
    """Two instances never fit a one-instance queue: every attempt is refused."""
    f = box_frame()
    delays = []
    policy = RetryPolicy(max_attempts=3, initial_backoff_s=0.01, max_backoff_s=0.05)
    with Client(tiny_queue_server.target, retry=policy, on_retry=lambda a, e, d: delays.append(a)) as c:
        with pytest.raises(WysiwydError) as info:
            c.densify(f.points, CALIB, [f.mask, f.mask.copy()])
    assert info.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED and info.value.attempts == 3
    assert "queue full" in info.value.message and delays == [1, 2]
    with Client(tiny_queue_server.target, retry=NO_RETRY) as c, pytest.raises(WysiwydError) as info:
        c.densify(f.points, CALIB, [f.mask, f.mask.copy()])
    assert info.value.attempts == 1


class _Flaky(densify_pb2_grpc.DensifierServicer):
    """Refuses the first ``fails`` calls the way the server will: a rich status with RetryInfo and ErrorInfo."""

    def __init__(self, fails: int, delay_s: float, code: int = code_pb2.RESOURCE_EXHAUSTED) -> None:
        self.fails, self.delay_s, self.code = fails, delay_s, code
        self.calls: list = []

    def Densify(self, request, context):
        self.calls.append(time.monotonic())
        if len(self.calls) <= self.fails:
            details = []
            for msg in (
                error_details_pb2.RetryInfo(retry_delay=duration_pb2.Duration(nanos=int(self.delay_s * 1e9))),
                error_details_pb2.ErrorInfo(reason="QUEUE_FULL", domain="wysiwyd.v1"),
                error_details_pb2.BadRequest(field_violations=[error_details_pb2.BadRequest.FieldViolation(field="instances")]),
            ):
                a = any_pb2.Any()
                a.Pack(msg)
                details.append(a)
            context.abort_with_status(rpc_status.to_status(status_pb2.Status(code=self.code, message="busy", details=details)))
        return pb.DensifyResponse(frame_id=request.frame_id, contract="stand-in")


@pytest.fixture
def flaky():
    servers = []

    def make(fails, delay_s, code=code_pb2.RESOURCE_EXHAUSTED):
        servicer = _Flaky(fails, delay_s, code)
        server = grpc.server(futures.ThreadPoolExecutor(2))
        densify_pb2_grpc.add_DensifierServicer_to_server(servicer, server)
        port = server.add_insecure_port("127.0.0.1:0")
        server.start()
        servers.append(server)
        return servicer, f"127.0.0.1:{port}"

    yield make
    for s in servers:
        s.stop(0)


def test_honours_retry_info(flaky):
    servicer, target = flaky(fails=2, delay_s=0.3, code=code_pb2.UNAVAILABLE)
    f = box_frame()
    waits = []
    # The backoff alone would wait at most 10 ms; the server asks for 300 ms.
    policy = RetryPolicy(max_attempts=5, initial_backoff_s=0.01, max_backoff_s=0.01, jitter=0.1)
    with Client(target, retry=policy, on_retry=lambda a, e, d: waits.append((e.retry_delay, e.reason, d))) as c:
        r = c.densify(f.points, CALIB, [f.mask], frame_id="x")
    assert r.attempts == 3 and r.frame_id == "x" and r.contract == "stand-in"
    assert [(rd, reason) for rd, reason, _ in waits] == [(pytest.approx(0.3), "QUEUE_FULL")] * 2
    assert all(0.3 <= d <= 0.33 for _, _, d in waits)
    gaps = [b - a for a, b in zip(servicer.calls, servicer.calls[1:])]
    assert len(gaps) == 2 and min(gaps) >= 0.29


def test_rich_error_fields_after_last_attempt(flaky):
    _, target = flaky(fails=10, delay_s=0.05)
    f = box_frame()
    with Client(target, retry=RetryPolicy(max_attempts=2)) as c, pytest.raises(WysiwydError) as info:
        c.densify(f.points, CALIB, [f.mask])
    e = info.value
    assert e.code == grpc.StatusCode.RESOURCE_EXHAUSTED and e.attempts == 2
    assert (e.reason, e.domain, e.field, e.retry_delay) == ("QUEUE_FULL", "wysiwyd.v1", "instances", pytest.approx(0.05))
    assert e.violations == [("instances", "")]


def test_timeout_is_the_whole_budget(flaky):
    _, target = flaky(fails=100, delay_s=0.2)
    f = box_frame()
    t0 = time.monotonic()
    with Client(target, retry=RetryPolicy(max_attempts=100), timeout=0.5) as c, pytest.raises(WysiwydError) as info:
        c.densify(f.points, CALIB, [f.mask])
    assert time.monotonic() - t0 < 1.0 and 2 <= info.value.attempts <= 3


def test_unavailable_until_the_server_is_up(binary, ort_lib, tmp_path):
    """A call made before the server listens is retried on UNAVAILABLE and lands once it is ready."""
    from _server import free_port

    port = free_port()
    f = box_frame()
    codes = []
    policy = RetryPolicy(max_attempts=200, initial_backoff_s=0.05, max_backoff_s=0.3)
    outcome: dict = {}
    with Client(f"127.0.0.1:{port}", retry=policy, timeout=120, on_retry=lambda a, e, d: codes.append(e.code)) as c:
        assert not c.ready(timeout=1)
        worker = threading.Thread(target=lambda: outcome.update(r=c.densify(f.points, CALIB, [f.mask])))
        worker.start()
        time.sleep(0.5)  # the call is already failing and retrying
        server = start_server(binary, ort_lib, tmp_path, name="late", grpc_port=port)
        try:
            worker.join(timeout=120)
            c.wait_ready(timeout=10)
        finally:
            server.stop()
    r = outcome["r"]
    assert len(r.instances[0].virtual_points) > 0 and r.attempts == len(codes) + 1 >= 2
    # Refused while nothing listened (the server binds once its models are warm).
    assert set(codes) == {grpc.StatusCode.UNAVAILABLE}

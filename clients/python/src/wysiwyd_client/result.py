"""Responses as numpy arrays and dataclasses."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Dict, List, Optional

import numpy as np

from ._proto import densify_pb2 as pb
from .request import method_name


def _points(data: bytes, columns: int) -> np.ndarray:
    """Packed little-endian float32 bytes to an (N, columns) array (a copy: owns its memory, writable)."""
    if len(data) % (4 * columns):
        raise ValueError(f"{len(data)} bytes is not a whole number of {columns}-float points")
    return np.frombuffer(data, dtype="<f4").reshape(-1, columns).astype(np.float32)


@dataclass(frozen=True)
class Timings:
    """The frame's per-stage times as the server measured them, in **microseconds** (integers).

    ``ifst_*``/``mdcnet_*``: ``queue`` is the wait in the model's batcher,
    ``compute`` the run time of the longest batch that carried one of the
    frame's instances; their sum is the stage's wall time. ``receive_us``
    is the request's arrival (unary gRPC: from its headers, so the body's
    transfer and protobuf decode). ``total_us`` is the whole frame inside
    the server. :meth:`ms` gives any of them in
    milliseconds.
    """

    receive_us: int = 0
    decode_us: int = 0
    frustum_us: int = 0
    split_us: int = 0
    ifst_queue_us: int = 0
    ifst_compute_us: int = 0
    mesh_us: int = 0
    mdcnet_queue_us: int = 0
    mdcnet_compute_us: int = 0
    unproject_us: int = 0
    encode_us: int = 0
    total_us: int = 0

    @classmethod
    def from_proto(cls, t: pb.StageTimings) -> "Timings":
        return cls(**{f.name: int(getattr(t, f.name)) for f in fields(cls)})

    def ms(self, stage: str) -> float:
        """One stage in milliseconds: ``timings.ms("total")``."""
        return getattr(self, f"{stage}_us") / 1000.0

    def as_ms(self) -> Dict[str, float]:
        """Every stage in milliseconds, keyed by stage name without the unit (``"ifst_queue"``)."""
        return {f.name[: -len("_us")]: getattr(self, f.name) / 1000.0 for f in fields(self)}


@dataclass(frozen=True)
class InstanceResult:
    """One instance's outcome.

    ``virtual_points``: (M, 4) float32 x, y, z, intensity in the lidar frame.
    ``kept_points``: (K, 4) float32, the real points IFST kept, or ``None``
    when the request did not ask for them (``return_kept``). ``method`` is
    the method that actually served the instance (``"wysiwyd"``,
    ``"nearest"``, ``"ipbasic"``); ``fallback_reason`` says why it differs
    from the requested one, ``None`` when it does not. ``confidence`` in
    [0, 1] is how far the lidar backs the learned answer (``None`` where IFST
    did not run); ``abstained`` means no virtual points were served because it
    was below the request's ``min_confidence`` (``fallback_reason`` says why);
    ``edge_trimmed_count`` is how many virtual points the edge trim left out
    (``edge_trim_px``); ``released_count`` is how many points IFST kept for
    this instance that lie on another instance's surface and were left to it
    (the server's ``--claim-radius-m``).
    """

    id: int
    class_name: str
    method: str
    fallback_reason: Optional[str]
    virtual_points: np.ndarray
    kept_points: Optional[np.ndarray]
    frustum_count: int
    confidence: Optional[float] = None
    abstained: bool = False
    edge_trimmed_count: int = 0
    released_count: int = 0

    @classmethod
    def from_proto(cls, r: pb.InstanceResult, with_kept: bool) -> "InstanceResult":
        virtual = _points(r.virtual_points, 4)
        if virtual.shape[0] != r.virtual_count:
            raise ValueError(f"instance {r.id}: virtual_count {r.virtual_count} but {virtual.shape[0]} points sent")
        kept = _points(r.kept_points, 4) if with_kept else None
        return cls(
            id=int(r.id),
            class_name=r.class_name,
            method=method_name(r.method),
            fallback_reason=r.fallback_reason or None,
            virtual_points=virtual,
            kept_points=kept,
            frustum_count=int(r.frustum_count),
            confidence=float(r.confidence) if r.HasField("confidence") else None,
            abstained=bool(r.abstained),
            edge_trimmed_count=int(r.edge_trimmed_count),
            released_count=int(r.released_count),
        )


@dataclass(frozen=True)
class DensifyResult:
    """A frame's result: per-instance results in request order, optional merged cloud, timings.

    ``merged_points`` is (N, 5) float32 (x, y, z, intensity, flag: 0 real,
    1 virtual) when the request set ``return_merged``, else ``None``.
    ``attempts`` counts the calls made, retries included (1 = no retry).
    """

    frame_id: str
    instances: List[InstanceResult]
    merged_points: Optional[np.ndarray]
    timings: Timings
    contract: str
    attempts: int = 1

    @classmethod
    def from_proto(cls, r: pb.DensifyResponse, *, with_merged: bool, with_kept: bool, attempts: int = 1) -> "DensifyResult":
        return cls(
            frame_id=r.frame_id,
            instances=[InstanceResult.from_proto(i, with_kept) for i in r.instances],
            merged_points=_points(r.merged_points, 5) if with_merged else None,
            timings=Timings.from_proto(r.timings),
            contract=r.contract,
            attempts=attempts,
        )

    def virtual_points(self) -> np.ndarray:
        """All instances' virtual points stacked, (M, 4) float32."""
        if not self.instances:
            return np.zeros((0, 4), np.float32)
        return np.concatenate([i.virtual_points for i in self.instances], axis=0)

    def by_id(self) -> Dict[int, InstanceResult]:
        return {i.id: i for i in self.instances}

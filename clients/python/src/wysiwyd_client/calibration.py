"""Camera calibration: KITTI calib files and matrices, to the proto message."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Union

import numpy as np

from ._proto import densify_pb2 as pb

# Alternative spellings seen in KITTI-derived datasets (tracking uses Tr_velo_cam, R_rect).
_ALIASES = {"Tr_velo_cam": "Tr_velo_to_cam", "R_rect": "R0_rect"}


def _matrix(values: object, shape: tuple[int, int], name: str) -> np.ndarray:
    m = np.asarray(values, dtype=np.float64)
    if m.size != shape[0] * shape[1]:
        raise ValueError(f"{name}: expected {shape[0]}x{shape[1]} = {shape[0] * shape[1]} values, got {m.size}")
    m = m.reshape(shape)
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name}: not all values are finite")
    return m


@dataclass(frozen=True)
class KittiCalibration:
    """The three matrices of a KITTI calib file (rectified camera 2).

    ``p2`` is 3x4, ``r0_rect`` 3x3 and ``tr_velo_to_cam`` 3x4 (row-major
    float64 arrays). A lidar point ``x`` projects to ``P2 @ R0 @ Tr @ [x, 1]``.
    """

    p2: np.ndarray
    r0_rect: np.ndarray
    tr_velo_to_cam: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "p2", _matrix(self.p2, (3, 4), "P2"))
        object.__setattr__(self, "r0_rect", _matrix(self.r0_rect, (3, 3), "R0_rect"))
        object.__setattr__(self, "tr_velo_to_cam", _matrix(self.tr_velo_to_cam, (3, 4), "Tr_velo_to_cam"))

    @classmethod
    def from_file(cls, path: Union[str, os.PathLike]) -> "KittiCalibration":
        """Reads ``P2``, ``R0_rect`` and ``Tr_velo_to_cam`` from a KITTI ``calib/NNNNNN.txt``."""
        entries: dict[str, list[float]] = {}
        for lineno, line in enumerate(Path(path).read_text().splitlines(), start=1):
            if ":" not in line:
                continue
            key, _, rest = line.partition(":")
            key = _ALIASES.get(key.strip(), key.strip())
            try:
                entries[key] = [float(v) for v in rest.split()]
            except ValueError as err:
                raise ValueError(f"{path}:{lineno}: {key}: {err}") from None
        missing = [k for k in ("P2", "R0_rect", "Tr_velo_to_cam") if k not in entries]
        if missing:
            raise ValueError(f"{path}: missing {', '.join(missing)} (a KITTI object-detection calib file has them)")
        return cls(*(np.asarray(entries[k]) for k in ("P2", "R0_rect", "Tr_velo_to_cam")))

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> "KittiCalibration":
        """From ``{"P2": ..., "R0_rect": ..., "Tr_velo_to_cam": ...}`` (any case, flat or 2D)."""
        lower = {_ALIASES.get(k, k).lower(): v for k, v in d.items()}
        try:
            return cls(*(np.asarray(lower[k], dtype=np.float64) for k in ("p2", "r0_rect", "tr_velo_to_cam")))
        except KeyError as err:
            raise ValueError(f"KITTI calibration dict lacks {err.args[0]!r}") from None

    def lidar_to_image(self) -> np.ndarray:
        """The 3x4 matrix taking homogeneous lidar points to homogeneous pixels."""
        r0 = np.eye(4)
        r0[:3, :3] = self.r0_rect
        tr = np.eye(4)
        tr[:3, :] = self.tr_velo_to_cam
        return self.p2 @ r0 @ tr

    def to_proto(self) -> pb.Calibration:
        return pb.Calibration(
            kitti=pb.KittiCalibration(
                p2=self.p2.ravel().tolist(),
                r0_rect=self.r0_rect.ravel().tolist(),
                tr_velo_to_cam=self.tr_velo_to_cam.ravel().tolist(),
            )
        )


@dataclass(frozen=True)
class GenericCalibration:
    """A pinhole camera: intrinsics ``k`` (3x3) and the rigid ``lidar_to_camera`` (4x4, or 3x4)."""

    k: np.ndarray
    lidar_to_camera: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", _matrix(self.k, (3, 3), "K"))
        t = np.asarray(self.lidar_to_camera, dtype=np.float64)
        if t.size == 12:  # 3x4 without the constant last row
            t = np.vstack([t.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
        object.__setattr__(self, "lidar_to_camera", _matrix(t, (4, 4), "lidar_to_camera"))

    def lidar_to_image(self) -> np.ndarray:
        return self.k @ self.lidar_to_camera[:3, :]

    def to_proto(self) -> pb.Calibration:
        return pb.Calibration(
            generic=pb.GenericCalibration(k=self.k.ravel().tolist(), lidar_to_camera=self.lidar_to_camera.ravel().tolist())
        )


CalibrationLike = Union[str, os.PathLike, KittiCalibration, GenericCalibration, Mapping[str, object], pb.Calibration]


def to_calibration(calibration: CalibrationLike) -> Union[KittiCalibration, GenericCalibration, pb.Calibration]:
    """Normalises what callers may pass as ``calibration``.

    Accepted: a KITTI calib file path; a :class:`KittiCalibration` or
    :class:`GenericCalibration`; a dict with ``P2``/``R0_rect``/``Tr_velo_to_cam``
    (KITTI) or ``K``/``lidar_to_camera`` (generic); a ready ``Calibration`` proto.
    """
    if isinstance(calibration, (KittiCalibration, GenericCalibration, pb.Calibration)):
        return calibration
    if isinstance(calibration, (str, os.PathLike)):
        return KittiCalibration.from_file(calibration)
    if isinstance(calibration, Mapping):
        keys = {k.lower() for k in calibration}
        if "k" in keys:
            lower = {k.lower(): v for k, v in calibration.items()}
            if "lidar_to_camera" not in lower:
                raise ValueError("generic calibration dict needs 'K' and 'lidar_to_camera'")
            return GenericCalibration(np.asarray(lower["k"], dtype=np.float64), np.asarray(lower["lidar_to_camera"], dtype=np.float64))
        return KittiCalibration.from_dict(calibration)
    raise TypeError(f"unsupported calibration type {type(calibration).__name__}")


def calibration_proto(calibration: CalibrationLike) -> pb.Calibration:
    c = to_calibration(calibration)
    return c if isinstance(c, pb.Calibration) else c.to_proto()

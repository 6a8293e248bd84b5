"""Reading a KITTI object-detection folder: velodyne/, calib/, image_2/ (for the size), label_2/."""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import List, Tuple, Union

import numpy as np

from .calibration import KittiCalibration

PathLike = Union[str, os.PathLike]


def read_velodyne(path: PathLike) -> np.ndarray:
    """A velodyne ``.bin`` as (N, 4) float32 x, y, z, intensity."""
    data = np.fromfile(path, dtype="<f4")
    if data.size % 4:
        raise ValueError(f"{path}: {data.size} floats is not a whole number of (x, y, z, intensity) points")
    return data.reshape(-1, 4).astype(np.float32)


def png_size(path: PathLike) -> Tuple[int, int]:
    """(height, width) from a PNG's IHDR chunk (no imaging library needed)."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    width, height = struct.unpack(">II", head[16:24])
    return int(height), int(width)


@dataclass(frozen=True)
class Label:
    """One line of ``label_2``: class, 2D box (left, top, right, bottom, pixels), and the rest verbatim."""

    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: Tuple[float, float, float, float]
    fields: Tuple[float, ...]


def read_labels(path: PathLike) -> List[Label]:
    out = []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) < 15:
            continue
        v = [float(x) for x in parts[1:]]
        out.append(Label(parts[0], v[0], int(v[1]), v[2], (v[3], v[4], v[5], v[6]), tuple(v[7:])))
    return out


class KittiFolder:
    """A KITTI ``training``-style folder; frame ids are the velodyne file stems."""

    def __init__(self, root: PathLike) -> None:
        self.root = Path(root)
        if not (self.root / "velodyne").is_dir():
            raise FileNotFoundError(f"{self.root}: no velodyne/ folder")

    def frame_ids(self) -> List[str]:
        return sorted(p.stem for p in (self.root / "velodyne").glob("*.bin"))

    def points(self, frame_id: str) -> np.ndarray:
        return read_velodyne(self.root / "velodyne" / f"{frame_id}.bin")

    def calibration(self, frame_id: str) -> KittiCalibration:
        return KittiCalibration.from_file(self.root / "calib" / f"{frame_id}.txt")

    def image_size(self, frame_id: str) -> Tuple[int, int]:
        """(height, width) of ``image_2/<id>.png``."""
        return png_size(self.root / "image_2" / f"{frame_id}.png")

    def labels(self, frame_id: str) -> List[Label]:
        return read_labels(self.root / "label_2" / f"{frame_id}.txt")

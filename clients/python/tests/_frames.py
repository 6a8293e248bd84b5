"""Small frames built in the tests: a lidar-sampled box in front of a pinhole camera, and its masks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from wysiwyd_client import GenericCalibration

HEIGHT, WIDTH = 375, 1242
# KITTI axes: lidar x forward, y left, z up; camera x right, y down, z forward.
LIDAR_TO_CAMERA = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
K = np.array([[720.0, 0.0, 620.0], [0.0, 720.0, 180.0], [0.0, 0.0, 1.0]])
CALIB = GenericCalibration(K, LIDAR_TO_CAMERA)


@dataclass
class BoxFrame:
    points: np.ndarray  # (N, 4) float32
    mask: np.ndarray  # (HEIGHT, WIDTH) bool: the box's visible faces
    box_px: Tuple[int, int, int, int]  # left, top, right (exclusive), bottom (exclusive)


def project(points: np.ndarray, calib: GenericCalibration = CALIB) -> np.ndarray:
    """(N, 3+) lidar points to (N, 2) pixel coordinates (u, v); points behind the camera get NaN."""
    h = np.c_[points[:, :3].astype(np.float64), np.ones(len(points))]
    uvw = h @ calib.lidar_to_image().T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    uv[uvw[:, 2] <= 0] = np.nan
    return uv


def box_frame(distance: float = 12.0, seed: int = 0) -> BoxFrame:
    """A car-sized box (4 x 1.8 x 1.5 m) facing the camera, sampled like a 64-beam lidar, on a ground plane.

    The mask is the box's projected front face, so every frustum point is
    either the box or the ground behind it: IFST has a real split to make.
    """
    rng = np.random.default_rng(seed)
    pts: List[np.ndarray] = []
    # The box's front face (x = distance) and its left side (y = 0.9), as beams and azimuth steps.
    for z in np.arange(-1.6, -0.1, 0.06):
        ys = np.arange(-0.9, 0.9, 0.03)
        pts.append(np.c_[np.full_like(ys, distance), ys, np.full_like(ys, z)])
        xs = np.arange(distance, distance + 4.0, 0.05)
        pts.append(np.c_[xs, np.full_like(xs, 0.9), np.full_like(xs, z)])
    # Ground (z = -1.73) from 4 m to 40 m.
    gx, gy = np.meshgrid(np.arange(4.0, 40.0, 0.25), np.arange(-8.0, 8.0, 0.25))
    ground = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, -1.73)]
    pts.append(ground[~((ground[:, 0] > distance) & (ground[:, 0] < distance + 4) & (np.abs(ground[:, 1]) < 0.9))])
    xyz = np.concatenate(pts) + rng.normal(0, 0.01, (sum(len(p) for p in pts), 3))
    points = np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype(np.float32)
    corners = np.array([[distance, y, z] for y in (-0.9, 0.9) for z in (-1.6, -0.1)])
    uv = project(corners)
    left, top = np.floor(uv.min(axis=0)).astype(int)
    right, bottom = np.ceil(uv.max(axis=0)).astype(int)
    mask = np.zeros((HEIGHT, WIDTH), dtype=bool)
    mask[top:bottom, left:right] = True
    return BoxFrame(points, mask, (int(left), int(top), int(right), int(bottom)))


def inside_box(uv: np.ndarray, box: Tuple[int, int, int, int], slack: float = 1.5) -> np.ndarray:
    left, top, right, bottom = box
    return (uv[:, 0] >= left - slack) & (uv[:, 0] <= right + slack) & (uv[:, 1] >= top - slack) & (uv[:, 1] <= bottom + slack)

"""A pinhole depth camera: intrinsics, depth image -> point cloud, and its frame conventions.

Camera frames are OpenCV's (x right, y down, z forward, metres); a pixel ``(u, v)`` (column, row)
covers ``[u, u + 1) x [v, v + 1)``, so its centre is at ``u + 0.5``: SAPIEN's renderer puts the
principal point at ``(W / 2, H / 2)`` with that convention (checked against its position texture).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The OpenCV camera frame seen from SAPIEN's camera entity frame (x forward, y left, z up).
CV_IN_SAPIEN = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


@dataclass(frozen=True)
class Intrinsics:
    """Focal lengths and principal point in pixels, image size."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y: float) -> Intrinsics:
        """Square pixels, vertical field of view ``fov_y`` (rad), principal point at the centre."""
        if width < 2 or height < 2:
            raise ValueError(f"image size must be at least 2 x 2, got {width} x {height}")
        if not 0.0 < fov_y < math.pi:
            raise ValueError(f"fov_y must be in (0, pi) rad, got {fov_y}")
        f = (height / 2.0) / math.tan(fov_y / 2.0)
        return cls(f, f, width / 2.0, height / 2.0, width, height)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix ``K``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self) -> np.ndarray:
        """``(H, W, 3)`` the direction of each pixel centre with ``z = 1`` (camera frame)."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(float)
        x = (u + 0.5 - self.cx) / self.fx
        y = (v + 0.5 - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)


def depth_to_points(depth: np.ndarray, K: Intrinsics, max_depth: float = np.inf) -> np.ndarray:
    """The ``(N, 3)`` points (camera frame) of the valid pixels of ``depth`` (``(H, W)``, metres
    along the optical axis): finite, positive and below ``max_depth``; a pixel with no return
    reads 0 (or NaN)."""
    depth = np.asarray(depth, dtype=float)
    if depth.shape != (K.height, K.width):
        raise ValueError(f"depth image is {depth.shape}, the intrinsics are {K.height} x {K.width}")
    valid = np.isfinite(depth) & (depth > 0.0) & (depth < max_depth)
    return K.rays()[valid] * depth[valid][:, None]

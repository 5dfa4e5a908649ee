"""Sensor imperfections: depth noise and dropout, and rigid calibration errors of exact size."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maniskill_recon.motion.trajectory import rot_exp


@dataclass(frozen=True)
class DepthNoise:
    """Per-pixel Gaussian noise of std ``std_m`` along the optical axis, and a fraction
    ``dropout`` of the valid pixels returning nothing (0), chosen uniformly at random."""

    std_m: float = 0.0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if not self.std_m >= 0.0:
            raise ValueError(f"depth noise std must be >= 0 m, got {self.std_m}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of ``depth`` (pixels without a return stay 0)."""
        out = np.array(depth, dtype=float)
        valid = np.isfinite(out) & (out > 0.0)
        if self.std_m > 0.0:
            out[valid] += rng.normal(0.0, self.std_m, int(valid.sum()))
        if self.dropout > 0.0:
            out[valid & (rng.random(out.shape) < self.dropout)] = 0.0
        return out


def rigid_offset(pos_m: float, angle_rad: float, rng: np.random.Generator) -> np.ndarray:
    """A 4x4 rigid transform of exactly ``pos_m`` translation (a uniformly random direction) and
    exactly ``angle_rad`` rotation (about a uniformly random axis)."""
    if pos_m < 0.0 or angle_rad < 0.0:
        raise ValueError(f"offset sizes must be >= 0, got {pos_m} m, {angle_rad} rad")
    d, a = rng.normal(size=3), rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = rot_exp(angle_rad * a / np.linalg.norm(a))
    T[:3, 3] = pos_m * d / np.linalg.norm(d)
    return T


def offset_sizes(T: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) of a rigid transform."""
    c = (float(np.trace(T[:3, :3])) - 1.0) / 2.0
    return float(np.linalg.norm(T[:3, 3])), math.acos(min(1.0, max(-1.0, c)))

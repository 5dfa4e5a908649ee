"""Pose errors of a face estimate or a docked foot, as the simulation measures a dock.

A foot frame docks on a face in any of its 4 rolls about the normal (the handling env's
``_foot_errors``): the angle is to the nearest of them, the position error is the distance between
the frame origins (the face centre).
"""

from __future__ import annotations

import math

import numpy as np

from maniskill_recon.motion.trajectory import rot_exp, rot_log

#: The 4 rolls of a face frame about its normal (z).
ROLLS = np.stack([rot_exp(np.array([0.0, 0.0, k * math.pi / 2])) for k in range(4)])


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle (rad) of the rotation between ``Ra`` and ``Rb``."""
    return float(np.linalg.norm(rot_log(np.asarray(Ra, dtype=float).T @ np.asarray(Rb, dtype=float))))


def pose_error(T: np.ndarray, T_true: np.ndarray, rolls: int = 4) -> tuple[float, float]:
    """``(position error m, angle error rad)`` of ``T`` against ``T_true``, the angle to the
    nearest of ``T_true``'s first ``rolls`` rolls about its z axis (1: no symmetry)."""
    if not 1 <= rolls <= 4:
        raise ValueError(f"rolls must be 1..4, got {rolls}")
    pos = float(np.linalg.norm(np.asarray(T)[:3, 3] - np.asarray(T_true)[:3, 3]))
    R = np.asarray(T_true)[:3, :3]
    return pos, min(rotation_angle(T[:3, :3], R @ ROLLS[k]) for k in range(rolls))

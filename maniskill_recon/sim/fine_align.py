"""Closed-loop fine alignment of a carried module that its scripted dock left out of tolerance.

**Why a dock ends out of tolerance.** The dynamic latch (:mod:`.handling_latch`) closes at the
first control step that finds foot_b within ``DYNAMIC_LATCH_POS_TOL`` (0.5 mm) of the grasp face
*as planned* (the module's lattice face), while foot_b is still approaching it, and holds the
module at the relative pose of that instant: the module rides that standoff, 0.3 to 0.5 mm along
the grasp normal, through the carry and is docked that far from its target (foot_b itself ends
within 0.2 mm of its planned dock pose, its base on its face). The module stays where it docked,
and when it is carried again the latch is again tested against its planned face: its old offset
and the new standoff add up. A module grasped on the same face carry after carry drifts out of the
2 mm tolerance (``unseen16-d8-s0-4``: 0.24, 0.45, 0.67, 1.14, 1.45, 1.91, then 2.21 mm).

**What the arm knows.** Its joint encoders, the face foot_a is latched on (the carry's
``base_pose``), when its latch closed (the latch reports it: ``is_grasped``), and where it left
every module it carried: its own estimate at each release, :func:`estimated_pose` at the dock's
joints (dead reckoning from the modules' lattice poses at the start; never the simulation's pose
of a module). From the joints at the latch, the module's pose in foot_b's frame
(:func:`latched_in_foot`); from the joints now, where the module is (:func:`estimated_pose`).
The estimate is off the truth by what the arm does not model, mostly the latch drive's compliance
at the release: 0.01 to 0.02 mm a carry (0.11 mm after ten carries of one module).

**What it does** (:func:`align`). Only when the scripted carry has ended, every target and the
settle sent, without the module docking, and only while the estimated error is above
:data:`MIN_CORRECTION_M`: foot_b moves by a quintic in joint space, from the measured joints, to
the pose that puts the estimated module on its target (as near as the 5-DOF arm reaches it: damped
least squares), and holds there; at most :data:`MAX_ROUNDS` times. A carry that docks during its
script is untouched. The docking error is the env's, measured before the latch to the structure
as always.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from maniskill_recon import contacts
from maniskill_recon.kinematics import fk
from maniskill_recon.motion.quintic import quintic, quintic_eval, sample_times
from maniskill_recon.motion.trajectory import follow_frame

#: Duration (s) of one correction move: short, so that the module crosses into the tolerance
#: still moving (the env docks a module at rest within tolerance: a slow approach would dock it
#: on the boundary).
ALIGN_S = 0.5
#: Control steps holding the corrected pose, for the module to come to rest (and dock).
HOLD_STEPS = 20
#: Corrections tried at most per carry.
MAX_ROUNDS = 3
#: Estimated module error (m, rad) below which the arm has nothing left to correct.
MIN_CORRECTION_M, MIN_CORRECTION_RAD = 1e-4, math.radians(0.01)
#: Damped least-squares iterations of the corrected pose (from the measured joints).
FIT_ITERATIONS = 6


def latched_in_foot(base_pose: np.ndarray, q_latch: np.ndarray, believed: np.ndarray) -> np.ndarray:
    """The module's pose in foot_b's frame as the arm estimates it at the latch: where its
    kinematic model puts foot_b at the latch's joints ``q_latch`` (foot_a on ``base_pose``), and
    where the arm believes the module was (``believed``, 4x4 world)."""
    return np.linalg.inv(np.asarray(base_pose, dtype=float) @ fk(q_latch)) @ np.asarray(believed, dtype=float)


def estimated_pose(base_pose: np.ndarray, q: np.ndarray, in_foot: np.ndarray) -> np.ndarray:
    """Where the arm estimates the latched module at joints ``q`` (4x4 world)."""
    return np.asarray(base_pose, dtype=float) @ fk(q) @ in_foot


def pose_error(T: np.ndarray, goal: np.ndarray) -> tuple[float, float]:
    """Distance (m) and rotation angle (rad) from ``T`` to ``goal``."""
    pos = float(np.linalg.norm(T[:3, 3] - goal[:3, 3]))
    d = float(np.linalg.norm(T[:3, :3] - goal[:3, :3]))  # |Ra - Rb|_F = 2 sqrt(2) sin(angle / 2)
    return pos, 2.0 * math.asin(min(1.0, d / math.sqrt(8.0)))


def correction_targets(
    base_pose: np.ndarray, q: np.ndarray, in_foot: np.ndarray, goal: np.ndarray, dt: float
) -> np.ndarray:
    """``pd_joint_pos_vel`` rows: from the measured joints ``q``, a quintic of :data:`ALIGN_S`
    to the joints that put the estimated module on ``goal``, then :data:`HOLD_STEPS` holding
    them at rest."""
    q = np.asarray(q, dtype=float)
    want = np.linalg.inv(base_pose) @ goal @ np.linalg.inv(in_foot)  # foot_b in foot_a's frame
    q_star = follow_frame(q[None], want @ np.linalg.inv(fk(q)), iterations=FIT_ITERATIONS)[0]
    qs, qd, _ = quintic_eval(quintic(q, q_star, ALIGN_S), sample_times(ALIGN_S, dt)[1:])
    hold = np.tile(np.concatenate([q_star, np.zeros(5)]), (HOLD_STEPS, 1))
    return np.vstack([np.hstack([qs, qd]), hold])


def join_tracks(
    first: dict[str, Any],
    second: dict[str, Any],
    summed: tuple[str, ...],
    maxed: tuple[str, ...],
    kept: tuple[str, ...],
) -> dict[str, Any]:
    """One result from two tracked motions in a row: ``second``'s (its end state), the ``summed``
    keys added, the ``maxed`` ones their maximum, the contacts merged, and the ``kept`` keys of
    ``first`` where it has them (what happened first)."""
    out = dict(second)
    for k in summed:
        out[k] = first[k] + second[k]
    for k in maxed:
        out[k] = max(first[k], second[k])
    out["contacts"] = contacts.merge([first["contacts"], second["contacts"]])
    out.update({k: first[k] for k in kept if k in first})
    return out


def _merged(first: dict[str, Any], more: dict[str, Any]) -> dict[str, Any]:
    """One carry's tracking measurements from its script (``first``) and a correction after it."""
    summed = ("steps", "sim_time_s", "foot_b_path_m", "joint_travel_rad", "unexpected_contact_steps")
    maxed = ("max_tracking_error_rad", "max_path_deviation_mm")
    return join_tracks(first, more, summed, maxed, ("first_unexpected_contact",))


def align(
    res: dict[str, Any],
    base_pose: np.ndarray,
    in_foot: np.ndarray,
    goal: np.ndarray,
    dt: float,
    play: Callable[[np.ndarray], dict[str, Any]],
    failed: Callable[[dict[str, Any]], bool],
) -> dict[str, Any]:
    """The fine alignment after a scripted carry whose measurements (``res``, with its ``info``)
    say the module has not docked: each round estimates the module's error from the measured
    joints (``res["q_end"]``) and ``in_foot``, and tracks the :func:`correction_targets` to
    ``goal`` with ``play``; none once the motion ``failed`` its move (a contact,
    a path deviation). Returns the carry's measurements, merged, with ``fine_alignment``: one row
    per round (the estimated error it corrected, in mm and deg)."""
    rounds: list[dict[str, float]] = []
    for _ in range(MAX_ROUNDS):
        if bool(res["info"]["is_docked"][0]) or failed(res):
            break
        pos, angle = pose_error(estimated_pose(base_pose, res["q_end"], in_foot), goal)
        if pos <= MIN_CORRECTION_M and angle <= MIN_CORRECTION_RAD:
            break
        more = play(correction_targets(base_pose, res["q_end"], in_foot, goal, dt))
        res = _merged(res, more)
        rounds.append(dict(estimated_pos_error_mm=pos * 1e3, estimated_angle_error_deg=math.degrees(angle)))
    res["fine_alignment"] = rounds
    return res

"""How long each segment of a motion takes: under the joint speed limits and, carrying a module,
under the joint effort limits.

Every segment is timed by a quintic at rest at both ends, whose peak speed is 15/8 of the mean and
whose peak acceleration is ``10 / sqrt(3)`` (5.77) times the travel over the time squared. The
speed bound alone lets the arm swing a 90 kg module as fast as an empty foot: the PD loop then
asks for ten times the motors' torque, saturates, and foot_b leaves its path by centimetres. So a
carry's segments are also long enough that moving the load (its inertia about each joint axis,
the arm's links beyond the joint as point masses: :func:`effort_time`, an upper bound) stays
within each joint's effort limit.
"""

from __future__ import annotations

import math

import numpy as np

from maniskill_recon.kinematics import fk_batch
from maniskill_recon.kinematics.constants import JOINT_EFFORT_NM, JOINT_VELOCITY_RAD_S
from maniskill_recon.motion.arm_geometry import joint_positions, pitch_axis
from maniskill_recon.motion.trajectory import HandlingPath

#: Peak of a rest-to-rest quintic's acceleration, in units of travel / time^2.
QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)
#: Share of each joint's effort limit that moving the load may take: all of it, as the torque
#: bound of :func:`effort_time` is conservative (line6's 90 kg carry: foot_b within 0.4 mm of its
#: path at 1.0, 0.2 mm at 0.5 with a 40% longer swing, 16 mm with the speed bound alone).
EFFORT_SHARE = 1.0
#: The arm's links beyond j2 as point masses (kg) at the middle of links 2, 3, 4 and at foot_b
#: (``assets/robots/walker5/walker5.urdf``).
LINK_MASSES_KG = (3.0, 3.0, 2.0, 2.0)
#: Shortest segment.
MIN_SEGMENT_S = 1.0


def velocity_time(q: np.ndarray) -> float:
    """Quintic segment time keeping the peak joint speed (15/8 of the mean) under the limit, with
    a 20% margin, over the joint samples ``q`` (``(n, 5)``: the travel of each joint is its
    largest of end-to-end and summed steps)."""
    travel = np.maximum(np.abs(q[-1] - q[0]), np.abs(np.diff(q, axis=0)).sum(axis=0))
    return max(MIN_SEGMENT_S, 1.2 * 1.875 * float(np.max(travel / np.asarray(JOINT_VELOCITY_RAD_S))))


def _line_distance(points: np.ndarray, origins: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Distance of ``points`` from the lines through ``origins`` along unit ``axes`` (broadcast)."""
    d = points - origins
    return np.linalg.norm(d - (d * axes).sum(-1, keepdims=True) * axes, axis=-1)


def joint_inertia(qs: np.ndarray, load: tuple[np.ndarray, float, float] | None = None) -> np.ndarray:
    """``(n, 5)`` inertia (kg m^2) about each joint's axis of what that joint turns, at the
    postures ``qs``: the links beyond it as point masses and, with ``load`` = ``(pose in foot_b's
    frame (4x4), mass, principal inertia)``, the carried module (parallel axes)."""
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    J = joint_positions(qs)  # (n, 5, 3): j1..j5
    v = pitch_axis(qs)[:, None, :]
    F = fk_batch(qs)
    axes = np.concatenate(
        [np.broadcast_to([0.0, 0.0, 1.0], (len(qs), 1, 3)), np.repeat(v, 3, axis=1), F[:, None, :3, 2]],
        axis=1,
    )
    bodies = [(J[:, 1] + J[:, 2]) / 2, (J[:, 2] + J[:, 3]) / 2, (J[:, 3] + J[:, 4]) / 2, J[:, 4]]
    out = np.zeros((len(qs), 5))
    for j in range(5):
        for k, (m, c) in enumerate(zip(LINK_MASSES_KG, bodies, strict=True)):
            if k + 1 >= j:  # link k + 2 (or foot_b) is turned by joints 1 .. k + 2
                out[:, j] += m * _line_distance(c, J[:, j], axes[:, j]) ** 2
    if load is not None:
        in_foot, mass, own = load
        centre = (F @ np.asarray(in_foot, dtype=float))[:, :3, 3]
        for j in range(5):
            out[:, j] += mass * _line_distance(centre, J[:, j], axes[:, j]) ** 2 + own
    return out


def effort_time(q: np.ndarray, inertia: np.ndarray) -> float:
    """Quintic segment time over the joint samples ``q`` whose torques stay under
    :data:`EFFORT_SHARE` of each joint's effort limit, for the ``inertia`` (``(5,)``, the
    largest along the segment) bounded conservatively: joint ``j`` needs up to
    ``sum_k sqrt(I_j I_k) |qdd_k|`` to accelerate (the coupling of a mass matrix is at most the
    geometric mean of its diagonal) and ``I_j w^2`` against the load's centripetal pull, with ``w``
    the summed joint speed; both scale with ``1 / T^2``."""
    travel = np.maximum(np.abs(q[-1] - q[0]), np.abs(np.diff(q, axis=0)).sum(axis=0))
    root = np.sqrt(inertia)
    accel = QUINTIC_PEAK_ACCEL * root * float(root @ travel)
    spin = 1.875**2 * inertia * float(travel.sum()) ** 2
    limit = EFFORT_SHARE * np.asarray(JOINT_EFFORT_NM)
    return float(np.sqrt((accel + spin) / limit).max())


def segment_time(q: np.ndarray, load: tuple[np.ndarray, float, float] | None = None) -> float:
    """The time of one segment through the joint samples ``q``: under the speed limits and, with a
    ``load``, the effort limits (:func:`joint_inertia` at the samples)."""
    t = velocity_time(q)
    if load is None:
        return t
    return max(t, effort_time(q, joint_inertia(q, load).max(axis=0)))


def durations_of(
    path: HandlingPath, load: tuple[np.ndarray, float, float] | None = None
) -> tuple[float, ...]:
    """Segment times of a carry: retreat, each swing segment, dock (:func:`segment_time`; the swing
    segments sampled at 9 postures each), with the carried ``load`` when given."""
    knots = path.swing_knots
    swings = [segment_time(np.linspace(a, b, 9), load) for a, b in zip(knots[:-1], knots[1:], strict=True)]
    return (segment_time(path.retreat, load), *swings, segment_time(path.dock, load))

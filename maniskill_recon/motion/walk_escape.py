"""The swing planner's last resort: an escape from a stretched start.

A carry or a step can leave the arm stretched along the structure (links 2 and 3 in line, foot_b
on a face about as far from the root as the chain reaches): lifting foot_b along its face normal
then leaves the reachable set or touches something at once, so :func:`~maniskill_recon.motion
.swing_plan.free_lift` finds no lift, the RRT-Connect stage of :func:`~maniskill_recon.motion.swing_plan
.plan_swing` (which starts from the lifted foot) is skipped, and every direct and upright swing
touches the structure. Seen from the start, though, a short turn of the joints towards the upright
arm raises foot_b off its face (the whole stretched arm swings up about its shoulder) and leaves
room to plan from.

The **escape** is the shortest joint line from the start part of the way to the upright arm
(then, where that is blocked, towards the lifted landing: :data:`ESCAPE_FRACTIONS`) that is free
in the arm model (:meth:`~maniskill_recon.motion.walk_model.ArmModel.blocked`, sampled so that no
point of the arm moves more than a walking step between two samples), never presses foot_b's
plate into the face it leaves, and ends with every plate corner :data:`ESCAPE_RISE_M` off that
face. RRT-Connect then joins the escape posture to the lifted landing, checked finer and with a
little clearance to spare near the structure (:data:`ESCAPE_EDGE_STEP_RAD`,
:data:`ESCAPE_PAD_M`); the swing goes through the escape posture and the path's knots as vias.
Whether the swing is taken is still decided by scoring every one of its samples, as for any
other candidate, so an escape swing the planner returns as free is free in the same model.

Only the plain margins are asked (not the swing clearance away from the ends, which the RRT
stage of :func:`~maniskill_recon.motion.swing_plan.plan_swing` tries first): the chain is always
within that clearance of the cube foot_a stands on (:attr:`~maniskill_recon.motion.walk_model
.ArmModel.always_near`), so that search can only fail.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk, fk_batch
from maniskill_recon.motion.arm_geometry import PLANNING_CLEARANCE_M
from maniskill_recon.motion.collision import swept_samples
from maniskill_recon.motion.handling import ARM_REACH_M, PLATE_CORNERS
from maniskill_recon.motion.joint_planner import EDGE_STEP_RAD, rrt_connect
from maniskill_recon.motion.walk_model import ArmModel

#: Fractions of the joint line from the start towards a target posture tried as escapes, shortest
#: first (at the 1.5 m of a stretched arm, 0.05 of a 90 degree shoulder turn raises foot_b ~10 cm).
ESCAPE_FRACTIONS = (0.02, 0.05, 0.1, 0.2, 0.3)
#: Height off its face that every corner of foot_b's plate must reach at the escape posture: the
#: planning clearance, so that the plate clears its own face by the collision model's margin.
ESCAPE_RISE_M = PLANNING_CLEARANCE_M
#: Largest distance any point of the arm moves between two checked samples of the escape line:
#: the walking swings' step (:data:`~maniskill_recon.motion.swing_plan.WALK_STEP_M`).
ESCAPE_STEP_M = PLANNING_CLEARANCE_M
#: RRT-Connect's edge check from an escape: a quarter of its default step, under 1 cm of motion at
#: the 1.6 m of a stretched arm's tip (the default's 3 cm there let foot_b's plate graze a cube
#: between two checks: the path starts by the faces).
ESCAPE_EDGE_STEP_RAD = EDGE_STEP_RAD / 4
#: Clearance beyond the model's margins asked of RRT-Connect's checked postures from an escape:
#: half of what the tip moves between two checks, so that the postures between them keep the
#: margins (measured: without it most escape paths graze a cube by a few millimetres).
ESCAPE_PAD_M = PLANNING_CLEARANCE_M / 2
#: RRT-Connect's budget from an escape (samples, and nodes per tree): the searches that succeed
#: there need far fewer, and each failed one costs seconds.
ESCAPE_RRT_SAMPLES = 1000


def plate_rise(q0: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """``(N,)`` height of the lowest corner of foot_b's plate at each posture ``qs`` above the
    face foot_b stands on at ``q0`` (the plane of the plate's underside there; root frame)."""
    F0 = fk(np.asarray(q0, dtype=float))
    corners = (fk_batch(np.atleast_2d(qs)) @ PLATE_CORNERS.T)[:, :3, :]  # (N, 3, 8)
    return np.einsum("i,nij->nj", F0[:3, 2], corners - F0[:3, 3, None]).min(axis=1)


def escape_posture(model: ArmModel, q0: np.ndarray, toward: np.ndarray) -> np.ndarray | None:
    """The shortest escape from ``q0`` on the joint line to ``toward``: the first posture at
    :data:`ESCAPE_FRACTIONS` of the way whose line from ``q0`` (``q0`` itself excluded: the start
    sits by its face) is free in ``model`` at every sample, never brings a corner of foot_b's
    plate below the face it leaves, and ends with all of them :data:`ESCAPE_RISE_M` above it;
    None when there is none."""
    blocked = model.blocked()
    for s in ESCAPE_FRACTIONS:
        e = q0 + s * (toward - q0)
        line = swept_samples(q0, e, ARM_REACH_M, ESCAPE_STEP_M)[1:]
        rise = plate_rise(q0, line)
        # the plate's underside starts in the face plane: below it (beyond rounding) is into the face
        if rise.min() >= -1e-9 and rise[-1] >= ESCAPE_RISE_M and not blocked(line):
            return e
    return None


def escape_vias(
    model: ArmModel, q0: np.ndarray, upright: np.ndarray, goal: np.ndarray, seed: int = 0
) -> list[np.ndarray] | None:
    """The vias of a swing from the stretched start ``q0`` to the lifted landing ``goal``: an
    escape posture (:func:`escape_posture`, towards the ``upright`` arm first, then towards
    ``goal``), then the inner knots of an RRT-Connect path from it to ``goal`` free in ``model``
    with :data:`ESCAPE_PAD_M` to spare at its checks; None when no escape connects.
    Deterministic for a given ``seed``."""
    limits = np.asarray(JOINT_LIMITS_RAD)
    blocked = model.blocked(ESCAPE_PAD_M)
    for toward in (upright, goal):
        e = escape_posture(model, q0, toward)
        if e is None:
            continue
        path = rrt_connect(
            blocked,
            e,
            goal,
            limits,
            seed=seed,
            max_nodes=ESCAPE_RRT_SAMPLES,
            max_samples=ESCAPE_RRT_SAMPLES,
            step_rad=ESCAPE_EDGE_STEP_RAD,
        )
        if path is not None:
            return [e, *path[1:-1]]
    return None

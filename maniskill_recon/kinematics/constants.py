"""Geometric and actuator constants of the 5-DOF walking arm ("walker5").

Single source of truth: the closed-form kinematics (:mod:`maniskill_recon.kinematics.closed_form`)
and the URDF generator (``assets/robots/walker5/make_walker5.py``) both read these values, so the
analytic model and the simulated robot cannot drift apart.

Everything is SI (metres, radians, kilograms, newton-metres, radians per second).
"""

from __future__ import annotations

import math
from typing import Final

#: Edge length of one cube module.
MODULE_EDGE_M: Final[float] = 0.5

_L: Final[float] = MODULE_EDGE_M

#: Distances along the straight arm: foot_a/j1 -> j2, j2 -> j3, j3 -> j4, j4 -> j5/foot_b.
#: Symmetric (a1 == a4, a2 == a3) so either foot can act as the base with the same kinematics.
LINK_LENGTHS_M: Final[tuple[float, float, float, float]] = (1.0 * _L, 1.5 * _L, 1.5 * _L, 1.0 * _L)

#: Total length of the straight arm (foot plate to foot plate): 5 L.
ARM_LENGTH_M: Final[float] = sum(LINK_LENGTHS_M)

#: Number of actuated joints (j1..j5).
NUM_JOINTS: Final[int] = 5

#: Names as they appear in the URDF, root first.
LINK_NAMES: Final[tuple[str, ...]] = ("foot_a", "link1", "link2", "link3", "link4", "foot_b")
JOINT_NAMES: Final[tuple[str, ...]] = ("j1", "j2", "j3", "j4", "j5")

#: Roll joints j1/j5 turn a full revolution (one branch per angle, no 2*pi duplicates in IK).
ROLL_LIMIT_RAD: Final[float] = math.pi

#: Pitch joints j2..j4 stop 15 degrees short of folding the arm onto itself: a folded pair of
#: 0.16 m-thick links needs some clearance. The collision-free one-edge walking steps (top->top of
#: the neighbour, top->side over a convex edge; tests/test_kinematics.py) need at most ~141 deg,
#: so 165 deg leaves them well inside.
PITCH_LIMIT_RAD: Final[float] = math.pi - math.radians(15.0)

#: (lower, upper) per joint, j1..j5.
JOINT_LIMITS_RAD: Final[tuple[tuple[float, float], ...]] = (
    (-ROLL_LIMIT_RAD, ROLL_LIMIT_RAD),
    (-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD),
    (-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD),
    (-PITCH_LIMIT_RAD, PITCH_LIMIT_RAD),
    (-ROLL_LIMIT_RAD, ROLL_LIMIT_RAD),
)

#: Actuator limits. Space manipulators move slowly; the pitch joints carry the larger moment arm.
JOINT_EFFORT_NM: Final[tuple[float, ...]] = (60.0, 120.0, 120.0, 120.0, 60.0)
JOINT_VELOCITY_RAD_S: Final[tuple[float, ...]] = (0.5, 0.5, 0.5, 0.5, 0.5)

#: Collision / visual geometry.
LINK_RADIUS_M: Final[float] = 0.08
#: Docking plates must fit inside a 0.5 m face with margin for the latches.
FOOT_PLATE_SIZE_M: Final[tuple[float, float, float]] = (0.3, 0.3, 0.03)
#: The pitch joints' hubs: cylinders of the link radius along the pitch axis, this long.
HUB_LENGTH_M: Final[float] = 2.2 * LINK_RADIUS_M
#: Axial gap between a foot plate and the end of the link tube next to it.
PLATE_GAP_M: Final[float] = 0.01

#: Masses: thin-walled CFRP tubes (~4 kg/m incl. harness) and aluminium docking feet.
LINK_LINEAR_DENSITY_KG_M: Final[float] = 4.0
FOOT_MASS_KG: Final[float] = 2.0

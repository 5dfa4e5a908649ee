"""Closed-form kinematics of the 5-DOF walking arm (walker5).

``fk``/``ik`` work on one pose, ``fk_batch``/``ik_batch`` on ``(B, ...)`` arrays. Conventions and
the IK derivation are documented in :mod:`maniskill_recon.kinematics.closed_form`; geometry in
:mod:`maniskill_recon.kinematics.constants`.
"""

from .batch import MAX_BRANCHES, fk_batch, ik_batch
from .closed_form import fk, ik
from .constants import JOINT_LIMITS_RAD, LINK_LENGTHS_M, MODULE_EDGE_M

__all__ = [
    "JOINT_LIMITS_RAD",
    "LINK_LENGTHS_M",
    "MAX_BRANCHES",
    "MODULE_EDGE_M",
    "fk",
    "fk_batch",
    "ik",
    "ik_batch",
]

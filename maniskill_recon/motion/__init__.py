"""Motion planning of the walking arm: the surface map with A* (where to step) and trajectories
(how to move the joints), after section IV.B of the paper."""

from .arm_geometry import chain_clearance, chain_collides, joint_positions
from .quintic import JointTrajectory, joint_trajectory, quintic, quintic_eval
from .self_collision import self_clearance, self_collides
from .surface_map import SurfaceMap, face_frame, max_step_manhattan
from .trajectory import HandlingPath, cartesian_line, handling_path

__all__ = [
    "HandlingPath",
    "JointTrajectory",
    "SurfaceMap",
    "cartesian_line",
    "chain_clearance",
    "chain_collides",
    "face_frame",
    "handling_path",
    "joint_positions",
    "joint_trajectory",
    "max_step_manhattan",
    "quintic",
    "quintic_eval",
    "self_clearance",
    "self_collides",
]

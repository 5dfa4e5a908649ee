"""The spacecraft lattice model: exact semantics shared by planners, environments and files."""

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import (
    DIRECTIONS,
    IDENTITY,
    NUM_ORIENTATIONS,
    orientation_from_faces,
    orientation_to_faces,
)
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Target, TargetEntry, Task

__all__ = [
    "DIRECTIONS",
    "IDENTITY",
    "NUM_ORIENTATIONS",
    "Configuration",
    "Move",
    "Plan",
    "ReconError",
    "Target",
    "TargetEntry",
    "Task",
    "orientation_from_faces",
    "orientation_to_faces",
]

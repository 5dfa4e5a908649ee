"""Planning environments. Importing this package registers ``SpacecraftReconfig-v1`` with gymnasium.

``gymnasium.make("SpacecraftReconfig-v1", tasks=...)`` gives the single env; ``gymnasium.make_vec(...,
num_envs=N, vectorization_mode="vector_entry_point", device=...)`` the natively batched torch env.
"""

from maniskill_recon.envs.batched import BatchedSpacecraftReconfigEnv
from maniskill_recon.envs.single import SpacecraftReconfigEnv
from maniskill_recon.envs.task_sources import ScrambleSource, TaskList, TaskSource, as_task_source
from maniskill_recon.registration import PLANNING_ENV_ID as ENV_ID
from maniskill_recon.registration import register_all

register_all()  # also when this package is imported on its own

__all__ = [
    "ENV_ID",
    "BatchedSpacecraftReconfigEnv",
    "ScrambleSource",
    "SpacecraftReconfigEnv",
    "TaskList",
    "TaskSource",
    "as_task_source",
]

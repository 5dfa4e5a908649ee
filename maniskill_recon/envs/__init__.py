"""Planning environments. Importing this package registers ``SpacecraftReconfig-v1`` with gymnasium.

``gymnasium.make("SpacecraftReconfig-v1", tasks=...)`` gives the single env; ``gymnasium.make_vec(...,
num_envs=N, vectorization_mode="vector_entry_point", device=...)`` the natively batched torch env.
"""

import gymnasium as gym

from maniskill_recon.envs.batched import BatchedSpacecraftReconfigEnv
from maniskill_recon.envs.single import SpacecraftReconfigEnv
from maniskill_recon.envs.task_sources import ScrambleSource, TaskList, TaskSource, as_task_source

ENV_ID = "SpacecraftReconfig-v1"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="maniskill_recon.envs.single:SpacecraftReconfigEnv",
        vector_entry_point="maniskill_recon.envs.batched:BatchedSpacecraftReconfigEnv",
    )

__all__ = [
    "ENV_ID",
    "BatchedSpacecraftReconfigEnv",
    "ScrambleSource",
    "SpacecraftReconfigEnv",
    "TaskList",
    "TaskSource",
    "as_task_source",
]

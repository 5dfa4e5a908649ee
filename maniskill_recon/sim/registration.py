"""The makers behind the gymnasium ids of the ManiSkill tasks (:mod:`maniskill_recon.registration`).

Importing this module imports SAPIEN and ManiSkill; gymnasium does so only when a task is made.
Each task class is also entered in ManiSkill's own registry (``REGISTERED_ENVS``), which some of
ManiSkill's tools consult.
"""

from __future__ import annotations

from typing import Any

from mani_skill.utils.registration import REGISTERED_ENVS, register
from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

from maniskill_recon.registration import HANDLING_ENV_ID, MANISKILL_ENVS, WALK_ENV_ID
from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv
from maniskill_recon.sim.walk_env import SpacecraftWalkStepEnv

_CLASSES: dict[str, type[SpacecraftStructureEnv]] = {
    HANDLING_ENV_ID: SpacecraftHandlingEnv,
    WALK_ENV_ID: SpacecraftWalkStepEnv,
}
for _id, _cls in _CLASSES.items():
    if _id not in REGISTERED_ENVS:
        register(_id, _cls, max_episode_steps=MANISKILL_ENVS[_id][1])


def make_handling(**kwargs: Any) -> SpacecraftHandlingEnv:
    """``gymnasium.make("SpacecraftHandling-v1", **kwargs)``'s entry point."""
    return SpacecraftHandlingEnv(**kwargs)


def make_walk_step(**kwargs: Any) -> SpacecraftWalkStepEnv:
    """``gymnasium.make("SpacecraftWalkStep-v1", **kwargs)``'s entry point."""
    return SpacecraftWalkStepEnv(**kwargs)


def _vec(env_id: str, **kwargs: Any) -> ManiSkillVectorEnv:
    import gymnasium as gym

    return ManiSkillVectorEnv(gym.make(env_id, **kwargs))


def make_handling_vec(**kwargs: Any) -> ManiSkillVectorEnv:
    """``gymnasium.make_vec("SpacecraftHandling-v1", ...)``: ManiSkill's vector wrapper."""
    return _vec(HANDLING_ENV_ID, **kwargs)


def make_walk_step_vec(**kwargs: Any) -> ManiSkillVectorEnv:
    """``gymnasium.make_vec("SpacecraftWalkStep-v1", ...)``: ManiSkill's vector wrapper."""
    return _vec(WALK_ENV_ID, **kwargs)

"""SAPIEN/ManiSkill simulation of the walking arm handling spacecraft modules.

Importing this package registers the agent ``walker5`` (:class:`~.agent.Walker5`) and the
environments ``SpacecraftHandling-v1`` (:class:`~.handling_env.SpacecraftHandlingEnv`, one carry)
and ``SpacecraftWalkStep-v1`` (:class:`~.walk_env.SpacecraftWalkStepEnv`, one walking step) with
ManiSkill. It needs SAPIEN and ManiSkill, so :mod:`maniskill_recon` does not import it by itself.
"""

from maniskill_recon.motion.handling import HandlingSetup, plan_handling
from maniskill_recon.sim.agent import Walker5
from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv
from maniskill_recon.sim.walk_env import SpacecraftWalkStepEnv

__all__ = ["HandlingSetup", "SpacecraftHandlingEnv", "SpacecraftWalkStepEnv", "Walker5", "plan_handling"]

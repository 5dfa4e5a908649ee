"""SAPIEN/ManiSkill simulation of the walking arm handling spacecraft modules.

The environments ``SpacecraftHandling-v1`` (:class:`~.handling_env.SpacecraftHandlingEnv`, one
carry) and ``SpacecraftWalkStep-v1`` (:class:`~.walk_env.SpacecraftWalkStepEnv`, one walking step)
are known to gymnasium from ``import maniskill_recon`` on (:mod:`maniskill_recon.registration`);
this package, which needs SAPIEN and ManiSkill, is imported when one of them is made. Importing it
registers the agent ``walker5`` (:class:`~.agent.Walker5`) and both tasks with ManiSkill.
"""

from maniskill_recon.motion.handling import HandlingSetup, plan_handling
from maniskill_recon.sim import registration as _registration  # noqa: F401  (ManiSkill registry)
from maniskill_recon.sim.agent import Walker5
from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv
from maniskill_recon.sim.walk_env import SpacecraftWalkStepEnv

__all__ = ["HandlingSetup", "SpacecraftHandlingEnv", "SpacecraftWalkStepEnv", "Walker5", "plan_handling"]

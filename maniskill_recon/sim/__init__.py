"""SAPIEN/ManiSkill simulation of the walking arm handling spacecraft modules.

Importing this package registers the agent ``walker5`` (:class:`~.agent.Walker5`) and the
environment ``SpacecraftHandling-v1`` (:class:`~.handling_env.SpacecraftHandlingEnv`) with
ManiSkill. It needs SAPIEN and ManiSkill, so :mod:`maniskill_recon` does not import it by itself.
"""

from maniskill_recon.sim.agent import Walker5
from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv
from maniskill_recon.sim.handling_plan import HandlingSetup, plan_handling

__all__ = ["HandlingSetup", "SpacecraftHandlingEnv", "Walker5", "plan_handling"]

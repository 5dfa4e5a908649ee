"""Search planners. Importing this package registers them in :data:`PLANNERS`."""

from maniskill_recon.planners import (  # noqa: F401  (registration)
    arm_aware,
    arm_plan,
    arm_search,
    astar,
    beam,
    best,
    constructive,
    greedy,
    policy,
    policy_arm,
    policy_arm_beam,
)
from maniskill_recon.planners.base import PLANNERS, PlanResult, plan

__all__ = ["PLANNERS", "PlanResult", "plan"]

"""Search planners. Importing this package registers them in :data:`PLANNERS`."""

from maniskill_recon.planners import arm_aware, arm_search, astar, beam, best, greedy, policy  # noqa: F401  (registration)
from maniskill_recon.planners.base import PLANNERS, PlanResult, plan

__all__ = ["PLANNERS", "PlanResult", "plan"]

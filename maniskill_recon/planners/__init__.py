"""Search planners. Importing this package registers them in :data:`PLANNERS`."""

from maniskill_recon.planners import astar, beam, best, greedy  # noqa: F401  (registration)
from maniskill_recon.planners.base import PLANNERS, PlanResult, plan

__all__ = ["PLANNERS", "PlanResult", "plan"]

"""What every planner returns, and the registry behind ``recon plan --planner NAME``."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from maniskill_recon.model.task import Plan, Task


@dataclass
class PlanResult:
    """A planner's answer.

    ``optimal`` is True only when the plan is proven optimal (it meets a proven lower bound);
    ``lower_bound`` is the best lower bound the planner proved (at least the task's LB).
    ``solved`` is False when no plan was found within the limits (``plan`` is then None).
    """

    planner: str
    plan: Plan | None
    lower_bound: int
    optimal: bool
    wall_s: float
    expanded: int = 0
    info: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.plan is not None

    @property
    def num_moves(self) -> int | None:
        return None if self.plan is None else len(self.plan.moves)


class Deadline:
    """Wall-clock budget; ``None`` means no limit."""

    def __init__(self, seconds: float | None) -> None:
        self.start = time.perf_counter()
        self.end = None if seconds is None else self.start + seconds

    def expired(self) -> bool:
        return self.end is not None and time.perf_counter() >= self.end

    def remaining(self) -> float | None:
        return None if self.end is None else max(0.0, self.end - time.perf_counter())

    def elapsed(self) -> float:
        return time.perf_counter() - self.start


PlannerFn = Callable[..., PlanResult]
PLANNERS: dict[str, PlannerFn] = {}


def register(name: str) -> Callable[[PlannerFn], PlannerFn]:
    def deco(fn: PlannerFn) -> PlannerFn:
        PLANNERS[name] = fn
        return fn

    return deco


def plan(task: Task, planner: str = "best", time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """Run the named planner. Raises KeyError with the known names for an unknown planner."""
    if planner not in PLANNERS:
        raise KeyError(f"unknown planner {planner!r} (known: {', '.join(sorted(PLANNERS))})")
    return PLANNERS[planner](task, time_limit=time_limit, seed=seed)

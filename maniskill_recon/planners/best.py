"""``best``: the strongest planner, a portfolio that proves optimality whenever it can.

1. Narrow beam searches (widths 1 and 4) and then ``greedy`` give first plans in milliseconds.
2. A plan that meets LB is optimal. Otherwise partial-expansion A* looks for a shorter plan within
   part of the budget; exhausting its search proves the current plan optimal.
3. The rest of the budget goes to wider beam searches, then to exact repair of the plan's end game.
The returned ``lower_bound`` is the best bound proven on the way (A*'s largest exhausted f).

From ``CONSTRUCTIVE_FROM`` modules on, where the searches above no longer finish (no plan in 60 s at 128
modules), ``best`` plans with ``constructive`` (each misplaced module moved about once, seconds for
thousands of modules) and spends the rest of the budget on exact end-game repair while that is cheap.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners.astar import astar
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.beam import beam_search
from maniskill_recon.planners.constructive import constructive
from maniskill_recon.planners.greedy import greedy
from maniskill_recon.planners.problem import SearchProblem
from maniskill_recon.planners.repair import repair, steps_of

DEFAULT_TIME_LIMIT_S = 10.0
GREEDY_SHARE = 0.2
ASTAR_SHARE = 0.4
#: from this many modules on ``best`` is ``constructive`` plus end-game repair (the suites up to 64 keep
#: the search portfolio)
CONSTRUCTIVE_FROM = 65
#: the exact end-game repair replays the plan on the reference model (O(N) a move): only up to here,
#: and for at most this long (it gains a move or two on a constructive plan, mostly in the first seconds)
REPAIR_UP_TO = 256
REPAIR_MAX_S = 5.0


@register("best")
def best(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """Portfolio of beam, greedy, exact A* and plan repair (default budget 10 s)."""
    deadline = Deadline(DEFAULT_TIME_LIMIT_S if time_limit is None else time_limit)
    if task.num_modules >= CONSTRUCTIVE_FROM:
        return _best_large(task, deadline, seed)
    problem = SearchProblem(task)
    lb = problem.initial.unsatisfied
    plan: Plan | None = None
    expanded = 0
    stages: list[tuple[str, int | None]] = []

    def done() -> bool:
        return (plan is not None and len(plan.moves) <= lb) or deadline.expired()

    def try_beam(width: int) -> None:
        nonlocal plan, expanded
        steps, n = beam_search(problem, width, deadline, np.random.default_rng([seed, width]))
        expanded += n
        stages.append((f"beam{width}", None if steps is None else len(steps)))
        if steps is not None and (plan is None or len(steps) < len(plan.moves)):
            plan = problem.to_plan(steps)

    for width in (1, 4):
        try_beam(width)
        if done():
            break
    if not done():
        # greedy always finds a plan given time: without one yet, it gets most of the budget
        share = GREEDY_SHARE if plan is not None else 0.8
        first = greedy(task, time_limit=share * (deadline.remaining() or 0.0), seed=seed)
        expanded += first.expanded
        stages.append(("greedy", first.num_moves))
        if first.plan is not None and (plan is None or len(first.plan.moves) < len(plan.moves)):
            plan = first.plan
    if not done():
        exact = astar(
            task,
            time_limit=ASTAR_SHARE * (deadline.remaining() or 0.0),
            upper_bound=None if plan is None else len(plan.moves),
            seed=seed,
        )
        expanded += exact.expanded
        lb = max(lb, exact.lower_bound)
        stages.append(("astar", exact.num_moves))
        if exact.plan is not None:
            plan = exact.plan
            lb = len(plan.moves)  # A*'s first goal is optimal
        elif plan is not None and exact.info.get("exhausted"):
            lb = len(plan.moves)
    for width in (16, 64, 256, 1024, 4096):
        if done():
            break
        try_beam(width)
    if plan is not None and not done():
        steps = repair(problem, steps_of(problem, plan), deadline)
        stages.append(("repair", len(steps)))
        if len(steps) < len(plan.moves):
            plan = problem.to_plan(steps)
    optimal = plan is not None and len(plan.moves) <= lb
    return PlanResult("best", plan, lb, optimal, deadline.elapsed(), expanded, {"stages": stages})


def _best_large(task: Task, deadline: Deadline, seed: int) -> PlanResult:
    """``constructive``, then exact repair of the plan's end game within the budget (small N only)."""
    first = constructive(task, time_limit=deadline.remaining(), seed=seed)
    lb = task.lower_bound()
    plan = first.plan
    stages: list[tuple[str, int | None]] = [("constructive", first.num_moves)]
    if (
        plan is not None
        and len(plan.moves) > lb
        and task.num_modules <= REPAIR_UP_TO
        and not deadline.expired()
    ):
        problem = SearchProblem(task)
        budget = Deadline(min(REPAIR_MAX_S, deadline.remaining() or 0.0))
        steps = repair(problem, steps_of(problem, plan), budget)
        stages.append(("repair", len(steps)))
        if len(steps) < len(plan.moves):
            plan = problem.to_plan(steps)
    info: dict = {"stages": stages, **{k: v for k, v in first.info.items() if k == "reason"}}
    optimal = plan is not None and len(plan.moves) <= lb
    return PlanResult("best", plan, lb, optimal, deadline.elapsed(), first.expanded, info)

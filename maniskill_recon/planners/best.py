"""``best``: the strongest planner, a portfolio that proves optimality whenever it can.

1. ``greedy`` (enforced hill-climbing) gives a first plan in milliseconds.
2. If it meets LB it is optimal. Otherwise partial-expansion A* looks for a shorter plan within part
   of the budget; exhausting the search proves the current plan optimal.
3. Whatever budget is left goes to anytime beam searches of growing width.
The returned ``lower_bound`` is the best bound proven on the way (A*'s largest exhausted f).
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.model.task import Task
from maniskill_recon.planners.astar import astar
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.beam import beam_search
from maniskill_recon.planners.greedy import greedy
from maniskill_recon.planners.problem import SearchProblem

DEFAULT_TIME_LIMIT_S = 10.0
GREEDY_SHARE = 0.2
ASTAR_SHARE = 0.4


@register("best")
def best(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """Portfolio of greedy, exact A* and anytime beam search (default budget 10 s)."""
    deadline = Deadline(DEFAULT_TIME_LIMIT_S if time_limit is None else time_limit)
    first = greedy(task, time_limit=GREEDY_SHARE * (deadline.remaining() or 0.0), seed=seed)
    plan, lb, expanded = first.plan, first.lower_bound, first.expanded
    stages = [("greedy", first.num_moves)]
    if plan is not None and len(plan.moves) == lb:
        return PlanResult("best", plan, lb, True, deadline.elapsed(), expanded, {"stages": stages})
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
        return PlanResult(
            "best", exact.plan, len(exact.plan.moves), True, deadline.elapsed(), expanded, {"stages": stages}
        )
    if plan is not None and exact.info.get("exhausted"):
        return PlanResult(
            "best", plan, len(plan.moves), True, deadline.elapsed(), expanded, {"stages": stages}
        )
    problem = SearchProblem(task)
    for width in (4, 16, 64, 256, 1024, 4096):
        if deadline.expired():
            break
        steps, n = beam_search(problem, width, deadline, np.random.default_rng([seed, width]))
        expanded += n
        stages.append((f"beam{width}", None if steps is None else len(steps)))
        if steps is not None and (plan is None or len(steps) < len(plan.moves)):
            plan = problem.to_plan(steps)
        if plan is not None and len(plan.moves) <= lb:
            break
    optimal = plan is not None and len(plan.moves) <= lb
    return PlanResult("best", plan, lb, optimal, deadline.elapsed(), expanded, {"stages": stages})

"""Exact partial-expansion A* over canonical states with the admissible, consistent heuristic LB.

LB (unsatisfied target entries) is admissible because one move changes one module, which can newly
satisfy at most one entry; it is consistent because LB drops by at most 1 per unit-cost move. So
the first goal taken from the queue is optimal, and if every open node reaches an upper bound U,
no plan shorter than U exists.

Partial expansion: a move of LB class ``d`` gives a child with ``f(child) = f(node) + 1 + d``. A node
is first expanded for its class ``-1`` children only and re-queued with ``f + 1`` for class ``0``, then
with ``f + 2`` for class ``+1``. This keeps the exact A* order while most nodes never generate their
many non-improving children. Ties on f go to deeper nodes, so LB-tight plans cost about LB expansions.
"""

from __future__ import annotations

import heapq
import itertools

from maniskill_recon.model.task import Task
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.problem import SearchProblem, State, Step


def astar(
    task: Task,
    time_limit: float | None = None,
    seed: int = 0,
    upper_bound: int | None = None,
    max_expansions: int | None = None,
    name: str = "astar",
) -> PlanResult:
    """Optimal plan, or the best proven lower bound when limits stop the search.

    With ``upper_bound`` U the search only looks for plans shorter than U; if it exhausts, U is
    proven optimal (``info["exhausted"]``) and a caller's plan of length U is optimal.
    """
    deadline = Deadline(time_limit)
    problem = SearchProblem(task)
    start = problem.initial
    tie = itertools.count()
    # entries: (f, -g, node id, phase, state); node id -> (parent id, step) for the path
    queue: list[tuple[int, int, int, int, State]] = [(start.unsatisfied, 0, next(tie), 0, start)]
    parents: dict[int, tuple[int, Step]] = {}
    best_g: dict[tuple, int] = {start.key: 0}
    expanded = 0
    proven = start.unsatisfied
    while queue:
        f, neg_g, node_id, phase, s = heapq.heappop(queue)
        g = -neg_g
        if upper_bound is not None and f >= upper_bound:
            # every open node has f >= U: no plan shorter than U exists
            return PlanResult(
                name, None, upper_bound, False, deadline.elapsed(), expanded, {"exhausted": True}
            )
        if best_g[s.key] < g:
            continue  # stale: a shorter path to this state was found later
        proven = max(proven, f)
        if phase == 0 and problem.is_goal(s):
            steps = _path(parents, node_id)
            return PlanResult(name, problem.to_plan(steps), len(steps), True, deadline.elapsed(), expanded)
        if deadline.expired() or (max_expansions is not None and expanded >= max_expansions):
            return PlanResult(name, None, proven, False, deadline.elapsed(), expanded, {"stopped": True})
        expanded += 1
        delta = phase - 1
        for step in problem.steps(problem.expand(s), delta):
            child = problem.apply(s, step)
            if best_g.get(child.key, 1 << 30) <= g + 1:
                continue
            best_g[child.key] = g + 1
            cid = next(tie)
            parents[cid] = (node_id, step)
            heapq.heappush(queue, (f, -(g + 1), cid, 0, child))  # f(child) = f(node) + 1 + delta
        if phase < 2:
            heapq.heappush(queue, (f + 1, neg_g, node_id, phase + 1, s))
    return PlanResult(name, None, proven, False, deadline.elapsed(), expanded, {"exhausted": True})


def _path(parents: dict[int, tuple[int, Step]], node_id: int) -> list[Step]:
    steps: list[Step] = []
    while node_id in parents:
        node_id, step = parents[node_id]
        steps.append(step)
    steps.reverse()
    return steps


@register("astar")
def astar_planner(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """``astar``: exact; proves optimality when it finishes within the time limit."""
    return astar(task, time_limit=time_limit, seed=seed)

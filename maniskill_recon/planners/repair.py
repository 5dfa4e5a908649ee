"""Plan repair: replace the tail of a plan by an exact A* plan from an intermediate state.

Search planners are near-optimal in the bulk of a plan and lose moves in the end game, where the last
few misplaced modules are cut cells or sit in each other's target cells. There LB is small, so exact
A* from that state is cheap; if it finds a shorter tail than the plan's, the tail is spliced in.
"""

from __future__ import annotations

from maniskill_recon.model.task import Task
from maniskill_recon.planners.astar import astar
from maniskill_recon.planners.base import Deadline
from maniskill_recon.planners.problem import SearchProblem, Step

#: A* is tried from states whose LB is at most this (the end game)
MAX_TAIL_LB = 12
TAIL_EXPANSIONS = 20000


def repair(problem: SearchProblem, steps: list[Step], deadline: Deadline) -> list[Step]:
    """Shorten ``steps`` by exact tails, starting from the latest state with slack; returns the new plan."""
    states = [problem.initial]
    for st in steps:
        states.append(problem.apply(states[-1], st))
    best = list(steps)
    k = len(steps)
    while k > 0 and not deadline.expired():
        k -= 1
        s = states[k]
        slack = (len(best) - k) - s.unsatisfied
        if s.unsatisfied > MAX_TAIL_LB:
            break
        if slack <= 0:
            continue
        sub = Task(problem.task.name, problem.configuration(s), problem.task.target)
        res = astar(
            sub, time_limit=deadline.remaining(), upper_bound=len(best) - k, max_expansions=TAIL_EXPANSIONS
        )
        if res.plan is None:
            continue
        tail = steps_of(SearchProblem(sub), res.plan)
        best = best[:k] + tail
        states = states[: k + 1]
        for st in tail:
            states.append(problem.apply(states[-1], st))
    return best


def steps_of(problem: SearchProblem, plan) -> list[Step]:
    """Search steps replaying a file-level plan (the sub-task shares module positions with the task)."""
    s = problem.initial
    out = []
    for move in plan.moves:
        config = problem.configuration(s).apply(move)
        i = config.ids.index(move.module)
        step = (i, config.cells[i], config.orientations[i], 0)
        nxt = problem.make_state(config.cells, config.orientations)
        out.append((i, step[1], step[2], nxt.unsatisfied - s.unsatisfied))
        s = nxt
    return out

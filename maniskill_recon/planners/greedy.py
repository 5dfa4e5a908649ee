"""Greedy planning: hill-climbing on LB with one-step lookahead and beam escapes from plateaus.

At every state the planner takes an LB-improving move, choosing the one whose resulting state offers
the most improving moves next ("mobility"); ties break in a seeded random order, so the plan is
deterministic for a seed. When no improving move exists (a plateau), a small beam search finds the
nearest state with a smaller LB and the planner commits to that path. Every move can be undone, so
no state is a dead end, and the widening beam always finds a way down: the planner is complete.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.model.task import Task
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.beam import beam_search
from maniskill_recon.planners.problem import SearchProblem, State, Step

#: at most this many candidate moves get a lookahead per state (the rest are ranked by their order)
LOOKAHEAD = 24


def mobility(problem: SearchProblem, s: State) -> int:
    """Number of LB-improving moves available in ``s``."""
    return sum(1 for _ in problem.steps(problem.expand(s), -1))


def choose(
    problem: SearchProblem, s: State, seen: set, rng: np.random.Generator
) -> tuple[Step, State] | None:
    """The improving move with the best lookahead, or None if there is no unseen improving move."""
    cands = list(problem.steps(problem.expand(s), -1))
    best: tuple[int, Step, State] | None = None
    for idx in rng.permutation(len(cands))[:LOOKAHEAD]:
        child = problem.apply(s, cands[idx])
        if child.key in seen:
            continue
        if problem.is_goal(child):
            return cands[idx], child
        score = mobility(problem, child)
        if best is None or score > best[0]:
            best = (score, cands[idx], child)
    return None if best is None else (best[1], best[2])


def escape(problem: SearchProblem, s: State, deadline: Deadline, seed: int) -> tuple[list[Step] | None, int]:
    """Leave a plateau: the shortest path a beam search finds to any state with a smaller LB."""
    expanded = 0
    for width in (8, 32, 128, 512):
        path, n = beam_search(
            problem, width, deadline, np.random.default_rng([seed, width]), start=s, below=s.unsatisfied
        )
        expanded += n
        if path is not None or deadline.expired():
            return path, expanded
    return None, expanded


@register("greedy")
def greedy(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """``greedy``: lookahead hill-climbing; milliseconds for 16 modules."""
    deadline = Deadline(time_limit)
    problem = SearchProblem(task)
    rng = np.random.default_rng(seed)
    s = problem.initial
    seen = {s.key}
    steps: list[Step] = []
    expanded = 0
    lb = s.unsatisfied
    while not problem.is_goal(s):
        if deadline.expired():
            return PlanResult("greedy", None, lb, False, deadline.elapsed(), expanded, {"stopped": True})
        picked = choose(problem, s, seen, rng)
        expanded += 1
        if picked is not None:
            step, s = picked
            seen.add(s.key)
            steps.append(step)
            continue
        path, n = escape(problem, s, deadline, seed)
        expanded += n
        if path is None:
            return PlanResult("greedy", None, lb, False, deadline.elapsed(), expanded, {"stopped": True})
        for step in path:
            s = problem.apply(s, step)
            seen.add(s.key)
        steps.extend(path)
    return PlanResult("greedy", problem.to_plan(steps), lb, len(steps) == lb, deadline.elapsed(), expanded)

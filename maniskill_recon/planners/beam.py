"""Beam search over canonical states, and its anytime driver (widths growing until the time limit).

Each level keeps the ``width`` best new children, ranked by LB after the move, then by a secondary
score (leave non-target cells before target cells), then by a seeded random tie-break. Children are
drawn class by class (LB -1, then 0, then +1), so a level that fills up with improving moves never
generates the many non-improving ones. Duplicate states (canonical key) are dropped across levels.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.model.task import Task
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.problem import Expansion, SearchProblem, State, Step

# A path is a linked list (step, parent) so that a beam of width W costs O(W) per level.
Path = tuple[Step, "Path"] | None


def unroll(path: Path) -> list[Step]:
    steps: list[Step] = []
    while path is not None:
        step, path = path
        steps.append(step)
    steps.reverse()
    return steps


def beam_search(
    problem: SearchProblem,
    width: int,
    deadline: Deadline,
    rng: np.random.Generator,
    max_depth: int | None = None,
    start: State | None = None,
    below: int = 1,
) -> tuple[list[Step] | None, int]:
    """One beam search of ``width`` from ``start`` (default: the task's initial state).

    It stops at the first state with LB < ``below`` (default 1: the target itself).
    """
    start = start or problem.initial
    if start.unsatisfied < below:
        return [], 0
    max_depth = max_depth if max_depth is not None else 4 * problem.n + 16
    level: list[tuple[State, Path]] = [(start, None)]
    seen = {start.key}
    expanded = 0
    for _ in range(max_depth):
        if deadline.expired():
            return None, expanded
        expansions: list[Expansion] = []
        for s, _path in level:
            expansions.append(problem.expand(s))
            expanded += 1
        nxt: list[tuple[State, Path]] = []
        for delta in (-1, 0, 1):
            cands = []
            for idx, x in enumerate(expansions):
                cells = x.state.cells
                for step in problem.steps(x, delta):
                    cands.append(
                        (step[1] in problem.entry_at and cells[step[0]] != step[1], rng.random(), idx, step)
                    )
            cands.sort(key=lambda c: c[:2])
            for _sec, _r, idx, step in cands:
                s, path = level[idx]
                child = problem.apply(s, step)
                if child.key in seen:
                    continue
                seen.add(child.key)
                if child.unsatisfied < below:
                    return unroll((step, path)), expanded
                nxt.append((child, (step, path)))
                if len(nxt) >= width:
                    break
            if len(nxt) >= width:
                break
        if not nxt:
            return None, expanded
        level = nxt
    return None, expanded


def anytime_beam(
    task: Task,
    time_limit: float | None = None,
    seed: int = 0,
    widths: tuple[int, ...] = (1, 4, 16, 64, 256, 1024),
    name: str = "beam",
) -> PlanResult:
    """Beam searches of growing width; keeps the shortest plan; stops early at LB (proven optimal)."""
    deadline = Deadline(time_limit)
    problem = SearchProblem(task)
    lb = problem.initial.unsatisfied
    best: list[Step] | None = None
    expanded = 0
    runs = []
    for w in widths:
        steps, n = beam_search(problem, w, deadline, np.random.default_rng([seed, w]))
        expanded += n
        runs.append((w, None if steps is None else len(steps)))
        if steps is not None and (best is None or len(steps) < len(best)):
            best = steps
        if (best is not None and len(best) == lb) or deadline.expired():
            break
    plan = None if best is None else problem.to_plan(best)
    optimal = best is not None and len(best) == lb
    return PlanResult(name, plan, lb, optimal, deadline.elapsed(), expanded, {"runs": runs})


@register("beam")
def beam_planner(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """``beam``: anytime beam search, near-optimal and scalable to 100+ modules."""
    return anytime_beam(task, time_limit=time_limit, seed=seed)

import time
from collections import deque

import numpy as np
import pytest

from maniskill_recon.assets import bundled_task, default_task
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.generators import random_task, scramble
from maniskill_recon.model.lattice import neighbours
from maniskill_recon.model.task import Task
from maniskill_recon.planners import PLANNERS, plan
from maniskill_recon.planners.astar import astar

ALL = ["greedy", "astar", "beam", "best"]


def brute_force_optimum(task: Task, limit: int = 8) -> int:
    """Breadth-first search on the reference model (targets with null orientations: orientation-free)."""
    assert all(e.orientation is None for e in task.target.entries[1:])
    start = task.initial
    seen = {start.cells}
    frontier = deque([(start, 0)])
    while frontier:
        config, d = frontier.popleft()
        if task.target.is_reached(config):
            return d
        assert d < limit
        occ = config.occupant()
        for i in range(1, len(config)):
            for j in range(len(config)):
                if j == i:
                    continue
                for c in neighbours(config.cells[j]):
                    if occ.get(c, i) != i:
                        continue
                    from maniskill_recon.model.generators import move_to

                    move = move_to(config, i, c, config.orientations[i])
                    if config.illegal_reason(move) is not None:
                        continue
                    nxt = config.apply_unchecked(move)
                    if nxt.cells not in seen:
                        seen.add(nxt.cells)
                        frontier.append((nxt, d + 1))
    raise AssertionError("unreachable")


@pytest.mark.parametrize("seed", range(12))
def test_astar_is_optimal_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 4
    task = random_task(n, rng, types=["core"] + ["a", "b", "a", "b"][: n - 1], null_orientation_p=1.0)
    result = astar(task)
    assert result.optimal and check_plan(task, result.plan).ok
    assert len(result.plan.moves) == brute_force_optimum(task)


@pytest.mark.parametrize("planner", ALL)
@pytest.mark.parametrize("seed", range(4))
def test_every_planner_returns_a_checked_plan(planner, seed):
    rng = np.random.default_rng(100 + seed)
    task = random_task(8 + 4 * seed, rng, null_orientation_p=0.3)
    result = plan(task, planner, time_limit=20, seed=seed)
    assert result.solved
    verdict = check_plan(task, result.plan)
    assert verdict.ok, verdict.message
    assert len(result.plan.moves) >= task.lower_bound()
    assert result.lower_bound >= task.lower_bound()
    if result.optimal:
        assert len(result.plan.moves) == result.lower_bound


def test_best_proves_the_default_spacecraft_optimal():
    task = default_task()
    result = plan(task, "best", time_limit=30)
    assert result.optimal and len(result.plan.moves) == 15 == task.lower_bound()


def test_exact_planner_proves_an_extra_move_is_needed():
    task = bundled_task("line6")  # a swap-like layout: LB 5, optimum 7
    result = astar(task)
    assert task.lower_bound() == 5 and result.optimal and len(result.plan.moves) == 7


def test_upper_bound_exhaustion_proves_optimality():
    task = bundled_task("line6")
    assert astar(task, upper_bound=7).info["exhausted"]
    assert astar(task, upper_bound=8).plan is not None


def test_planners_are_deterministic_for_a_seed():
    task = scramble(default_task(), default_task().initial.types, 12, np.random.default_rng(7))
    for name in ALL:
        a = plan(task, name, seed=3, time_limit=30).plan.moves
        b = plan(task, name, seed=3, time_limit=30).plan.moves
        assert a == b, name


def test_time_limit_is_respected():
    rng = np.random.default_rng(11)
    task = random_task(64, rng)
    t0 = time.perf_counter()
    result = astar(task, time_limit=0.2, max_expansions=None)
    assert time.perf_counter() - t0 < 2.0
    assert result.solved or result.info.get("stopped")


def test_unknown_planner_names_the_known_ones():
    with pytest.raises(KeyError, match="unknown planner 'nope'.*best"):
        plan(default_task(), "nope")
    assert {"greedy", "astar", "beam", "best"} <= set(PLANNERS)


def test_goal_task_needs_no_moves():
    task = default_task()
    from maniskill_recon.model.generators import target_of

    goal = Task("done", task.initial, target_of(task.initial))
    for name in ALL:
        result = plan(goal, name)
        assert result.plan.moves == [] and result.optimal

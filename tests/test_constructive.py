"""The constructive planner: reference-checked plans on random tasks of many sizes, dead-end repairs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.files import task_from_dict, task_to_dict
from maniskill_recon.model.generators import random_task, target_of
from maniskill_recon.model.large_tasks import scramble_large
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Task
from maniskill_recon.planners import plan
from maniskill_recon.planners.base import Deadline
from maniskill_recon.planners.constructive import FALLBACK_MAX_MODULES, build

TYPE_SETS = {
    "five": None,  # the default five types
    "two": ["a", "b"],
    "one": ["a"],
    "many": [f"t{k}" for k in range(40)],
}


def make_task(kind: str, types: str, n: int, seed: int, null_p: float) -> Task:
    rng = np.random.default_rng(seed)
    names = TYPE_SETS[types]
    mtypes = (
        None if names is None else ["core"] + [names[int(k)] for k in rng.integers(len(names), size=n - 1)]
    )
    task = random_task(n, rng, types=mtypes, null_orientation_p=null_p)
    if kind == "scramble":
        task = scramble_large(task.target, task.initial.types, max(1, n // 3), rng)
    return task


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from(["reshape", "scramble"]),
    types=st.sampled_from(sorted(TYPE_SETS)),
    n=st.integers(2, 160),
    seed=st.integers(0, 2**32 - 1),
    null_p=st.sampled_from([0.0, 0.3, 1.0]),
)
def test_plans_pass_the_reference_checker(kind, types, n, seed, null_p):
    task = make_task(kind, types, n, seed, null_p)
    result = plan(task, "constructive", time_limit=60, seed=seed % 7)
    assert result.solved
    verdict = check_plan(task, result.plan)
    assert verdict.ok, verdict.message
    assert len(result.plan.moves) >= task.lower_bound()
    assert result.optimal == (len(result.plan.moves) == task.lower_bound())


def test_a_dead_end_above_the_fallback_size_starts_again_with_the_next_seed():
    """A 160-module reshape whose build with seed 6 ends in a dead end the repair cannot resolve
    (found by the property test above; too large for the greedy fallback)."""
    task = make_task("reshape", "many", 160, 160, 0.0)
    b = build(task, Deadline(60), 6)
    assert b.unsatisfied > 0 and b.n > FALLBACK_MAX_MODULES  # the positive control: a dead end
    result = plan(task, "constructive", time_limit=60, seed=6)
    assert result.solved and result.info["restarts"] >= 1
    assert check_plan(task, result.plan).ok
    first = plan(task, "constructive", time_limit=60, seed=5)  # a build that succeeds: no restart
    assert first.solved and first.info["restarts"] == 0
    assert first.plan.moves == build(task, Deadline(60), 5).moves


@pytest.mark.parametrize("n", [400, 1200])
def test_large_reshapes_are_near_the_lower_bound(n):
    task = make_task("reshape", "five", n, 11, 0.3)
    b = build(task, Deadline(60), seed=0)
    assert b.unsatisfied == 0
    assert check_plan(task, b.plan()).ok
    assert len(b.moves) <= 1.02 * task.lower_bound()
    assert b.conn.searches < 2 * n  # the cached O(1) tests settle most connectivity questions


def test_deterministic_for_a_seed():
    task = make_task("reshape", "five", 300, 5, 0.3)
    a = plan(task, "constructive", seed=3).plan.moves
    assert plan(task, "constructive", seed=3).plan.moves == a


def _line_task(orientations: tuple[int, ...], target_orientations: tuple[int, ...]) -> Task:
    cells = ((0, 0, 0), (1, 0, 0), (2, 0, 0))
    initial = Configuration((0, 1, 2), ("core", "a", "a"), cells, orientations)
    goal = Configuration((0, 1, 2), ("core", "a", "a"), cells, target_orientations)
    return Task("line", initial, target_of(goal))


def test_repair_turns_a_cut_module_by_clearing_what_hangs_on_it():
    """The middle of a line must turn in place but holds the end: park the end, turn, put it back."""
    task = _line_task((0, 5, 0), (0, 0, 0))
    b = build(task, Deadline(10))
    assert b.unsatisfied == 0 and b.repairs == 1
    assert len(b.moves) == 3 and check_plan(task, b.plan()).ok


def test_repair_breaks_a_cycle_of_blockers():
    """Two modules in each other's target cells: one is parked (3 moves for LB 2)."""
    cells = ((0, 0, 0), (1, 0, 0), (0, 1, 0))
    initial = Configuration((0, 1, 2), ("core", "a", "b"), cells, (0, 0, 0))
    goal = Configuration((0, 1, 2), ("core", "b", "a"), cells, (0, 0, 0))
    task = Task("swap", initial, target_of(goal))
    b = build(task, Deadline(10))
    assert b.unsatisfied == 0 and b.repairs == 1
    assert len(b.moves) == 3 and check_plan(task, b.plan()).ok


def test_best_uses_constructive_for_large_tasks():
    task = make_task("reshape", "five", 200, 2, 0.3)
    result = plan(task, "best", time_limit=5)
    assert result.info["stages"][0][0] == "constructive"
    assert check_plan(task, result.plan).ok and result.lower_bound == task.lower_bound()


def test_large_scramble_is_a_valid_task_file_and_deterministic():
    a = make_task("scramble", "five", 500, 4, 0.3)
    b = make_task("scramble", "five", 500, 4, 0.3)
    assert a == b
    assert task_from_dict(task_to_dict(a)) == a  # connected, anchor in place, types match
    assert 0 < a.lower_bound() <= 500 // 3

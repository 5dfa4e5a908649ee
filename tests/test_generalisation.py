"""Goal-conditioned training on random targets: the task hash, the exclusion of held-out targets, the
suites' disjointness, the depth curriculum and the multi-size training streams."""

from __future__ import annotations

import numpy as np
import pytest

from maniskill_recon.bench.learning_suites import heldout_suites, suite_target_hashes, validation_suite
from maniskill_recon.envs.task_sources import RandomTargetSource, target_hash, task_hash
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Target, TargetEntry, Task
from maniskill_recon.policies.curriculum import TrainingDistribution, depth_at, parse_sizes
from maniskill_recon.policies.run_args import RunArgs


def _renamed(task: Task, names: dict[str, str]) -> Task:
    """The same task with every type renamed and the non-anchor module ids reversed."""
    c = task.initial
    n = len(c)
    order = [0, *range(n - 1, 0, -1)]  # position p of the new config holds old module order[p]
    init = Configuration(
        tuple(range(n)),
        tuple(names[c.types[i]] for i in order),
        tuple(c.cells[i] for i in order),
        tuple(c.orientations[i] for i in order),
    )
    entries = tuple(TargetEntry(names[e.type], e.cell, e.orientation) for e in reversed(task.target.entries))
    return Task("renamed", init, Target(entries))


def test_the_hash_ignores_type_names_and_ids_but_not_the_task() -> None:
    task = RandomTargetSource(8, 2, 4, seed=1).sample(np.random.default_rng(1))
    names = {t: f"x{k}" for k, t in enumerate(sorted(set(task.initial.types)))}
    same = _renamed(task, names)
    assert same.initial.types != task.initial.types
    assert task_hash(same) == task_hash(task) and target_hash(same.target) == target_hash(task.target)
    # a different equality pattern is a different task: give two modules of one type two names
    typ = next(t for t in set(task.initial.types) if task.initial.types.count(t) > 1)
    first = task.initial.types.index(typ)
    types = list(task.initial.types)
    types[first] = "fresh"
    other = Task(
        "split",
        Configuration(task.initial.ids, tuple(types), task.initial.cells, task.initial.orientations),
        task.target,
    )
    assert task_hash(other) != task_hash(task)
    moved = Task(
        "moved",
        task.initial,
        Target(task.target.entries[:-1] + (TargetEntry(task.target.entries[-1].type, (9, 9, 9), None),)),
    )
    assert target_hash(moved.target) != target_hash(task.target)


def test_heldout_and_validation_suites_share_no_target() -> None:
    held = heldout_suites(per_depth=2, unseen=4)
    val = validation_suite(per_depth=2)
    held_hashes = {
        target_hash(t.target)
        for name, ts in held.items()
        for t in ts
        if not name.startswith(("scramble16", "station16"))
    }
    assert len(held_hashes) == sum(
        len(ts) for n, ts in held.items() if not n.startswith(("scramble16", "station16"))
    )
    assert not held_hashes & {target_hash(t.target) for t in val}
    assert {t.num_modules for t in held["random32-d8"]} == {32}
    assert all(t.lower_bound() > 0 for ts in held.values() for t in ts)


def test_training_never_draws_a_heldout_target() -> None:
    excluded = suite_target_hashes()
    # positive control: a source seeded like a held-out suite draws exactly that target ...
    suite_task = heldout_suites(per_depth=2, unseen=4)["unseen16-d2"][0]
    assert target_hash(suite_task.target) in excluded
    probe = RandomTargetSource(16, 2, 2, seed=0)
    first = probe.sample(np.random.default_rng(11))
    # ... and with that target excluded, the same seed must draw another one
    again = RandomTargetSource(16, 2, 2, seed=0, exclude={target_hash(first.target)})
    assert target_hash(again.sample(np.random.default_rng(11)).target) != target_hash(first.target)
    # the training streams of the bench's goal-conditioned runs, by hash
    args = RunArgs(targets="random", sizes="8,16,24", bank_size=64, scramble_max=16)
    dist = TrainingDistribution(args, 4, seed=1)
    assert [s.env.n for s in dist.streams] == [8, 16, 24]
    drawn = [t for s in dist.streams for t in s.env.source.tasks]  # type: ignore[attr-defined]
    assert len({task_hash(t) for t in drawn}) == len(drawn)  # fresh targets, no repeats
    assert not {target_hash(t.target) for t in drawn} & excluded
    assert len({len(set(t.initial.types)) for t in drawn}) >= 1
    names = {n for t in drawn for n in t.initial.types}
    assert len(names) > 100  # fresh type names for every task


def test_depth_curriculum_and_refresh() -> None:
    args = RunArgs(
        targets="random",
        sizes="8",
        scramble_min=1,
        scramble_max=9,
        curriculum=0.5,
        bank_size=8,
        refresh_interval=2,
    )
    assert [depth_at(args, p) for p in (0.0, 0.25, 0.5, 1.0)] == [1, 5, 9, 9]
    assert depth_at(RunArgs(scramble_min=1, scramble_max=9), 0.0) == 9  # no curriculum
    dist = TrainingDistribution(args, 2, seed=3)
    first = dist.streams[0]
    assert first.depth == 1
    assert max(t.lower_bound() for t in first.env.source.tasks) <= 1  # type: ignore[attr-defined]
    assert dist.next(0.0) is first and dist.next(0.0) is first  # not due before refresh_interval updates
    third = dist.next(0.5)
    assert third is not first and third.depth == 9 and third.updates == 3
    with pytest.raises(ReconError, match="--sizes must be"):
        parse_sizes("8,x")
    with pytest.raises(ReconError, match="--targets must be"):
        TrainingDistribution(RunArgs(targets="elsewhere"), 2, seed=0)

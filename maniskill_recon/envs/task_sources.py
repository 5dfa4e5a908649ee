"""Where environment episodes come from: one task, a list of tasks, a file, or a scramble generator.

A task source hands out tasks with a fixed number of modules (a batched env needs one size). The
single env calls :meth:`TaskSource.sample`; the batched env also uses :meth:`TaskSource.bank` (a fixed
list it encodes once) or, for :class:`ScrambleSource`, runs the scrambles itself on its device.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import load_task
from maniskill_recon.model.generators import random_legal_move, scramble
from maniskill_recon.model.task import Task


class TaskSource:
    """Base class: a stream of tasks with ``num_modules`` modules each."""

    num_modules: int

    def sample(self, rng: np.random.Generator) -> Task:
        raise NotImplementedError

    def bank(self) -> list[Task] | None:
        """A fixed list of tasks to draw from uniformly, or None for a generator."""
        return None


class TaskList(TaskSource):
    """Draw uniformly from a fixed list of tasks (all with the same module count)."""

    def __init__(self, tasks: Sequence[Task]) -> None:
        if not tasks:
            raise ReconError("a task list needs at least one task")
        sizes = {t.num_modules for t in tasks}
        if len(sizes) != 1:
            raise ReconError(
                f"all tasks of a source must have the same number of modules (got {sorted(sizes)})"
            )
        self.tasks = list(tasks)
        self.num_modules = sizes.pop()

    def sample(self, rng: np.random.Generator) -> Task:
        return self.tasks[int(rng.integers(len(self.tasks)))]

    def bank(self) -> list[Task]:
        return self.tasks


class ScrambleSource(TaskSource):
    """The paper's generator: the target of ``base`` scrambled by ``depth`` random legal moves.

    ``depth`` is drawn uniformly from ``[min_depth, max_depth]`` for every episode; a walk that ends on
    the target takes further moves, so an episode never starts solved unless its depth is 0.
    """

    def __init__(self, base: Task, min_depth: int = 1, max_depth: int = 8) -> None:
        if not 0 <= min_depth <= max_depth:
            raise ReconError(
                f"scramble depths need 0 <= min_depth <= max_depth (got {min_depth}, {max_depth})"
            )
        self.base = base
        self.min_depth = min_depth
        self.max_depth = max_depth
        self.num_modules = base.num_modules

    def sample(self, rng: np.random.Generator) -> Task:
        depth = int(rng.integers(self.min_depth, self.max_depth + 1))
        task = scramble(
            self.base, self.base.initial.types, depth, rng, name=f"{self.base.name}-scramble{depth}"
        )
        config = task.initial
        while depth > 0 and task.target.is_reached(config):  # a walk can end on the target: keep walking
            config = config.apply_unchecked(random_legal_move(config, rng))
        return Task(task.name, config, task.target)


def as_task_source(spec: TaskSource | Task | Sequence[Task] | str | os.PathLike[str]) -> TaskSource:
    """Accept a source, a task, a list of tasks, a task file, or a folder of ``*.task.json`` files."""
    if isinstance(spec, TaskSource):
        return spec
    if isinstance(spec, Task):
        return TaskList([spec])
    if isinstance(spec, (str, os.PathLike)):
        path = Path(spec)
        if path.is_dir():
            files = sorted(path.glob("*.task.json"))
            if not files:
                raise ReconError(f"{path}: no *.task.json files")
            return TaskList([load_task(f) for f in files])
        return TaskList([load_task(path)])
    return TaskList(list(spec))

"""Where environment episodes come from: one task, a list of tasks, a file, or a scramble generator.

A task source hands out tasks with a fixed number of modules (a batched env needs one size). The
single env calls :meth:`TaskSource.sample`; the batched env also uses :meth:`TaskSource.bank` (a fixed
list it encodes once) or, for :class:`ScrambleSource`, runs the scrambles itself on its device.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import load_task
from maniskill_recon.model.generators import (
    random_configuration,
    random_legal_move,
    random_task,
    scramble,
    target_of,
)
from maniskill_recon.model.task import Target, Task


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


# -- goal-conditioned training on random targets ---------------------------------------------------
def random_type_names(count: int, rng: np.random.Generator) -> list[str]:
    """``count`` distinct fresh type names (``t`` + 8 hex digits): the network compares types only by
    equality, so training on names it can never see again is what makes it name-agnostic."""
    names: list[str] = []
    while len(names) < count:
        name = f"t{int(rng.integers(1 << 32)):08x}"
        if name not in names:
            names.append(name)
    return names


def _canonical(entries: list[tuple[tuple[int, ...], str, int | None]], names: dict[str, int]) -> list:
    """Entries sorted by cell, types replaced by their order of first appearance in ``names``."""
    out = []
    for cell, typ, orient in sorted(entries, key=lambda e: e[0]):
        out.append([list(cell), names.setdefault(typ, len(names)), orient])
    return out


def target_hash(target: Target) -> str:
    """A hash of ``target`` that ignores what a relational policy cannot see: type names (only their
    equality pattern counts) and the order of the entries."""
    entries = [(tuple(e.cell), e.type, e.orientation) for e in target.entries]
    return hashlib.sha256(json.dumps(_canonical(entries, {})).encode()).hexdigest()


def task_hash(task: Task) -> str:
    """A hash of ``task`` (start and target) invariant to type renaming and module ids."""
    names: dict[str, int] = {}
    init = task.initial
    start = _canonical(list(zip(init.cells, init.types, init.orientations, strict=True)), names)
    goal = _canonical([(tuple(e.cell), e.type, e.orientation) for e in task.target.entries], names)
    return hashlib.sha256(json.dumps([start, goal]).encode()).hexdigest()


class RandomTargetSource(TaskSource):
    """Random ``num_modules``-module targets from the generator, each scrambled by a random depth.

    Every task gets a fresh random target shape (:func:`random_configuration`), fresh random type
    names (``num_types`` of them besides the anchor's) and a random realisation (modules of a type are
    permuted), then ``min_depth..max_depth`` random legal moves; with probability ``reshape_p`` it is
    a random reshape instead (random start and target, :func:`random_task`). Targets whose
    :func:`target_hash` is in ``exclude`` (the held-out suites') are drawn again, so training never
    sees them. :meth:`bank` draws ``bank_size`` new tasks on every call (a batched env built on this
    source encodes one bank; rebuild the env for new targets).
    """

    def __init__(
        self,
        num_modules: int,
        min_depth: int = 1,
        max_depth: int = 8,
        num_types: int = 4,
        null_orientation_p: float = 0.3,
        reshape_p: float = 0.0,
        bank_size: int = 256,
        seed: int = 0,
        exclude: Collection[str] = (),
    ) -> None:
        if num_modules < 2:
            raise ReconError(f"a random target needs at least 2 modules (got {num_modules})")
        if not 0 <= min_depth <= max_depth:
            raise ReconError(
                f"scramble depths need 0 <= min_depth <= max_depth (got {min_depth}, {max_depth})"
            )
        self.num_modules = num_modules
        self.min_depth, self.max_depth = min_depth, max_depth
        self.num_types, self.null_orientation_p, self.reshape_p = num_types, null_orientation_p, reshape_p
        self.bank_size = bank_size
        self.exclude = frozenset(exclude)
        self.rng = np.random.default_rng(seed)

    def _types(self, rng: np.random.Generator) -> list[str]:
        names = random_type_names(self.num_types + 1, rng)
        draws = rng.integers(self.num_types, size=self.num_modules - 1)
        return [names[0]] + [names[1 + int(k)] for k in draws]

    def sample(self, rng: np.random.Generator) -> Task:
        n = self.num_modules
        while True:
            types = self._types(rng)
            if rng.random() < self.reshape_p:
                task = random_task(n, rng, types, self.null_orientation_p, name=f"reshape{n}")
            else:
                goal = random_configuration(n, rng, types)
                free = [False] + [bool(x) for x in rng.random(n - 1) < self.null_orientation_p]
                depth = int(rng.integers(self.min_depth, self.max_depth + 1))
                task = scramble(target_of(goal, free), types, depth, rng, name=f"random{n}-d{depth}")
                config = task.initial
                while depth > 0 and task.target.is_reached(config):  # the walk came back: keep walking
                    config = config.apply_unchecked(random_legal_move(config, rng))
                task = Task(task.name, config, task.target)
            if target_hash(task.target) not in self.exclude:
                return task

    def bank(self) -> list[Task]:
        return [self.sample(self.rng) for _ in range(self.bank_size)]

"""Randomised episodes of the ManiSkill tasks: where structures come from and what one episode is.

A task spec (what ``gym.make(..., task=...)`` takes, JSON-serialisable so that ManiSkill's
``RecordEpisode`` can store it) names a source of structures, as the planning env's task sources
do (:mod:`maniskill_recon.envs.task_sources`), without the one-size rule of a batched env:

* ``None``: the bundled ``default16``; a bundled name (``"station16"``); a ``*.task.json`` file;
  a folder of them; a list of any of these;
* ``{"scramble": <spec of one task>, "min_depth": 1, "max_depth": 8}``: its target scrambled by
  random legal moves (:class:`~maniskill_recon.envs.task_sources.ScrambleSource`);
* ``{"random": n}``: random connected structures of ``n`` modules (:class:`RandomStructures`);
* a recon-task/1 mapping (``task_to_dict(task)``): that one task.

An episode is drawn from a seed alone (``np.random.default_rng(seed)``), so a recorded episode
seed rebuilds it: :class:`HandlingSampler` draws a structure, an *executable* move (a random legal
move the executable-planning oracle, :data:`~maniskill_recon.motion.oracle.ORACLE`, can carry out)
and one of its arm bases; :class:`WalkSampler` draws a structure and a walking step whose swing is
clear of the structure. Both memoise per structure what a reset would recompute.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from maniskill_recon.envs.task_sources import ScrambleSource, TaskSource
from maniskill_recon.kinematics import ik
from maniskill_recon.model import Configuration, Move, Task
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import load_task, task_from_dict
from maniskill_recon.model.generators import random_task
from maniskill_recon.model.orientation import orientation_from_faces
from maniskill_recon.motion import chain_collides
from maniskill_recon.motion.handling import HandlingSetup, L
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.swing_plan import Swing, plan_swing
from maniskill_recon.sim.task_setup import resolve_task

TaskSpec = None | str | os.PathLike[str] | Task | Sequence[Any] | Mapping[str, Any]


class AnyTasks(TaskSource):
    """Draw uniformly from a fixed list of tasks of any sizes (a simulated episode needs no fixed
    module count)."""

    def __init__(self, tasks: Sequence[Task]) -> None:
        if not tasks:
            raise ReconError("a task source needs at least one task")
        self.tasks = list(tasks)
        self.num_modules = max(t.num_modules for t in self.tasks)

    def sample(self, rng: np.random.Generator) -> Task:
        return self.tasks[int(rng.integers(len(self.tasks)))]

    def bank(self) -> list[Task]:
        return self.tasks


class RandomStructures(TaskSource):
    """Random connected structures of ``num_modules`` modules (the initial structure of
    :func:`~maniskill_recon.model.generators.random_task`)."""

    def __init__(self, num_modules: int) -> None:
        if num_modules < 2:
            raise ReconError(f"a random structure needs at least 2 modules (got {num_modules})")
        self.num_modules = num_modules

    def sample(self, rng: np.random.Generator) -> Task:
        return random_task(self.num_modules, rng, name=f"random{self.num_modules}")


def _tasks(spec: Any) -> list[Task]:
    if isinstance(spec, Task):
        return [spec]
    if isinstance(spec, Mapping) and "format" in spec:
        return [task_from_dict(spec)]
    if isinstance(spec, (str, os.PathLike)) and Path(spec).is_dir():
        files = sorted(Path(spec).glob("*.task.json"))
        if not files:
            raise ReconError(f"{spec}: no *.task.json files")
        return [load_task(f) for f in files]
    if spec is None or isinstance(spec, (str, os.PathLike)):
        return [resolve_task(spec)]
    if isinstance(spec, Sequence):
        return [t for item in spec for t in _tasks(item)]
    raise ReconError(f"not a task spec: {spec!r}")


def task_source(spec: TaskSpec) -> TaskSource:
    """The source of structures a task spec names (see the module docstring)."""
    if isinstance(spec, TaskSource):
        return spec
    if isinstance(spec, Mapping) and "format" not in spec:
        if "scramble" in spec:
            (base,) = _tasks(spec["scramble"])
            return ScrambleSource(base, int(spec.get("min_depth", 1)), int(spec.get("max_depth", 8)))
        if "random" in spec:
            return RandomStructures(int(spec["random"]))
        raise ReconError(f"a task spec mapping needs 'scramble' or 'random' (got {sorted(spec)})")
    return AnyTasks(_tasks(spec))


class _Memo(OrderedDict):
    """A small LRU memo (structures of a scramble source rarely repeat: keep the recent ones)."""

    def __init__(self, size: int = 512) -> None:
        super().__init__()
        self.size = size

    def get_or(self, key: Any, make: Any) -> Any:
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = self[key] = make()
        if len(self) > self.size:
            self.popitem(last=False)
        return value


#: How many draws of a structure an episode may take before a source counts as having no
#: executable episode at all.
MAX_STRUCTURE_DRAWS = 50


class HandlingSampler:
    """Draws ``(task, setup)``: a structure of the source, an executable move on it and one of up
    to ``max_bases`` arm bases from which the oracle can carry it out (the distinct bases among
    the oracle's first ``CANDIDATES_PER_BASE * max_bases`` carries, in its order of preference:
    enumerating every base of a move costs as much as refuting it).

    The base is drawn lazily: an index ``j`` uniform in ``range(max_bases)``; ``j = 0`` is the
    oracle's first carry (no search for other bases, which costs as much as finding the first);
    otherwise the bases are enumerated, and a ``j`` beyond them is redrawn uniformly among them.
    So each of the ``n`` bases found has probability ``1 / n``, and with ``max_bases <= 2`` the
    episode of a seed is the one an eager draw (``options[rng.integers(n)]``) gives.

    ``module``: only moves of this module id (a partial reset of parallel envs, which share the
    scene's carried module); ``task``: that structure rather than a draw from the source."""

    CANDIDATES_PER_BASE = 3

    def __init__(self, source: TaskSource, max_bases: int = 2) -> None:
        if max_bases < 1:
            raise ReconError(f"max_bases must be at least 1 (got {max_bases})")
        self.source = source
        self.max_bases = max_bases
        self._setups = _Memo(4096)
        self._first = _Memo(4096)
        self._moves = _Memo()

    def first(self, config: Configuration, move: Move) -> HandlingSetup | None:
        """The oracle's preferred carry of the move, or None where it is not executable (memoised)."""

        def make() -> HandlingSetup | None:
            try:
                return next(ORACLE.setups(config, move), None)
            except ValueError:
                return None

        return self._first.get_or((config, move), make)

    def setups(self, config: Configuration, move: Move) -> list[HandlingSetup]:
        """The move's carries from up to ``max_bases`` distinct bases (memoised)."""

        def make() -> list[HandlingSetup]:
            out: dict[tuple[int, int], HandlingSetup] = {}
            try:
                for s in islice(ORACLE.setups(config, move), self.CANDIDATES_PER_BASE * self.max_bases):
                    out.setdefault(s.base, s)
                    if len(out) >= self.max_bases:
                        break
            except ValueError:
                return []
            return list(out.values())

        return self._setups.get_or((config, move), make)

    def sample(
        self, rng: np.random.Generator, task: Task | None = None, module: int | None = None
    ) -> tuple[Task, HandlingSetup]:
        for _ in range(MAX_STRUCTURE_DRAWS):
            t = task if task is not None else self.source.sample(rng)
            config = t.initial
            moves = self._moves.get_or(config, config.legal_moves)
            if module is not None:
                moves = [m for m in moves if m.module == module]
            for k in rng.permutation(len(moves)).tolist():
                if is_no_op(config, moves[k]):
                    continue  # docked where it is, as it is: a "carry" without a carry
                first = self.first(config, moves[k])
                if first is None:
                    continue
                j = int(rng.integers(self.max_bases))
                if j == 0:
                    return t, first
                options = self.setups(config, moves[k])
                if j >= len(options):
                    j = int(rng.integers(len(options)))
                return t, options[j]
            if task is not None:
                break
        raise ReconError("no executable move on the structures of this task source")


def is_no_op(config: Configuration, move: Move) -> bool:
    """Whether ``move`` leaves its module in its cell with its orientation (legal, and in
    :meth:`~maniskill_recon.model.spacecraft.Configuration.legal_moves`, but nothing to carry)."""
    i = config.ids.index(move.module)
    return config.destination(move) == config.cells[i] and (
        orientation_from_faces(move.faces) == config.orientations[i]
    )


def dock_on(
    smap: SurfaceMap, cubes: np.ndarray, base: np.ndarray, node: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """foot_b docked on surface-map node ``node`` with foot_a at ``base``: the first roll and IK
    branch whose chain is clear of ``cubes``, as ``(q, foothold pose)``, or None."""
    for r in range(4):
        pose = smap.foothold(node, r)
        for q in ik(np.linalg.inv(base) @ pose):
            if not chain_collides(base, q, cubes):
                return q, pose
    return None


@dataclass(frozen=True)
class WalkStep:
    """One walking step: foot_a on ``base_pose``, foot_b docked at ``init_qpos``, ``foothold``
    the face frame it swings to, ``swing`` the clear swing of the walk planner."""

    base_pose: np.ndarray
    init_qpos: np.ndarray
    foothold: np.ndarray
    swing: Swing | None


class WalkSampler:
    """Draws ``(task, step)``: a structure of the source and a walking step between two faces
    next to the one foot_a stands on, whose direct swing touches nothing (:func:`plan_swing`)."""

    def __init__(self, source: TaskSource) -> None:
        self.source = source
        self._maps = _Memo(64)
        self._steps = _Memo(4096)

    def _step(self, config: Configuration, smap: SurfaceMap, a: int, b: int, c: int) -> WalkStep | None:
        def make() -> WalkStep | None:
            base = smap.foothold(a, 0)
            cubes = np.asarray(config.cells, dtype=float) * L
            start, end = dock_on(smap, cubes, base, b), dock_on(smap, cubes, base, c)
            if start is None or end is None:
                return None
            hits, q_end, swing = plan_swing(base, start[0], [(0, end[0])], cubes, land=True, rrt=False)
            return WalkStep(base, start[0], end[1], swing) if hits == 0 else None

        return self._steps.get_or((config, a, b, c), make)

    def sample(self, rng: np.random.Generator, task: Task | None = None) -> tuple[Task, WalkStep]:
        for _ in range(MAX_STRUCTURE_DRAWS):
            t = task if task is not None else self.source.sample(rng)
            config = t.initial
            smap = self._maps.get_or(config, lambda c=config: SurfaceMap.build(c))
            nodes = sorted(smap.graph)
            for a in rng.permutation(nodes).tolist():
                near = sorted(smap.graph[a])
                pairs = [(b, c) for b in near for c in near if b != c]
                for k in rng.permutation(len(pairs)).tolist():
                    step = self._step(config, smap, a, *pairs[k])
                    if step is not None:
                        return t, step
            if task is not None:
                break
        raise ReconError("no clear walking step on the structures of this task source")

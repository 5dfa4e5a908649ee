"""Random structures, random tasks, scrambles and the paper's expert data (reversed random walks).

All generators take a ``numpy.random.Generator`` and are deterministic for a given seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from maniskill_recon.model.lattice import ORIGIN, Cell, cut_cells, neighbours
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import IDENTITY, LOCAL_FACE, NEIGHBOUR_DIRECTION, NUM_ORIENTATIONS
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Target, TargetEntry, Task

DEFAULT_TYPES: tuple[str, ...] = ("structure", "power", "propulsion", "communication", "camera")


def random_cells(n: int, rng: np.random.Generator) -> list[Cell]:
    """A random face-connected set of ``n`` cells containing the origin (Eden growth from the origin).

    The returned order is the growth order, so every prefix is connected and the origin is first.
    """
    if n < 1:
        raise ValueError("a structure needs at least one module")
    cells = [ORIGIN]
    taken = {ORIGIN}
    frontier: list[Cell] = []
    in_frontier: set[Cell] = set()
    for nb in neighbours(ORIGIN):
        frontier.append(nb)
        in_frontier.add(nb)
    while len(cells) < n:
        c = frontier.pop(int(rng.integers(len(frontier))))
        in_frontier.discard(c)
        cells.append(c)
        taken.add(c)
        for nb in neighbours(c):
            if nb not in taken and nb not in in_frontier:
                frontier.append(nb)
                in_frontier.add(nb)
    return cells


def random_types(n: int, rng: np.random.Generator, types: Sequence[str] = DEFAULT_TYPES) -> list[str]:
    """``n`` module types: the anchor is ``"core"``, the others drawn from ``types``."""
    return ["core"] + [str(types[int(k)]) for k in rng.integers(len(types), size=n - 1)]


def random_configuration(
    n: int, rng: np.random.Generator, types: Sequence[str] | None = None, oriented: bool = True
) -> Configuration:
    """A random connected configuration with ids ``0..n-1``; the anchor has the identity orientation.

    ``types``: one type per module (index 0 is the anchor's); drawn by :func:`random_types` if None.
    """
    cells = random_cells(n, rng)
    types = list(types) if types is not None else random_types(n, rng)
    if len(types) != n:
        raise ValueError("need one type per module")
    orient = [IDENTITY] + [
        int(o) if oriented else IDENTITY for o in rng.integers(NUM_ORIENTATIONS, size=n - 1)
    ]
    return Configuration(tuple(range(n)), tuple(types), tuple(cells), tuple(orient))


def target_of(config: Configuration, free_orientation: Sequence[bool] | None = None) -> Target:
    """The target that ``config`` satisfies exactly (``free_orientation[n]``: leave module n's faces null)."""
    free = free_orientation or [False] * len(config)
    return Target(
        tuple(
            TargetEntry(t, c, None if f else o)
            for t, c, o, f in zip(config.types, config.cells, config.orientations, free, strict=True)
        )
    )


def random_task(
    n: int,
    rng: np.random.Generator,
    types: Sequence[str] | None = None,
    null_orientation_p: float = 0.0,
    name: str = "random",
) -> Task:
    """A random reshape: random initial and target structures with the same module types."""
    types = list(types) if types is not None else random_types(n, rng)
    initial = random_configuration(n, rng, types)
    shuffled = [types[0]] + [types[int(k)] for k in 1 + rng.permutation(n - 1)]
    goal = random_configuration(n, rng, shuffled)
    free = [False] + [bool(x) for x in rng.random(n - 1) < null_orientation_p]
    return Task(name, initial, target_of(goal, free))


def realize(target: Target, types: Sequence[str], rng: np.random.Generator) -> Configuration:
    """A configuration satisfying ``target`` with modules ``0..n-1`` of ``types`` (module 0 at the origin)."""
    pool: dict[str, list[int]] = {}
    for mid, t in enumerate(types):
        if mid:
            pool.setdefault(t, []).append(mid)
    for ids in pool.values():
        rng.shuffle(ids)
    modules = []
    for e in target.entries:
        mid = 0 if e.cell == ORIGIN else pool[e.type].pop()
        o = e.orientation if e.orientation is not None else int(rng.integers(NUM_ORIENTATIONS))
        modules.append((mid, types[mid], e.cell, IDENTITY if mid == 0 and e.orientation is None else o))
    return Configuration.from_modules(modules)


def random_legal_move(config: Configuration, rng: np.random.Generator) -> Move | None:
    """A uniformly random (module, destination cell, orientation) among the legal ones; None if none."""
    occ = config.occupant()
    cuts = cut_cells(occ, ORIGIN)
    options: list[tuple[int, Cell]] = []
    for i in range(1, len(config)):
        ci = config.cells[i]
        if ci in cuts:
            continue
        dests = {
            nb for j, c in enumerate(config.cells) if j != i for nb in neighbours(c) if occ.get(nb, i) == i
        }
        options.extend((i, c) for c in sorted(dests))
    if not options:
        return None
    i, c = options[int(rng.integers(len(options)))]
    return move_to(config, i, c, int(rng.integers(NUM_ORIENTATIONS)))


def move_to(config: Configuration, i: int, cell: Cell, orientation: int) -> Move:
    """The move that docks module position ``i`` into ``cell`` onto its lowest-id neighbour."""
    occ = config.occupant()
    for j in sorted(occ[nb] for nb in neighbours(cell) if nb in occ and occ[nb] != i):
        d = NEIGHBOUR_DIRECTION[tuple(a - b for a, b in zip(cell, config.cells[j], strict=True))]
        return Move.make(config.ids[i], config.ids[j], LOCAL_FACE[config.orientations[j]][d], orientation)
    raise ValueError(f"cell {list(cell)} does not touch the structure without module {config.ids[i]}")


def scramble(
    task_or_target: Task | Target,
    types: Sequence[str],
    depth: int,
    rng: np.random.Generator,
    name: str = "scramble",
) -> Task:
    """A task whose initial configuration is ``depth`` random legal moves from a realisation of the target."""
    target = task_or_target.target if isinstance(task_or_target, Task) else task_or_target
    config = realize(target, types, rng)
    for _ in range(depth):
        move = random_legal_move(config, rng)
        if move is None:
            break
        config = config.apply_unchecked(move)
    return Task(name, config, target)


@dataclass(frozen=True)
class ExpertTrajectory:
    """Expert data: ``configs[t]`` and the move ``moves[t]`` to ``configs[t+1]``; the last is the goal."""

    task: Task
    configs: list[Configuration]
    moves: list[Move]


def reversed_random_walk(
    target: Target, types: Sequence[str], length: int, rng: np.random.Generator, name: str = "expert"
) -> ExpertTrajectory:
    """The paper's expert data: a random walk of ``length`` legal moves from the target, reversed.

    Every move is undone by moving the module back to its previous cell and orientation, which is
    always legal (the structure without it is the same as before the forward move).
    """
    config = realize(target, types, rng)
    walk = [config]
    undo: list[tuple[int, Cell, int]] = []
    for _ in range(length):
        move = random_legal_move(config, rng)
        if move is None:
            break
        i = config.index_of(move.module)
        assert i is not None
        undo.append((i, config.cells[i], config.orientations[i]))
        config = config.apply_unchecked(move)
        walk.append(config)
    configs = walk[::-1]
    moves = [move_to(configs[t], i, c, o) for t, (i, c, o) in enumerate(reversed(undo))]
    return ExpertTrajectory(Task(name, configs[0], target), configs, moves)

"""Generators for large tasks (thousands of modules), deterministic for a given seed.

:func:`~maniskill_recon.model.generators.scramble` lists every legal move before drawing one, which
costs O(N^2) per move. :func:`scramble_large` draws the same kind of move in O(1) amortised time with
:class:`~maniskill_recon.model.connectivity.Connectivity` and an indexed frontier: a module drawn
uniformly among those that may leave, then a destination drawn uniformly among the empty cells
touching the rest of the structure, then an orientation. (The reference draws a (module, destination)
pair uniformly, which weights modules by their number of destinations; at thousands of modules these
differ by a handful of cells out of thousands.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from maniskill_recon.model.connectivity import STEPS, Connectivity, decode, encode
from maniskill_recon.model.generators import realize
from maniskill_recon.model.orientation import NUM_ORIENTATIONS
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Target, Task

#: draws of a module before falling back to listing the ones that may leave
_TRIES = 64


class _Frontier:
    """The empty cells touching a structure, with their number of occupied neighbours; O(1) draws."""

    def __init__(self, keys: set[int]) -> None:
        self.count: dict[int, int] = {}
        self.cells: list[int] = []
        self.pos: dict[int, int] = {}
        for k in keys:
            for s in STEPS:
                if k + s not in keys:
                    self._bump(k + s, 1)

    def _bump(self, c: int, d: int) -> None:
        n = self.count.get(c, 0) + d
        if n > 0:
            self.count[c] = n
            if c not in self.pos:
                self.pos[c] = len(self.cells)
                self.cells.append(c)
            return
        self.count.pop(c, None)
        self._drop(c)

    def _drop(self, c: int) -> None:
        p = self.pos.pop(c, None)
        if p is None:
            return
        last = self.cells.pop()
        if last != c:
            self.cells[p] = last
            self.pos[last] = p

    def vacate(self, k: int, keys: set[int]) -> None:
        """Cell ``k`` was emptied (``keys`` is the structure without it)."""
        for s in STEPS:
            if k + s not in keys:
                self._bump(k + s, -1)
        n = sum(k + s in keys for s in STEPS)
        if n:
            self.count[k] = n
            self.pos[k] = len(self.cells)
            self.cells.append(k)

    def occupy(self, k: int, keys: set[int]) -> None:
        """Cell ``k`` was filled (``keys`` is the structure with it)."""
        self.count.pop(k, None)
        self._drop(k)
        for s in STEPS:
            if k + s not in keys:
                self._bump(k + s, 1)


def scramble_large(
    target: Target, types: Sequence[str], depth: int, rng: np.random.Generator, name: str = "scramble"
) -> Task:
    """A task whose initial configuration is ``depth`` random legal moves from a realisation of ``target``."""
    config = realize(target, types, rng)
    n = len(config)
    keys = [encode(c) for c in config.cells]
    orient = list(config.orientations)
    conn = Connectivity(keys)
    frontier = _Frontier(conn.keys)
    for _ in range(depth if n > 1 else 0):
        i = _movable(conn, keys, rng)
        src = keys[i]
        while True:
            dest = frontier.cells[int(rng.integers(len(frontier.cells)))]
            # it must touch a module other than i itself (else i would be left floating there)
            if frontier.count[dest] > sum(dest + s == src for s in STEPS):
                break
        conn.remove(src)
        frontier.vacate(src, conn.keys)
        conn.add(dest)
        frontier.occupy(dest, conn.keys)
        keys[i] = dest
        orient[i] = int(rng.integers(NUM_ORIENTATIONS))
    cells = tuple(decode(k) for k in keys)
    return Task(name, Configuration(config.ids, config.types, cells, tuple(orient)), target)


def _movable(conn: Connectivity, keys: list[int], rng: np.random.Generator) -> int:
    """A module position drawn uniformly among those that may leave (not the anchor, not a cut cell)."""
    for _ in range(_TRIES):
        i = int(rng.integers(1, len(keys)))
        if not conn.is_cut(keys[i]):
            return i
    free = [i for i in range(1, len(keys)) if not conn.is_cut(keys[i])]
    return free[int(rng.integers(len(free)))]

"""Incremental cut-cell (articulation point) information for a face-connected set of lattice cells.

:class:`Connectivity` answers "does removing this cell split the structure" exactly, without a graph
search per question in the common case, and keeps its answers valid across moves:

- A cell with at most one occupied neighbour is never a cut cell. Otherwise, if its neighbours are
  connected within the 3x3x3 cube around it, it is not one either (an O(1) test that settles most cells of
  a dense structure). Otherwise a lock-step search from its neighbours stops at the smallest side it cuts
  off, or as soon as all neighbours have met.
- Every answer is cached with a *witness*: for a non-cut cell ``v``, a connected set ``W`` of other cells
  holding all of ``v``'s neighbours; for a cut cell, one whole component ``C`` of the structure without
  ``v``. Removing a cell ``a`` (that is itself not a cut cell) leaves a non-cut answer valid unless
  ``a`` is in ``W``, and a cut answer valid unless ``a`` is in ``C`` or next to ``v``. Adding a cell ``b``
  leaves a non-cut answer valid unless ``b`` touches ``v``, and a cut answer valid unless ``b`` touches
  ``C``. An inverted index from cells to the answers whose witness holds them makes the invalidation
  after a move proportional to what the move can change, not to the structure's size.

Cells are kept as integer keys (:func:`encode`), for which the six neighbours are additions.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from functools import partial
from itertools import product

from maniskill_recon.model.lattice import Cell

_STRIDE = 1 << 22
_OFFSET = 1 << 21  # coordinates within +-2**21 (task files refuse |c| > 2**20)
#: Key offsets of the six face neighbours, in direction order ``+x +y -x -y +z -z``.
STEPS: tuple[int, ...] = (_STRIDE * _STRIDE, _STRIDE, -_STRIDE * _STRIDE, -_STRIDE, 1, -1)
#: Key offsets of the 26 cells of the 3x3x3 cube around a cell.
CUBE: tuple[int, ...] = tuple(
    dx * _STRIDE * _STRIDE + dy * _STRIDE + dz
    for dx, dy, dz in product((-1, 0, 1), repeat=3)
    if (dx, dy, dz) != (0, 0, 0)
)
#: Witnesses larger than this are not cached (a long chain would otherwise cache O(N^2) cells).
MAX_WITNESS = 512


def encode(cell: Cell) -> int:
    """The integer key of a cell."""
    x, y, z = cell
    return ((x + _OFFSET) * _STRIDE + (y + _OFFSET)) * _STRIDE + (z + _OFFSET)


def decode(key: int) -> Cell:
    """The cell of an integer key."""
    rest, z = divmod(key, _STRIDE)
    x, y = divmod(rest, _STRIDE)
    return (x - _OFFSET, y - _OFFSET, z - _OFFSET)


def _find(root: list[int], g: int) -> int:
    """Union-find root of group ``g`` (path halving)."""
    while root[g] != g:
        root[g] = root[root[g]]
        g = root[g]
    return g


class Connectivity:
    """A face-connected set of cells (integer keys) with exact, incrementally cached cut-cell answers.

    The set must stay connected: only :meth:`remove` cells that are not cut cells and only :meth:`add`
    cells next to the structure (a move is ``remove`` then ``add``). ``searches`` counts the global
    searches run, ``local`` the questions settled by the O(1) tests.
    """

    def __init__(self, keys: Iterable[int]) -> None:
        self.keys: set[int] = set(keys)
        self._cut: dict[int, bool] = {}
        self._witness: dict[int, tuple[int, ...]] = {}
        self._users: dict[int, set[int]] = {}
        self.searches = 0
        self.local = 0

    @classmethod
    def from_cells(cls, cells: Iterable[Cell]) -> Connectivity:
        return cls(encode(c) for c in cells)

    def __len__(self) -> int:
        return len(self.keys)

    def __contains__(self, key: int) -> bool:
        return key in self.keys

    def neighbours(self, key: int) -> list[int]:
        """The occupied face neighbours of ``key``."""
        keys = self.keys
        return [key + s for s in STEPS if key + s in keys]

    # -- queries ------------------------------------------------------------------------------
    def is_cut(self, key: int) -> bool:
        """True iff removing the (occupied) cell ``key`` splits the structure."""
        cached = self._cut.get(key)
        if cached is not None:
            return cached
        if key not in self.keys:
            raise KeyError(f"cell {decode(key)} is not occupied")
        cut, witness = self._decide(key)
        if len(witness) <= MAX_WITNESS:
            self._cut[key] = cut
            self._witness[key] = witness
            users = self._users
            for c in witness:
                u = users.get(c)
                if u is None:
                    users[c] = {key}
                else:
                    u.add(key)
        return cut

    def cut_keys(self) -> set[int]:
        """All cut cells (keys)."""
        return {k for k in self.keys if self.is_cut(k)}

    def articulation_points(self) -> set[Cell]:
        """All cut cells, as cells: equal to :func:`~.lattice.cut_cells` of the same set."""
        return {decode(k) for k in self.cut_keys()}

    def is_cached(self, key: int) -> bool:
        return key in self._cut

    # -- updates ------------------------------------------------------------------------------
    def remove(self, key: int) -> None:
        """Remove a cell that is not a cut cell (the caller checks; the structure must stay connected)."""
        self.keys.remove(key)
        self._forget(key)
        for v in tuple(self._users.get(key, ())):
            self._forget(v)  # the removed cell was part of their witness
        for s in STEPS:
            if key + s in self._cut:
                self._forget(key + s)  # a cut answer of a neighbour: the removed cell may be its side
        self._users.pop(key, None)

    def add(self, key: int) -> None:
        """Add an empty cell next to the structure."""
        if key in self.keys:
            raise ValueError(f"cell {decode(key)} is occupied")
        cut, users = self._cut, self._users
        for s in STEPS:
            nb = key + s
            if nb in cut:
                self._forget(nb)  # a new neighbour: may hang only on it, or may bridge its sides
            for v in tuple(users.get(nb, ())):
                if cut.get(v):
                    self._forget(v)  # the new cell touches the side that v cuts off
        self.keys.add(key)

    def move(self, src: int, dst: int) -> None:
        """Move the cell at ``src`` to the empty cell ``dst`` (``src`` must not be a cut cell)."""
        if src != dst:
            self.remove(src)
            self.add(dst)

    def _forget(self, v: int) -> None:
        if self._cut.pop(v, None) is None:
            return
        users = self._users
        for c in self._witness.pop(v):
            u = users.get(c)
            if u is not None:
                u.discard(v)
                if not u:
                    del users[c]

    # -- deciding one cell ----------------------------------------------------------------------
    def _decide(self, v: int) -> tuple[bool, tuple[int, ...]]:
        keys = self.keys
        nbs = [v + s for s in STEPS if v + s in keys]
        if len(nbs) <= 1:
            self.local += 1
            return False, tuple(nbs)
        cube = {v + o for o in CUBE if v + o in keys}
        seen = {nbs[0]}
        stack = [nbs[0]]
        while stack:
            x = stack.pop()
            for s in STEPS:
                y = x + s
                if y in cube and y not in seen:
                    seen.add(y)
                    stack.append(y)
        if all(nb in seen for nb in nbs):
            self.local += 1
            return False, tuple(seen)
        self.searches += 1
        return self._search(v, nbs)

    def _search(self, v: int, nbs: list[int]) -> tuple[bool, tuple[int, ...]]:
        """Lock-step breadth-first search from each neighbour of ``v`` in the structure without ``v``.

        Groups that meet are merged (union-find). The first group to run out of cells while others are
        still apart is a whole component cut off by ``v``; if all groups merge first, ``v`` is not a cut.
        """
        keys = self.keys
        k = len(nbs)
        root = list(range(k))

        find = partial(_find, root)

        group = {nb: g for g, nb in enumerate(nbs)}
        parent: dict[int, int] = {}
        queues = [deque([nb]) for nb in nbs]
        links: list[tuple[int, int]] = []
        active = k
        while True:
            for g in range(k):
                if root[g] != g:
                    continue
                q = queues[g]
                if not q:
                    side = tuple(c for c, h in group.items() if find(h) == g)
                    return True, side
                x = q.popleft()
                cur = g  # the root of x's group; changes when the group is merged while x is expanded
                for s in STEPS:
                    y = x + s
                    if y == v or y not in keys:
                        continue
                    h = group.get(y)
                    if h is None:
                        group[y] = cur
                        parent[y] = x
                        queues[cur].append(y)
                        continue
                    h = find(h)
                    if h == cur:
                        continue
                    big, small = (cur, h) if len(queues[cur]) >= len(queues[h]) else (h, cur)
                    queues[big].extend(queues[small])
                    queues[small].clear()
                    root[small] = big
                    cur = big
                    links.append((x, y))
                    active -= 1
                    if active == 1:
                        return False, self._paths(links, parent, nbs)

    def parts_without(self, v: int, budget: int = 4096) -> tuple[list[set[int]], bool] | None:
        """The components of the structure without ``v``, all but (at most) one of them complete.

        Lock-step searches from ``v``'s neighbours run until at most one is still growing; the
        complete components are returned, with True if one more (the largest) exists. None if the
        searches visit more than ``budget`` cells first (two large components, or a long way around).
        """
        keys = self.keys
        nbs = [v + s for s in STEPS if v + s in keys]
        root = list(range(len(nbs)))

        find = partial(_find, root)

        group = {nb: g for g, nb in enumerate(nbs)}
        members: list[set[int]] = [{nb} for nb in nbs]
        queues = [deque([nb]) for nb in nbs]
        active = set(range(len(nbs)))
        done: list[set[int]] = []
        visited = len(nbs)
        while len(active) > 1:
            if visited > budget:
                return None
            for g in sorted(active):
                if g not in active:
                    continue
                if not queues[g]:
                    active.discard(g)
                    done.append(members[g])
                    continue
                x = queues[g].popleft()
                cur = g
                for s in STEPS:
                    y = x + s
                    if y == v or y not in keys:
                        continue
                    h = group.get(y)
                    if h is None:
                        group[y] = cur
                        members[cur].add(y)
                        queues[cur].append(y)
                        visited += 1
                        continue
                    h = find(h)
                    if h != cur:
                        big, small = (cur, h) if len(members[cur]) >= len(members[h]) else (h, cur)
                        members[big] |= members[small]
                        queues[big].extend(queues[small])
                        root[small] = big
                        active.discard(small)
                        cur = big
        return done, bool(active)

    @staticmethod
    def _paths(links: list[tuple[int, int]], parent: dict[int, int], nbs: list[int]) -> tuple[int, ...]:
        """The cells of the search-tree paths joining all neighbours: a connected witness."""
        out = set(nbs)
        for a, b in links:
            for c in (a, b):
                while c not in out:
                    out.add(c)
                    c = parent[c]
        return tuple(out)

"""A collision-free joint-space path between two arm postures: RRT-Connect with shortcutting.

The walking planner's swings are quintic joint segments between a few knots; where no direct
swing clears the structure and the arm itself, this finds the knots. The path is a polyline in
joint space (each segment is later played as a quintic at rest at both ends, which follows the
segment exactly), checked densely (every :data:`EDGE_STEP_RAD` of the largest joint change, or
every ``step_rad`` given).

Deterministic: the random samples come from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

#: Largest joint change between two collision-checked samples of an edge.
EDGE_STEP_RAD = 0.02
#: Longest tree extension (joint-space Euclidean norm).
EXTEND_RAD = 0.4

#: ``blocked(qs)``: whether any of the postures ``qs`` (``(N, dof)``) collides.
Blocked = Callable[[np.ndarray], bool]


def edge_free(blocked: Blocked, a: np.ndarray, b: np.ndarray, step_rad: float = EDGE_STEP_RAD) -> bool:
    """Whether the straight joint line ``a -> b`` (``a`` excluded), checked every ``step_rad`` of
    the largest joint change, is collision-free."""
    n = max(1, math.ceil(float(np.abs(b - a).max()) / step_rad))
    t = np.linspace(0.0, 1.0, n + 1)[1:, None]
    return not blocked(a + t * (b - a))


class _Tree:
    def __init__(self, root: np.ndarray, capacity: int) -> None:
        self.q = np.empty((capacity, len(root)))
        self.q[0], self.n = root, 1
        self.parent = np.full(capacity, -1)

    def nearest(self, x: np.ndarray) -> int:
        return int(np.argmin(np.einsum("ij,ij->i", self.q[: self.n] - x, self.q[: self.n] - x)))

    def add(self, x: np.ndarray, parent: int) -> int:
        self.q[self.n], self.parent[self.n] = x, parent
        self.n += 1
        return self.n - 1

    def branch(self, i: int) -> list[np.ndarray]:
        out = []
        while i >= 0:
            out.append(self.q[i])
            i = int(self.parent[i])
        return out  # node i first, the root last


def _steer(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    d = float(np.linalg.norm(x - a))
    return x if d <= EXTEND_RAD else a + (x - a) * (EXTEND_RAD / d)


def _extend(tree: _Tree, x: np.ndarray, blocked: Blocked, step_rad: float) -> int | None:
    near = tree.nearest(x)
    new = _steer(tree.q[near], x)
    return tree.add(new, near) if edge_free(blocked, tree.q[near], new, step_rad) else None


def _connect(tree: _Tree, x: np.ndarray, blocked: Blocked, step_rad: float) -> int | None:
    """Extend ``tree`` towards ``x`` until it reaches it (its node index) or is blocked (None)."""
    while tree.n < len(tree.q):
        i = _extend(tree, x, blocked, step_rad)
        if i is None:
            return None
        if np.array_equal(tree.q[i], x):
            return i
    return None


def shortcut(path: list[np.ndarray], blocked: Blocked, step_rad: float = EDGE_STEP_RAD) -> list[np.ndarray]:
    """Greedy shortcutting: from each kept knot jump to the farthest later knot in free sight
    (checked every ``step_rad``)."""
    out, i = [path[0]], 0
    while i < len(path) - 1:
        j = next(
            j
            for j in range(len(path) - 1, i, -1)
            if j == i + 1 or edge_free(blocked, path[i], path[j], step_rad)
        )
        out.append(path[j])
        i = j
    return out


def rrt_connect(
    blocked: Blocked,
    start: np.ndarray,
    goal: np.ndarray,
    limits: np.ndarray,
    seed: int = 0,
    max_nodes: int = 3000,
    max_samples: int = 6000,
    step_rad: float = EDGE_STEP_RAD,
) -> list[np.ndarray] | None:
    """A shortcut collision-free joint polyline ``[start, ..., goal]``, or None when the trees do
    not meet within ``max_nodes`` nodes each or ``max_samples`` random samples. ``limits``:
    ``(dof, 2)`` sampling box (joint limits); ``blocked(qs)``: whether any of the postures ``qs``
    collides, asked every ``step_rad`` of the largest joint change along each edge. The
    endpoints are not checked."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    if edge_free(blocked, start, goal, step_rad):
        return [start, goal]
    rng = np.random.default_rng(seed)
    a, b = _Tree(start, max_nodes), _Tree(goal, max_nodes)
    a_from_start = True
    lo, hi = np.asarray(limits, dtype=float).T
    for _ in range(max_samples):
        if a.n >= max_nodes or b.n >= max_nodes:
            break
        i = _extend(a, rng.uniform(lo, hi), blocked, step_rad)
        if i is not None:
            j = _connect(b, a.q[i], blocked, step_rad)
            if j is not None:  # a.q[i] == b.q[j]: the trees meet there
                s_tree, s_i, g_tree, g_i = (a, i, b, j) if a_from_start else (b, j, a, i)
                return shortcut(s_tree.branch(s_i)[::-1] + g_tree.branch(g_i)[1:], blocked, step_rad)
        a, b, a_from_start = b, a, not a_from_start
    return None

"""Per-cell collision tests of one swept model along a handling path, filled in on demand: the
sweeps of the arm's chain (:func:`chain_sweep`) and of the carried module (:func:`box_sweep`) as
:class:`_Sweep`; :mod:`.path_tests` puts them together into the tests of a path, which the oracle
(:mod:`.oracle`) keys on relative situations.

Most (item, cell) pairs a cold check meets are decided without the exact distance: each sweep's
``screen`` calls a pair hit when the item reaches into the cube's inscribed ball (or a corner of
the carried box lies deep inside it) and clear when a cheap bound already keeps it out (the
segment beyond the cube's circumscribed ball plus the margin; six of the fifteen separating axes
the clearance apart); only the pairs in between get the exact test, the carried box's in one
batch (:func:`~maniskill_recon.motion.collision.cube_gap`). Both shortcuts imply the exact test's
answer, so the answers do not change (``tests/test_oracle_fast.py`` checks each screen against
the exact test). In the contact window a pose of the carried module is only tested against the
cells it may penetrate deeper than the allowance (its bounding box shrunk by it), not the
neighbours it slides along, which is every neighbour of the retreat and dock lines
(``tests/test_oracle_sweep_shortcuts.py``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from maniskill_recon.model.lattice import Cell
from maniskill_recon.motion.arm_geometry import COLLISION_MARGIN_M, chain_segments
from maniskill_recon.motion.collision import (
    box_box_distance,
    cell_pairs,
    cell_ranges,
    cube_gap,
    segment_box_distance,
)
from maniskill_recon.motion.handling import DOCK_PENETRATION_M, L

_HALF = L / 2
#: ``deep``'s thresholds, a micrometre inside the exact ones (rounding): a point this far inside
#: a cube in every axis; two cubes' centres this near (each holds a ball of radius L/2).
_DEEP_IN = _HALF - 1e-6
_DEEP_APART = L - DOCK_PENETRATION_M - 1e-6
_DEEP_CORNER = _HALF - DOCK_PENETRATION_M - 1e-6
#: A cube's circumradius plus a micrometre.
_FAR = np.sqrt(3.0) * _HALF + 1e-6
#: The unit cube's corners (in half extents).
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
#: The cell-range pad of a box pose in the contact window (:func:`box_sweep`): the penetration
#: that hits, less a nanometre (rounding of the range; a wider range only costs tests).
_WINDOW_PAD = -DOCK_PENETRATION_M + 1e-9


def _codes(cells: np.ndarray) -> np.ndarray:
    """One integer per cell (cells within +-512 of the base)."""
    c = cells.astype(np.int64) + 512
    return (c[:, 0] << 20) | (c[:, 1] << 10) | c[:, 2]


def _decode(codes: np.ndarray) -> np.ndarray:
    """The cells ``(M, 3)`` of :func:`_codes`."""
    return np.stack([(codes >> 20) - 512, ((codes >> 10) & 1023) - 512, (codes & 1023) - 512], axis=1)


class _Sweep:
    """The cube tests of one swept model (the chain, or the carried box) along a path: per item (a
    segment at a posture, or a box pose) the integer bounds ``lo..hi`` of the cells its bounding
    box meets, the posture it belongs to (``sample``), ``test(items, cells) -> hit`` and
    ``deep(items, cells)``, a few operations that imply ``test`` (the item reaches deep into the
    cube): a cell that ``deep`` decides needs no exact test. Cells are tested only when asked about
    (:meth:`hits`, :meth:`blocks`) and each answer is kept: a check asks about the structure's few
    cells near the path, not about every cell the path sweeps."""

    def __init__(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        sample: np.ndarray,
        test: Callable[[np.ndarray, np.ndarray], np.ndarray],
        screen: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    ) -> None:
        self.lo, self.hi, self.sample, self.test, self.screen = lo, hi, sample, test, screen
        # the cells any item can meet: a cell outside is answered without testing
        self.box = (lo.min(axis=0), hi.max(axis=0)) if len(lo) else None
        self.asked: set[int] = set()
        self.hit: set[int] = set()

    def _pairs(self, codes: frozenset[int]) -> tuple[np.ndarray, ...]:
        """The cells among ``codes`` not asked about yet (codes, cells), the (item, cell index)
        pairs that need the exact test (the item's bounds contain the cell and :attr:`screen`
        leaves it open) and the indices of the cells that the screen finds hit."""
        pending = np.array(sorted(codes - self.asked), dtype=np.int64)
        none = np.zeros(0, dtype=np.int64)
        if self.box is None:
            return pending[:0], np.zeros((0, 3), dtype=np.int64), none, none, none
        cells = _decode(pending)
        near = ((self.box[0] <= cells) & (cells <= self.box[1])).all(-1)
        pending, cells = pending[near], cells[near]
        if not len(pending):
            return pending, cells, none, none, none
        inside = ((self.lo[:, None] <= cells[None]) & (cells[None] <= self.hi[:, None])).all(-1)
        item, m = np.nonzero(inside)
        if not len(item):
            return pending, cells, item, m, none
        sure, maybe = self.screen(item, cells[m])
        hit = np.unique(m[sure])
        keep = maybe & ~np.isin(m, hit)
        return pending, cells, item[keep], m[keep], hit

    def blocks(self, codes: frozenset[int]) -> bool:
        """Whether the model hits one of the cells ``codes``: ``bool(hits(codes))``, except that
        a cell the screen finds hit answers at once (the other cells stay unasked)."""
        if self.hit & codes:
            return True
        if codes <= self.asked:
            return False
        pending, cells, item, m, sure = self._pairs(codes)
        if len(sure):
            found = pending[sure].tolist()
            self.asked.update(found)
            self.hit.update(found)
            return True
        return bool(self._resolve(codes, pending, cells, item, m))

    def hits(self, codes: frozenset[int], stride: int = 4) -> set[int]:
        """The cell codes among ``codes`` whose cube the model hits at some posture."""
        if not codes <= self.asked:
            pending, cells, item, m, sure = self._pairs(codes)
            self.hit.update(pending[sure].tolist())
            return self._resolve(codes, pending, cells, item, m, stride)
        return self.hit & codes

    def _resolve(
        self,
        codes: frozenset[int],
        pending: np.ndarray,
        cells: np.ndarray,
        item: np.ndarray,
        m: np.ndarray,
        stride: int = 4,
    ) -> set[int]:
        """The exact tests of the pairs ``item, m`` of :meth:`_pairs`; then every cell of
        ``codes`` is answered. Two passes with the same answer as one: every ``stride``-th
        posture first (a cell a path hits, it hits at many postures), then the other pairs of
        the cells not hit yet."""
        self.asked.update(codes)
        if len(item):
            first = np.nonzero(self.sample[item] % stride == 0)[0]
            hit = first[self.test(item[first], cells[m[first]])]
            done = np.unique(m[hit])
            rest = np.nonzero((self.sample[item] % stride != 0) & ~np.isin(m, done))[0]
            if len(rest):
                hit = np.concatenate([hit, rest[self.test(item[rest], cells[m[rest]])]])
            self.hit.update(pending[np.unique(m[hit])].tolist())
        return self.hit & codes

    def blocked(self) -> set[Cell]:
        """Every cell whose cube the model hits."""
        _, cells = cell_pairs(self.lo, self.hi)
        codes = np.unique(_codes(cells))
        hit = self.hits(frozenset(codes.tolist()))
        return {tuple(int(v) for v in c) for c in _decode(np.array(sorted(hit), dtype=np.int64))}


def chain_sweep(
    P: np.ndarray,
    q: np.ndarray,
    margin: float = COLLISION_MARGIN_M,
    segments: tuple[np.ndarray, np.ndarray] | None = None,
) -> _Sweep:
    """The arm's checked segments at postures ``q`` (``(N, 5)``, rooted at ``P``) against each
    cube: a hit closer than ``margin`` (:func:`~maniskill_recon.motion.chain_collides`, per cube).
    ``segments``: :func:`~maniskill_recon.motion.arm_geometry.chain_segments` of ``q`` when the
    caller has them."""
    a, b = chain_segments(np.atleast_2d(q)) if segments is None else segments
    per = a.shape[-2]
    R, t = P[:3, :3], P[:3, 3]
    a, b = (a @ R.T + t).reshape(-1, 3), (b @ R.T + t).reshape(-1, 3)
    lo, hi = cell_ranges(np.minimum(a, b), np.maximum(a, b), margin, L)

    def test(item: np.ndarray, cells: np.ndarray) -> np.ndarray:
        c = cells * L
        return segment_box_distance(a[item] - c, b[item] - c, _HALF) < margin

    d = b - a
    dd = np.maximum((d * d).sum(-1), 1e-30)  # a hub's segment is a point

    def screen(item: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # the segment's distance to the cube's centre: inside its inscribed ball it is in the
        # cube (distance 0); beyond its circumscribed ball plus the margin it is clear of it
        rel = cells * L - a[item]
        t = np.clip((rel * d[item]).sum(-1) / dd[item], 0.0, 1.0)
        dist = np.linalg.norm(rel - t[:, None] * d[item], axis=-1)
        return dist < _DEEP_IN, dist < _FAR + margin

    return _Sweep(lo, hi, np.arange(len(a)) // per, test, screen)


def box_sweep(M: np.ndarray, clearance: float, window: np.ndarray) -> _Sweep:
    """The carried module at poses ``M`` (``(N, 4, 4)``) against each cube: a hit closer than
    ``clearance`` (outside ``window``) or deeper than :data:`DOCK_PENETRATION_M` (inside it)
    (:func:`~maniskill_recon.motion.handling._carried_clear`, per cube)."""
    R, centre = M[:, :3, :3], M[:, :3, 3]
    ext = np.abs(R).sum(axis=2) * _HALF  # half extents of each pose's bounding box
    # inside the window only a penetration deeper than DOCK_PENETRATION_M hits, and the exact gap
    # is at least the separation along each world axis: such a cube overlaps the pose's bounding
    # box shrunk by that depth. So a pose there meets only those cells (on the lines: none but
    # the free cells it slides through), not the neighbours it slides along (a clearance apart)
    pad = np.where(window, _WINDOW_PAD, clearance)[:, None]
    lo, hi = cell_ranges(centre - ext, centre + ext, pad, L)

    def test(n: np.ndarray, cells: np.ndarray) -> np.ndarray:
        c = cells * L
        gap = cube_gap(R[n], c - centre[n], _HALF)
        inside = window[n]
        hit = np.where(inside, gap < -DOCK_PENETRATION_M, gap < 0.0)
        unsure = ~inside & (gap >= 0.0) & (gap < clearance)
        if unsure.any():
            u = np.nonzero(unsure)[0]
            d = box_box_distance(R[n[u]], centre[n[u]], _HALF, np.eye(3), c[u], _HALF)
            hit[u[d < clearance]] = True
        return hit

    lazy: dict[str, np.ndarray] = {}  # corners and |R|, once some pose meets a cell (most never do)

    def screen(n: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # hit: the cubes' inscribed balls overlap by more than the slack (along every axis their
        # projections do too), or a corner lies that deep inside the cube (a separating
        # translation must move it out): they penetrate deeper than DOCK_PENETRATION_M. Clear:
        # the six face normals of the two cubes already separate them by the clearance (the
        # separating-axis gap of the exact test is the largest over these and nine more axes)
        if not lazy:
            lazy["corners"] = centre[:, None] + np.einsum("nij,kj->nki", R, _CORNERS * _HALF)  # (N, 8, 3)
            lazy["absR"] = np.abs(R)
        corners, absRs = lazy["corners"], lazy["absR"]
        c = cells * L
        d = c - centre[n]
        sure = (np.linalg.norm(d, axis=-1) < _DEEP_APART) | (
            np.abs(corners[n] - c[:, None]).max(-1) < _DEEP_CORNER
        ).any(-1)
        absR = absRs[n]
        world = np.abs(d) - _HALF - _HALF * absR.sum(-1)
        own = np.abs(np.einsum("ni,nij->nj", d, R[n])) - _HALF - _HALF * absR.sum(-2)
        gap6 = np.maximum(world.max(-1), own.max(-1))
        return sure, gap6 < clearance + 1e-9

    return _Sweep(lo, hi, np.arange(len(M)), test, screen)

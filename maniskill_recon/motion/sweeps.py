"""Per-cell collision tests of a handling path, filled in on demand: the sweeps of the arm's
chain and of the carried module (:class:`_Sweep`), a run of postures' tests (:class:`_PartTest`)
and a path tier as its retreat/dock lines plus its swing (:class:`_PathTest`), the parts of
:func:`~maniskill_recon.motion.handling._collides`'s model; used by the oracle
(:mod:`.oracle`), which keys them on relative situations."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from maniskill_recon.kinematics import fk_batch
from maniskill_recon.model.lattice import Cell
from maniskill_recon.motion.collision import (
    box_box_distance,
    box_box_gap,
    cell_pairs,
    cell_ranges,
    segment_box_distance,
)
from maniskill_recon.motion.handling import DOCK_PENETRATION_M, DOCK_WINDOW_M, L, _links_clear_of
from maniskill_recon.motion.self_collision import self_collides
from maniskill_recon.motion.surface_map import (
    CANONICAL_BASE,
    COLLISION_MARGIN_M,
    PLANNING_CLEARANCE_M,
    chain_collides,
    chain_segments,
)

_HALF = L / 2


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
    box meets, the posture it belongs to (``sample``) and ``test(items, cells) -> hit``. Cells are
    tested only when asked about (:meth:`hits`) and each answer is kept: a check asks about the
    structure's few cells near the path, not about every cell the path sweeps."""

    def __init__(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        sample: np.ndarray,
        test: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> None:
        self.lo, self.hi, self.sample, self.test = lo, hi, sample, test
        # the cells any item can meet: a cell outside is answered without testing
        self.box = (lo.min(axis=0), hi.max(axis=0)) if len(lo) else None
        self.asked: set[int] = set()
        self.hit: set[int] = set()

    def hits(self, codes: frozenset[int], stride: int = 4) -> set[int]:
        """The cell codes among ``codes`` whose cube the model hits at some posture. Two passes
        with the same answer as one: every ``stride``-th posture first (a cell a path hits, it
        hits at many postures), then the other pairs of the cells not hit yet."""
        if not codes <= self.asked:
            pending = np.array(sorted(codes - self.asked), dtype=np.int64)
            self.asked.update(codes)
            if self.box is None:
                return self.hit & codes
            cells = _decode(pending)
            near = ((self.box[0] <= cells) & (cells <= self.box[1])).all(-1)
            if not near.any():
                return self.hit & codes
            pending, cells = pending[near], cells[near]
            inside = ((self.lo[:, None] <= cells[None]) & (cells[None] <= self.hi[:, None])).all(-1)
            item, m = np.nonzero(inside)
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


def chain_sweep(P: np.ndarray, q: np.ndarray, margin: float = COLLISION_MARGIN_M) -> _Sweep:
    """The arm's checked segments at postures ``q`` (``(N, 5)``, rooted at ``P``) against each
    cube: a hit closer than ``margin`` (:func:`~maniskill_recon.motion.chain_collides`, per cube)."""
    a, b = chain_segments(np.atleast_2d(q))
    per = a.shape[-2]
    R, t = P[:3, :3], P[:3, 3]
    a, b = (a @ R.T + t).reshape(-1, 3), (b @ R.T + t).reshape(-1, 3)
    lo, hi = cell_ranges(np.minimum(a, b), np.maximum(a, b), margin, L)

    def test(item: np.ndarray, cells: np.ndarray) -> np.ndarray:
        c = cells * L
        return segment_box_distance(a[item] - c, b[item] - c, _HALF) < margin

    return _Sweep(lo, hi, np.arange(len(a)) // per, test)


def box_sweep(M: np.ndarray, clearance: float, window: np.ndarray) -> _Sweep:
    """The carried module at poses ``M`` (``(N, 4, 4)``) against each cube: a hit closer than
    ``clearance`` (outside ``window``) or deeper than :data:`DOCK_PENETRATION_M` (inside it)
    (:func:`~maniskill_recon.motion.handling._carried_clear`, per cube)."""
    R, centre = M[:, :3, :3], M[:, :3, 3]
    ext = np.abs(R).sum(axis=2) * _HALF  # half extents of each pose's bounding box
    lo, hi = cell_ranges(centre - ext, centre + ext, clearance, L)

    def test(n: np.ndarray, cells: np.ndarray) -> np.ndarray:
        c = cells * L
        gap = box_box_gap(R[n], centre[n], _HALF, np.eye(3), c, _HALF)
        inside = window[n]
        hit = np.where(inside, gap < -DOCK_PENETRATION_M, gap < 0.0)
        unsure = ~inside & (gap >= 0.0) & (gap < clearance)
        if unsure.any():
            u = np.nonzero(unsure)[0]
            d = box_box_distance(R[n[u]], centre[n[u]], _HALF, np.eye(3), c[u], _HALF)
            hit[u[d < clearance]] = True
        return hit

    return _Sweep(lo, hi, np.arange(len(M)), test)


class _PartTest:
    """The tests of one run of postures ``q`` of a handling path rooted at ``P``: the chain's and
    the carried module's sweeps (tested per cell on demand; the module may touch its neighbours
    where ``window`` says, see :func:`~maniskill_recon.motion.handling.contact_window`) and the
    intrinsic tests (the arm against itself and its load, and with ``approach`` the arm against
    the module still in place at ``source``). Every test is per posture, so a path is free exactly
    when each of its parts is: a detour shares its straight path's lines (:class:`_Branch`)."""

    def __init__(
        self,
        q: np.ndarray,
        in_foot: np.ndarray,
        P: np.ndarray,
        window: Callable[[np.ndarray], np.ndarray],
        approach: np.ndarray | None = None,
        source: np.ndarray | None = None,
    ) -> None:
        self.q, self.P, self.approach, self.source = q, P, approach, source
        self.M_local = fk_batch(q) @ in_foot
        W = P @ self.M_local
        self.centres = W[:, :3, 3]
        self.sweeps = (chain_sweep(P, q), box_sweep(W, PLANNING_CLEARANCE_M, window(self.centres)))
        self._intrinsic: bool | None = None

    def intrinsic(self) -> bool:
        """Whether these postures are free of themselves, of the load and of the module in place."""
        if self._intrinsic is None:
            self._intrinsic = not (
                (self.approach is not None and chain_collides(self.P, self.approach, self.source[None]).any())
                or self_collides(self.q).any()
                or not _links_clear_of(self.M_local, self.q, COLLISION_MARGIN_M)
            )
        return self._intrinsic

    def blocked(self, occupied: frozenset[int]) -> bool:
        """Whether a sweep hits one of the ``occupied`` cells (their :func:`_codes`)."""
        return self._intrinsic is False or any(sw.hits(occupied) for sw in self.sweeps)


def _lines_part(
    retreat: np.ndarray, dock: np.ndarray, in_foot: np.ndarray, P: np.ndarray, source: np.ndarray | None
) -> _PartTest:
    """The retreat and dock lines (the module slides along its neighbours there: the contact
    window covers them); the approach is the retreat line played backwards, with the module in
    place at ``source``."""
    q = np.concatenate([retreat, dock])
    approach = None if source is None else retreat
    return _PartTest(q, in_foot, P, lambda c: np.ones(len(c), dtype=bool), approach, source)


def _swing_part(
    swing: np.ndarray, in_foot: np.ndarray, P: np.ndarray, lines: _PartTest, n_retreat: int
) -> _PartTest:
    """The swing between the lines of ``lines`` (its first ``n_retreat`` postures are the
    retreat): the contact window covers the swing near the lines' ends."""
    ends = lines.centres[[n_retreat - 1, n_retreat]]

    def window(c: np.ndarray) -> np.ndarray:
        near = np.minimum(np.linalg.norm(c - ends[0], axis=-1), np.linalg.norm(c - ends[1], axis=-1))
        return near < DOCK_WINDOW_M

    return _PartTest(swing, in_foot, P, window)


class _PathTest:
    """One tier of a handling path rooted at ``P`` in
    :func:`~maniskill_recon.motion.handling._collides`'s model, as its ``lines`` (a part that
    other paths with the same lines may share; ``n_retreat`` of its postures are the retreat) and
    its ``swing`` samples. The intrinsic tests run once, and only when no cell of a structure
    blocks the path: most candidates fail on a cell, and the answer is the conjunction either way."""

    def __init__(
        self, lines: _PartTest, n_retreat: int, swing: np.ndarray, in_foot: np.ndarray, P: np.ndarray
    ) -> None:
        self.lines = lines
        self.swing = _swing_part(swing, in_foot, P, lines, n_retreat)
        self.parts = (lines, self.swing)

    def intrinsic(self) -> bool:
        """Whether the path is free of itself, of its load and (on the approach) of the module."""
        return all(part.intrinsic() for part in self.parts)

    def free(self, occupied: frozenset[int]) -> bool:
        """Whether the path is collision-free among the ``occupied`` cells (their :func:`_codes`)."""
        if any(part.blocked(occupied) for part in self.parts):
            return False
        return self.intrinsic()

    def blocked_cells(self) -> set[Cell]:
        """Every cell whose cube the path hits."""
        return {c for part in self.parts for sw in part.sweeps for c in sw.blocked()}


def path_blocked_cells(
    qs: tuple[np.ndarray, np.ndarray, np.ndarray], in_foot: np.ndarray, P: np.ndarray = CANONICAL_BASE
) -> frozenset[Cell] | None:
    """Every cell whose cube the handling path ``qs`` collides with; ``None`` when it collides
    whatever the structure (the arm with itself or with the module it carries)."""
    retreat, swing, dock = qs
    test = _PathTest(_lines_part(retreat, dock, in_foot, P, None), len(retreat), swing, in_foot, P)
    if not test.intrinsic():
        return None
    return frozenset(test.blocked_cells())

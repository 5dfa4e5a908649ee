"""The tests of a handling path in :func:`~maniskill_recon.motion.handling._collides`'s model,
from the per-cell sweeps of :mod:`.sweeps`: a run of postures' tests (:class:`_PartTest`), a
path's retreat and dock lines (:class:`_Lines`, shared by every path with those lines) and a path
tier as its lines plus its swing (:class:`_PathTest`); used by the oracle (:mod:`.oracle`).

A part of many postures is first tested at every :data:`PROBE_STRIDE`-th one: a cell hit there is
hit by the part, so a swing that collides (most do, over many postures) is refused before its
whole sweep is built, and the answer is the same (``tests/test_oracle_sweep_shortcuts.py``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from maniskill_recon.kinematics import fk_batch
from maniskill_recon.model.lattice import Cell
from maniskill_recon.motion.arm_geometry import (
    COLLISION_MARGIN_M,
    PLANNING_CLEARANCE_M,
    chain_collides,
    chain_segments,
)
from maniskill_recon.motion.handling import DOCK_WINDOW_M, _links_clear_of
from maniskill_recon.motion.self_collision import self_collides
from maniskill_recon.motion.surface_map import CANONICAL_BASE
from maniskill_recon.motion.sweeps import _Sweep, box_sweep, chain_sweep

#: A part of at least this many postures is first tested at every PROBE_STRIDE-th one
#: (:meth:`_PartTest.blocked`; the answer is the same: a hit at some postures is a hit).
PROBE_MIN_POSTURES = 16
PROBE_STRIDE = 4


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
        self._in_foot = in_foot
        # the load's poses, computed when first asked for: a part its chain's sweep blocks needs none
        self._poses: tuple[np.ndarray, np.ndarray] | None = None
        self._window = window
        # built when first asked for: a part the chain's sweep blocks never needs the box's
        self._sweeps: list[_Sweep] = []
        self._probes: list[_Sweep] = []
        self._segs: tuple[np.ndarray, np.ndarray] | None = None
        self._intrinsic: bool | None = None

    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's checked segments at every posture (one FK batch for the probe and the sweep)."""
        if self._segs is None:
            self._segs = chain_segments(self.q)
        return self._segs

    def _load(self) -> tuple[np.ndarray, np.ndarray]:
        """The carried module's poses in foot_a's frame and in the frame of ``P`` (``(N, 4, 4)``)."""
        if self._poses is None:
            M_local = fk_batch(self.q) @ self._in_foot
            self._poses = (M_local, self.P @ M_local)
        return self._poses

    @property
    def M_local(self) -> np.ndarray:
        """The carried module's poses in foot_a's frame."""
        return self._load()[0]

    @property
    def centres(self) -> np.ndarray:
        """The carried module's centres in the frame of ``P``, ``(N, 3)``."""
        return self._load()[1][:, :3, 3]

    def _build(self, k: int, stride: int) -> _Sweep:
        """The chain's sweep (0) or the carried module's (1) at every ``stride``-th posture."""
        if k == 0:
            a, b = self._segments()
            return chain_sweep(self.P, self.q[::stride], segments=(a[::stride], b[::stride]))
        world = self._load()[1][::stride]
        return box_sweep(world, PLANNING_CLEARANCE_M, self._window(world[:, :3, 3]))

    def _sweep(self, k: int) -> _Sweep:
        """The chain's sweep (0) or the carried module's (1)."""
        while len(self._sweeps) <= k:
            self._sweeps.append(self._build(len(self._sweeps), 1))
        return self._sweeps[k]

    @property
    def sweeps(self) -> tuple[_Sweep, _Sweep]:
        """The chain's and the carried module's sweeps."""
        return self._sweep(0), self._sweep(1)

    def intrinsic(self) -> bool:
        """Whether these postures are free of themselves, of the load and of the module in place."""
        if self._intrinsic is None:
            self._intrinsic = not (
                (self.approach is not None and chain_collides(self.P, self.approach, self.source[None]).any())
                or self_collides(self.q).any()
                or not _links_clear_of(self.M_local, self.q, COLLISION_MARGIN_M)
            )
        return self._intrinsic

    def _probe(self, k: int) -> _Sweep:
        """The chain's (0) or the carried module's (1) sweep at every :data:`PROBE_STRIDE`-th
        posture only: a cell it hits, the whole sweep hits (most swings that collide do so over
        many postures, so a probe finds most blocked parts at a fraction of the cost)."""
        while len(self._probes) <= k:
            self._probes.append(self._build(len(self._probes), PROBE_STRIDE))
        return self._probes[k]

    def blocked(self, occupied: frozenset[int]) -> bool:
        """Whether a sweep hits one of the ``occupied`` cells (their :func:`_codes`)."""
        if self._intrinsic is False:
            return True
        if len(self.q) >= PROBE_MIN_POSTURES and any(self._probe(k).blocks(occupied) for k in (0, 1)):
            return True
        return any(self._sweep(k).blocks(occupied) for k in (0, 1))


class _Lines:
    """A path's retreat and dock lines as two parts (:func:`_lines_part`), with the interface of
    one: every test is per posture, so the lines are free exactly when both parts are."""

    def __init__(self, retreat: _PartTest, dock: _PartTest) -> None:
        self.parts = (retreat, dock)
        self._centres: np.ndarray | None = None

    @property
    def centres(self) -> np.ndarray:
        """The carried module's centres along the retreat, then the dock (for the swing's window)."""
        if self._centres is None:
            self._centres = np.concatenate([self.parts[0].centres, self.parts[1].centres])
        return self._centres

    @property
    def sweeps(self) -> tuple[_Sweep, ...]:
        """Both lines' sweeps."""
        return self.parts[0].sweeps + self.parts[1].sweeps

    def intrinsic(self) -> bool:
        """Whether both lines are free of themselves, of the load and of the module in place."""
        return all(part.intrinsic() for part in self.parts)

    def blocked(self, occupied: frozenset[int]) -> bool:
        """Whether a line collides among the ``occupied`` cells (or with itself, if known)."""
        return any(part.blocked(occupied) for part in self.parts)


def _lines_part(
    retreat: np.ndarray,
    dock: np.ndarray,
    in_foot: np.ndarray,
    P: np.ndarray,
    source: np.ndarray | None,
    shared: dict[bytes, _PartTest] | None = None,
) -> _Lines:
    """The retreat and dock lines (the module slides along its neighbours there: the contact
    window covers them); the approach is the retreat line played backwards, with the module in
    place at ``source``. With ``shared``, a line's part is kept there and reused by every path
    with the same line, load and root (the carries of one module from one base share their
    retreat, the carries into one cell their dock), its per-cell answers included."""

    def part(q: np.ndarray, src: np.ndarray | None) -> _PartTest:
        key = b"".join(a.tobytes() for a in (q, in_foot, P, *(() if src is None else (src,))))
        got = None if shared is None else shared.get(key)
        if got is None:
            ones = lambda c: np.ones(len(c), dtype=bool)  # noqa: E731
            got = _PartTest(q, in_foot, P, ones, None if src is None else q, src)
            if shared is not None:
                shared[key] = got
        return got

    return _Lines(part(retreat, source), part(dock, None))


def _swing_part(
    swing: np.ndarray, in_foot: np.ndarray, P: np.ndarray, lines: _Lines, n_retreat: int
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
        self, lines: _Lines, n_retreat: int, swing: np.ndarray, in_foot: np.ndarray, P: np.ndarray
    ) -> None:
        self.lines = lines
        self._swing_args = (swing, in_foot, P, lines, n_retreat)
        self._swing: _PartTest | None = None

    @property
    def swing(self) -> _PartTest:
        """The swing's part, built when first asked for (most paths fail on their lines)."""
        if self._swing is None:
            self._swing = _swing_part(*self._swing_args)
        return self._swing

    @property
    def parts(self) -> tuple[_Lines, _PartTest]:
        """The lines and the swing."""
        return self.lines, self.swing

    def intrinsic(self) -> bool:
        """Whether the path is free of itself, of its load and (on the approach) of the module."""
        return self.lines.intrinsic() and self.swing.intrinsic()

    def free(self, occupied: frozenset[int]) -> bool:
        """Whether the path is collision-free among the ``occupied`` cells (their :func:`_codes`)."""
        if self.lines.blocked(occupied) or self.swing.blocked(occupied):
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

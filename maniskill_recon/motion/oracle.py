"""A fast executability oracle for carries: the collision test of a handling path, once per
relative situation, as the set of lattice cells it cannot share space with.

Every base face is a lattice isometry away from one canonical base (foot_a on the ``+z`` face of
cell 0, :data:`CANONICAL_BASE`): the world cells map to canonical cells by an integer rotation and
translation. A Fig. 11 handling path (:func:`~maniskill_recon.motion.handling._paths`) depends only
on the grasp pose and the place pose in the base's frame, and every test of
:func:`~maniskill_recon.motion.handling.plan_handling` is either *intrinsic* (IK along the lines,
the arm against itself, the links against the carried module, the approach against the module
still in place) or a test of the path against one obstacle cube at a time (the links and the
carried box against the cube, exact distances with the one clearance). So per relative situation
the oracle computes, for each IK branch, the set of canonical cells whose cube the path hits, and
a check becomes a set test: the path is free when none of the structure's other cells (mapped to
the canonical frame) is in that set.

The sets are computed lazily, in the order plan_handling tries the candidates (least joint travel
first), and in its two tiers (a coarse subset of the samples, then every dense sample), so a cold
check costs about what plan_handling costs and a warm one is a few set lookups. The answers are
plan_handling's on the same geometry: ``tests/test_oracle.py`` compares both on random
(configuration, move, base) triples; frames differ by a lattice isometry, so distances agree to
rounding (1e-15 m), far below any threshold's resolution.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from maniskill_recon.assets import module_mass
from maniskill_recon.kinematics import fk_batch
from maniskill_recon.kinematics.constants import ARM_LENGTH_M
from maniskill_recon.model import Configuration, Move
from maniskill_recon.model.lattice import Cell
from maniskill_recon.model.orientation import ROTATION_FACES
from maniskill_recon.motion.collision import (
    box_box_distance,
    box_box_gap,
    cell_pairs,
    cell_ranges,
    segment_box_distance,
)
from maniskill_recon.motion.handling import (
    DOCK_PENETRATION_M,
    HandlingSetup,
    L,
    _inv,
    _links_clear_of,
    _paths,
    contact_window,
    dense_line,
    detours,
    move_options,
)
from maniskill_recon.motion.self_collision import self_collides
from maniskill_recon.motion.surface_map import (
    CANONICAL_BASE,
    COLLISION_MARGIN_M,
    PLANNING_CLEARANCE_M,
    _inverse,
    canonical_cells,
    chain_collides,
    chain_segments,
    face_frames,
)
from maniskill_recon.motion.trajectory import HandlingPath

_HALF = L / 2
#: Relative poses are keyed on a grid of half a cell (face centres lie on it; rotations are 0/+-1).
_KEY_SCALE = 2.0 / L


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
        self.asked: set[int] = set()
        self.hit: set[int] = set()

    def hits(self, codes: frozenset[int], stride: int = 4) -> set[int]:
        """The cell codes among ``codes`` whose cube the model hits at some posture. Two passes
        with the same answer as one: every ``stride``-th posture first (a cell a path hits, it
        hits at many postures), then the other pairs of the cells not hit yet."""
        if not codes <= self.asked:
            pending = np.array(sorted(codes - self.asked), dtype=np.int64)
            self.asked.update(codes)
            cells = _decode(pending)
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


class _PathTest:
    """One tier of a handling path ``qs`` (retreat, swing, dock samples) rooted at ``P`` in
    :func:`~maniskill_recon.motion.handling._collides`'s model: the chain's and the carried
    module's sweeps (tested per cell on demand), and the intrinsic tests (the arm against itself and
    its load, and on the ``approach`` the arm against the module still in place at ``source``). The
    intrinsic tests run once, and only when no cell of a structure blocks the path: most candidates
    fail on a cell, and the answer is the conjunction either way."""

    def __init__(
        self,
        qs: tuple[np.ndarray, np.ndarray, np.ndarray],
        in_foot: np.ndarray,
        P: np.ndarray = CANONICAL_BASE,
        approach: np.ndarray | None = None,
        source: np.ndarray | None = None,
    ) -> None:
        retreat, swing, _ = qs
        self.q, self.P, self.approach, self.source = np.concatenate(qs), P, approach, source
        self.M_local = fk_batch(self.q) @ in_foot
        W = P @ self.M_local
        window = contact_window(W[:, :3, 3], len(retreat), len(swing))
        self.sweeps = (chain_sweep(P, self.q), box_sweep(W, PLANNING_CLEARANCE_M, window))
        self._intrinsic: bool | None = None

    def intrinsic(self) -> bool:
        """Whether the path is free of itself, of its load and (on the approach) of the module."""
        if self._intrinsic is None:
            self._intrinsic = not (
                (self.approach is not None and chain_collides(self.P, self.approach, self.source[None]).any())
                or self_collides(self.q).any()
                or not _links_clear_of(self.M_local, self.q, COLLISION_MARGIN_M)
            )
        return self._intrinsic

    def free(self, occupied: frozenset[int]) -> bool:
        """Whether the path is collision-free among the ``occupied`` cells (their :func:`_codes`)."""
        if self._intrinsic is False or any(sw.hits(occupied) for sw in self.sweeps):
            return False
        return self.intrinsic()


def path_blocked_cells(
    qs: tuple[np.ndarray, np.ndarray, np.ndarray], in_foot: np.ndarray, P: np.ndarray = CANONICAL_BASE
) -> frozenset[Cell] | None:
    """Every cell whose cube the handling path ``qs`` collides with; ``None`` when it collides
    whatever the structure (the arm with itself or with the module it carries)."""
    test = _PathTest(qs, in_foot, P)
    if not test.intrinsic():
        return None
    return frozenset(test.sweeps[0].blocked() | test.sweeps[1].blocked())


@dataclass
class _Branch:
    """One IK branch of one relative situation, its blocked sets filled in on demand."""

    travel: float
    path: HandlingPath
    swing: np.ndarray
    in_foot: np.ndarray
    source: np.ndarray  # canonical centre of the module at the pick
    tiers: list[_PathTest] = field(default_factory=list)
    _detours: list[_Branch] | None = None

    def detours(self) -> list[_Branch]:
        """The via-posture variants of this path (:func:`~maniskill_recon.motion.handling.detours`)."""
        if self._detours is None:
            self._detours = [_Branch(c, p, sw, self.in_foot, self.source) for c, p, sw in detours(self.path)]
        return self._detours

    def tier(self, k: int) -> _PathTest:
        """The test of tier 0 (coarse samples) or 1 (every dense sample)."""
        while len(self.tiers) <= k:
            self.tiers.append(self._compute(len(self.tiers)))
        return self.tiers[k]

    def _compute(self, k: int) -> _PathTest:
        P, path = CANONICAL_BASE, self.path
        if k == 0:
            qs = (path.retreat, self.swing[:: max(1, len(self.swing) // 40)], path.dock)
            approach = path.retreat
        else:
            qs = (
                dense_line(path.poses[0], path.poses[1], path.q_key[0], guide=path.retreat),
                self.swing,
                dense_line(path.poses[2], path.poses[3], path.q_key[2], guide=path.dock),
            )
            approach = qs[0]
        # the approach (the retreat line played backwards) happens with the module in place
        return _PathTest(qs, self.in_foot, P, approach, self.source)

    def free(self, occupied: frozenset[int]) -> bool:
        """Whether the path is collision-free among the canonical ``occupied`` cells (their
        :func:`_codes`)."""
        return all(self.tier(k).free(occupied) for k in (0, 1))


@dataclass(frozen=True)
class _Candidate:
    cost: float
    base: tuple[int, int]
    P_base: np.ndarray
    grasp: int
    roll: int
    frames: np.ndarray
    branch: _Branch


class CarryOracle:
    """:func:`~maniskill_recon.motion.handling.plan_handling` answered from memoised blocked-cell
    sets (see the module docstring). One instance may serve any number of configurations and
    tasks; :data:`ORACLE` is the shared one. ``detour=False``: straight swings only (plan_handling's
    first pass), for comparisons.
    """

    def __init__(self, detour: bool = True) -> None:
        self._situations: dict[bytes, list] = {}
        self.detour = detour
        self.checks = 0

    def __len__(self) -> int:
        return len(self._situations)

    def _candidates(
        self, config: Configuration, move: Move, base_face: tuple[int, int] | None
    ) -> tuple[Iterator[_Candidate], int, np.ndarray, np.ndarray]:
        """plan_handling's candidates, least joint travel first (ties in its enumeration order:
        base, grasp face, roll, IK branch), each with the structure's cells in its base's
        canonical frame; generated lazily."""
        i, start, grasps, M_s, M_t, bases = move_options(config, move, base_face)
        cells = np.array(config.cells, dtype=int)
        b_cells = cells[[p for p, _ in bases]]
        b_dirs = np.array([ROTATION_FACES[config.orientations[p]][f] for p, f in bases])
        P_bases = face_frames(b_cells, b_dirs)  # (B, 4, 4)
        G = len(grasps)
        frames = face_frames(
            np.repeat([start], 4 * G, axis=0),
            np.repeat([ROTATION_FACES[config.orientations[i]][g] for g in grasps], 4),
            np.tile(np.arange(4), G),
        ).reshape(G, 4, 4, 4)
        inv_b = _inverse(P_bases)[:, None, None]
        T_pick = inv_b @ frames[None]  # (B, G, 4 rolls, 4, 4)
        T_place = inv_b @ (M_t @ _inv(M_s)) @ frames[None]
        # roll r is roll 0 turned by r quarter turns about the face normal, so roll 0's relative
        # poses key the situations of all four
        keys = np.rint(
            np.concatenate([T_pick[:, :, 0, :3, :], T_place[:, :, 0, :3, :]], axis=-2) * _KEY_SCALE
        )
        keys = keys.astype(np.int8).reshape(len(bases) * G, -1)
        # foot_b never gets farther from foot_a than the chain is long: no IK beyond (no branches)
        reach = ARM_LENGTH_M + 1e-6
        near = (np.linalg.norm(T_pick[:, :, 0, :3, 3], axis=-1) <= reach) & (
            np.linalg.norm(T_place[:, :, 0, :3, 3], axis=-1) <= reach
        )
        in_foot = _inverse(frames) @ M_s  # (G, 4, 4, 4)
        blocks = []  # per (base, grasp): branches by (travel, roll, branch), plan_handling's order
        for n in np.flatnonzero(near.reshape(-1)).tolist():
            key = keys[n].tobytes()
            got = self._situations.get(key)
            if got is None:
                b, g = divmod(n, G)
                source = (CANONICAL_BASE @ T_pick[b, g, 0] @ np.array([0.0, 0.0, -_HALF, 1.0]))[:3]
                got = sorted(
                    (c, r, k, _Branch(c, path, sw, in_foot[g, r], source))
                    for r in range(4)
                    for k, (c, path, sw) in enumerate(_paths(T_pick[b, g, r], T_place[b, g, r]))
                )
                self._situations[key] = got
            if got:
                blocks.append([(c, n, r, k, br) for c, r, k, br in got])
        branches = heapq.merge(*blocks)
        others = np.delete(cells, i, axis=0)
        # the structure's other cells in the canonical frame of each base (a lattice isometry)
        canon = canonical_cells(P_bases, b_cells, others)
        occ: dict[int, frozenset[int]] = {}

        def candidate(cost: float, n: int, r: int, br: _Branch) -> _Candidate | None:
            b, g = divmod(n, G)
            if b not in occ:
                occ[b] = frozenset(_codes(canon[b]).tolist())
            if not br.free(occ[b]):
                return None
            p, f = bases[b]
            return _Candidate(cost, (config.ids[p], f), P_bases[b], grasps[g], r, frames[g], br)

        def generate() -> Iterator[_Candidate]:
            straight = []
            for cost, n, r, _, br in branches:
                straight.append((n, r, br))
                if (c := candidate(cost, n, r, br)) is not None:
                    yield c
            if not self.detour:
                return
            # then (plan_handling's second pass) their via-posture detours, in its order
            variants = [(n, r, d) for n, r, br in straight for d in br.detours()]
            rerouted = sorted((d.travel, k, n, r, d) for k, (n, r, d) in enumerate(variants))
            for cost, _, n, r, br in rerouted:
                if (c := candidate(cost, n, r, br)) is not None:
                    yield c

        return generate(), i, M_s, M_t

    def plan(
        self, config: Configuration, move: Move, base_face: tuple[int, int] | None = None
    ) -> HandlingSetup:
        """:func:`~maniskill_recon.motion.handling.plan_handling`'s answer: the same candidate
        (least joint travel of those whose path is free), or the same ``ValueError``."""
        chosen = next(self.setups(config, move, base_face), None)
        if chosen is None:
            raise ValueError(f"no base face from which walker5 can carry out {move} without collisions")
        return chosen

    def setups(
        self, config: Configuration, move: Move, base_face: tuple[int, int] | None = None
    ) -> Iterator[HandlingSetup]:
        """Every collision-free carry of ``move`` (from ``base_face`` only, when given), in
        :meth:`plan`'s order of preference (the first is its answer), computed as they are asked
        for: the alternatives when the first cannot be used (e.g. no free swing reaches its start).
        Raises ``ValueError`` for an illegal move or a base face that is not free."""
        self.checks += 1
        free, i, M_s, M_t = self._candidates(config, move, base_face)
        for chosen in free:
            in_foot = np.stack([_inv(F) @ M_s for F in chosen.frames])
            path = chosen.branch.path
            load = (in_foot[chosen.roll], *module_mass(config.types[i]))
            yield HandlingSetup(
                move, i, chosen.base, chosen.grasp, chosen.roll, chosen.P_base, M_t, chosen.frames,
                in_foot, path, load,
            )  # fmt: skip

    def bases(self, config: Configuration, move: Move) -> dict[tuple[int, int], float]:
        """Every base face ``(module id, face)`` from which ``move`` is executable, with its least
        joint travel; empty when none (or the move is illegal)."""
        self.checks += 1
        try:
            free = self._candidates(config, move, None)[0]
        except ValueError:
            return {}
        out: dict[tuple[int, int], float] = {}
        for c in free:
            out.setdefault(c.base, c.cost)
        return out


#: The shared oracle: its memo grows with every relative situation seen (a few kB each).
ORACLE = CarryOracle()


def executable_from(config: Configuration, move: Move, base_face: tuple[int, int]) -> bool:
    """Whether ``move`` is executable with foot_a on ``base_face`` (the shared oracle)."""
    try:
        ORACLE.plan(config, move, base_face)
    except ValueError:
        return False
    return True


__all__ = ["CANONICAL_BASE", "ORACLE", "CarryOracle", "executable_from", "path_blocked_cells"]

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
check costs about what plan_handling costs and a warm one is a few set lookups. Relative
situations are computed lazily too: one's branches only when its travel lower bound
(:func:`_travel_bounds`) is not above the next candidate's travel, so a yes rarely needs them all.
A via-posture detour keeps its straight path's retreat and dock lines and shares their tests
(:mod:`.path_tests`); the detours of a path whose lines collide are never built (they collide too).
A situation's paths (four rolls, every IK branch) come from one IK batch
(:func:`~maniskill_recon.motion.roll_paths.roll_paths`, the same paths as plan_handling's
``_paths``); the tests of a retreat or dock line, and its dense resampling, are kept once for
every path with that line (:func:`~maniskill_recon.motion.path_tests._lines_part`): the carries of
one module from one base share their retreat. The answers are plan_handling's on the same
geometry: ``tests/test_oracle.py`` compares both on random (configuration, move, base) triples;
frames differ by a lattice isometry, so distances agree to rounding (1e-15 m), far below any
threshold's resolution. Where a line starts with the arm stretched (q3 = 0, exact on the lattice:
A2 + A3 = 3 L), its two elbow branches are equally near; both checks take the first in IK's order
(:func:`~maniskill_recon.motion.trajectory.nearest_slot`), not the one the CPU's last bit favours,
so an answer is the same on every machine (and whatever the memo has seen:
``tests/test_oracle_history.py``).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from maniskill_recon.assets import module_mass
from maniskill_recon.kinematics import ik_batch
from maniskill_recon.kinematics.constants import ARM_LENGTH_M
from maniskill_recon.model import Configuration, Move
from maniskill_recon.model.orientation import ROTATION_FACES
from maniskill_recon.motion.handling import HandlingSetup, L, _inv, dense_line, detours, move_options
from maniskill_recon.motion.path_tests import _lines_part, _PartTest, _PathTest, path_blocked_cells
from maniskill_recon.motion.roll_paths import roll_paths
from maniskill_recon.motion.surface_map import CANONICAL_BASE, _inverse, canonical_cells, face_frames
from maniskill_recon.motion.sweeps import _codes
from maniskill_recon.motion.trajectory import HandlingPath

_HALF = L / 2
#: Relative poses are keyed on a grid of half a cell (face centres lie on it; rotations are 0/+-1).
_KEY_SCALE = 2.0 / L


@dataclass
class _Branch:
    """One IK branch of one relative situation, its blocked sets filled in on demand. A detour
    (``straight``: the branch it reroutes) keeps its straight path's retreat and dock lines, so it
    shares their tests: when they are blocked, so is every detour."""

    travel: float
    path: HandlingPath
    swing: np.ndarray
    in_foot: np.ndarray
    source: np.ndarray  # canonical centre of the module at the pick
    #: the oracle's memo of line parts and dense lines, shared by every branch (see _lines_part)
    shared: dict = field(default_factory=dict, repr=False)
    straight: _Branch | None = None
    tiers: list[_PathTest] = field(default_factory=list)
    _lines: list[tuple[int, _PartTest]] = field(default_factory=list)
    _detours: list[_Branch] | None = None

    def detours(self) -> list[_Branch]:
        """The via-posture variants of this path (:func:`~maniskill_recon.motion.handling.detours`)."""
        if self._detours is None:
            self._detours = [
                _Branch(c, p, sw, self.in_foot, self.source, self.shared, self)
                for c, p, sw in detours(self.path)
            ]
        return self._detours

    def lines(self, k: int) -> tuple[int, _PartTest]:
        """Tier ``k``'s retreat and dock lines: the retreat's sample count and their test."""
        if self.straight is not None:
            return self.straight.lines(k)
        while len(self._lines) <= k:
            path = self.path
            if len(self._lines) == 0:
                retreat, dock = path.retreat, path.dock
            else:
                retreat = self._dense(path.poses[0], path.poses[1], path.retreat)
                dock = self._dense(path.poses[2], path.poses[3], path.dock)
            # the approach (the retreat line played backwards) happens with the module in place
            part = _lines_part(retreat, dock, self.in_foot, CANONICAL_BASE, self.source, self.shared)
            self._lines.append((len(retreat), part))
        return self._lines[k]

    def _dense(self, T0: np.ndarray, T1: np.ndarray, guide: np.ndarray) -> np.ndarray:
        """:func:`~maniskill_recon.motion.handling.dense_line` of a coarse line (``guide``),
        memoised: the carries of one module from one base share their retreat, and so on."""
        key = b"dense" + T0.tobytes() + T1.tobytes() + guide.tobytes()
        got = self.shared.get(key)
        if got is None:
            got = self.shared[key] = dense_line(T0, T1, guide[0], guide=guide)
        return got

    def lines_blocked(self, occupied: frozenset[int]) -> bool:
        """Whether the coarse lines collide among ``occupied`` (then so does every detour)."""
        part = self.lines(0)[1]
        return part.blocked(occupied) or not part.intrinsic()

    def tier(self, k: int) -> _PathTest:
        """The test of tier 0 (coarse samples) or 1 (every dense sample)."""
        while len(self.tiers) <= k:
            n = len(self.tiers)
            swing = self.swing[:: max(1, len(self.swing) // 40)] if n == 0 else self.swing
            n_retreat, lines = self.lines(n)
            self.tiers.append(_PathTest(lines, n_retreat, swing, self.in_foot, CANONICAL_BASE))
        return self.tiers[k]

    def free(self, occupied: frozenset[int]) -> bool:
        """Whether the path is collision-free among the canonical ``occupied`` cells (their
        :func:`_codes`)."""
        return all(self.tier(k).free(occupied) for k in (0, 1))


#: The pitch joints (j2..j4): IK fixes them at every pose, singular ones included (j1, j5 may be free).
_PITCH = [1, 2, 3]
#: Slack of :func:`_travel_bounds` for the rounding of IK (far above it, far below any travel).
_BOUND_SLACK_RAD = 1e-6


def _travel_bounds(T_pick: np.ndarray, T_place: np.ndarray) -> np.ndarray:
    """A lower bound on the joint travel of every Fig. 11 path of each situation (``(M, 4 rolls,
    4, 4)`` pick and place poses; ``inf`` where no roll has IK at both ends: no path). A path passes through
    IK solutions of its four key poses (pick, P1 a cell out along the pick normal, P2 likewise
    above the place, place) in this order, so (triangle inequality) it travels at least the least
    sum of the pitch joints' distances along such a chain of solutions."""
    m = len(T_pick)
    keys = [T_pick.reshape(-1, 4, 4), None, None, T_place.reshape(-1, 4, 4)]
    for k, end in ((1, keys[0]), (2, keys[3])):
        keys[k] = end.copy()
        keys[k][:, :3, 3] += L * end[:, :3, 2]  # handling_path's P1 / P2 with d = L
    sols = [ik_batch(T) for T in keys]

    def dist(a: tuple, b: tuple) -> np.ndarray:  # (K, solution at a, solution at b)
        d = np.abs(b[0][:, None, :, _PITCH] - a[0][:, :, None, _PITCH]).sum(-1)
        return np.where(a[1][:, :, None] & b[1][:, None, :], d, np.inf)

    best = dist(sols[0], sols[1])  # (K, start, at P1): least travel so far
    for a, b in ((sols[1], sols[2]), (sols[2], sols[3])):
        best = (best[:, :, :, None] + dist(a, b)[:, None, :, :]).min(axis=2)
    bound = best.reshape(m, -1).min(axis=1) - _BOUND_SLACK_RAD
    # inf only where the pick or the place has no IK (the inputs of _paths itself): P1 and P2 are
    # recomputed here, and a pose at the edge of the workspace may round the other way
    ends = (sols[0][1].any(-1) & sols[3][1].any(-1)).reshape(m, -1).any(axis=1)
    return np.where(np.isfinite(bound), bound, np.where(ends, 0.0, np.inf))


@dataclass(frozen=True)
class _Candidate:
    cost: float
    base: tuple[int, int]
    P_base: np.ndarray
    grasp: int
    roll: int
    frames: np.ndarray
    branch: _Branch


#: The memo is dropped whole (:meth:`CarryOracle.clear`) before a check once it holds this many
#: relative situations: at 16 modules it grows by 45-70 situations a check, about 38 kB each with
#: their line parts and per-cell answers (``arm_aware`` on reshape16-s0-0 for 120 s: 512 checks,
#: 22,950 situations, 1.27 GB peak; one 900 s ``arm_greedy`` run there: 8,188 checks, 15.8 GB), so
#: a long planning run would otherwise fill the memory. This many is about 6 GB, above what a 120 s
#: plan of the benchmark reaches.
MAX_SITUATIONS = 150_000


class CarryOracle:
    """:func:`~maniskill_recon.motion.handling.plan_handling` answered from memoised blocked-cell
    sets (see the module docstring). One instance may serve any number of configurations and
    tasks; :data:`ORACLE` is the shared one. ``detour=False``: straight swings only (plan_handling's
    first pass), for comparisons. ``max_situations``: the memo's bound (:data:`MAX_SITUATIONS`;
    None: unbounded).
    """

    def __init__(self, detour: bool = True, max_situations: int | None = MAX_SITUATIONS) -> None:
        self.max_situations = max_situations
        #: times the memo was dropped for reaching ``max_situations`` (see :data:`MAX_SITUATIONS`)
        self.evictions = 0
        self._situations: dict[bytes, list] = {}
        # travel bounds of situations not computed yet (a lazy check leaves most of them so, and
        # a warm check would otherwise solve their IK again every time)
        self._bounds: dict[bytes, float] = {}
        # line parts and dense lines, shared by the situations' branches (see _Branch)
        self._shared: dict[bytes, object] = {}
        self.detour = detour
        self.checks = 0

    def __len__(self) -> int:
        return len(self._situations)

    def clear(self) -> None:
        """Forget every memoised situation, bound and line test: the next checks are cold again, as in
        a fresh process (what ``recon bench arm`` measures per task)."""
        self._situations.clear()
        self._bounds.clear()
        self._shared.clear()

    def situation_keys(self) -> dict[bytes, int]:
        """The key of every relative situation computed so far, with its number of IK branches
        (0: out of reach or no IK at the pick or the place), for reuse statistics."""
        return {key: len(branches) for key, branches in self._situations.items()}

    def _candidates(
        self, config: Configuration, move: Move, base_face: tuple[int, int] | None
    ) -> tuple[Iterator[_Candidate], int, np.ndarray, np.ndarray]:
        """plan_handling's candidates, least joint travel first (ties in its enumeration order:
        base, grasp face, roll, IK branch), each with the structure's cells in its base's
        canonical frame; generated lazily."""
        if self.max_situations is not None and len(self._situations) >= self.max_situations:
            self.clear()  # between checks: the answers do not depend on the memo, only their cost
            self.evictions += 1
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
        # 24 entries a key (the 3x4 of both poses): -1 cannot be inferred when no grasp face is
        # free (G = 0), where plan_handling has no candidate and refuses the move
        keys = keys.astype(np.int8).reshape(len(bases) * G, 24)
        # foot_b never gets farther from foot_a than the chain is long: no IK beyond (no branches)
        reach = ARM_LENGTH_M + 1e-6
        near = (np.linalg.norm(T_pick[:, :, 0, :3, 3], axis=-1) <= reach) & (
            np.linalg.norm(T_place[:, :, 0, :3, 3], axis=-1) <= reach
        )
        in_foot = _inverse(frames) @ M_s  # (G, 4, 4, 4)
        heap: list[tuple] = []  # the branches of the situations computed so far, plan_handling's order
        pending: list[tuple[float, int, bytes]] = []  # (travel bound, n, key) of the others
        for n in np.flatnonzero(near.reshape(-1)).tolist():
            key = keys[n].tobytes()
            got = self._situations.get(key)
            if got is None:
                pending.append((0.0, n, key))
            else:
                heap += [(c, n, r, k, br) for c, r, k, br in got]
        if pending:
            new = [(n, key) for _, n, key in pending if key not in self._bounds]
            if new:
                b, g = np.divmod(np.array([n for n, _ in new]), G)
                for (_, key), lb in zip(
                    new, _travel_bounds(T_pick[b, g], T_place[b, g]).tolist(), strict=True
                ):
                    self._bounds.setdefault(key, lb)
            pending = sorted((self._bounds[key], n, key) for _, n, key in pending)
        heapq.heapify(heap)

        def situation(n: int, key: bytes, bound: float) -> list:
            got = self._situations.get(key)  # another (base, grasp) of this call may have the key
            if got is None:
                b, g = divmod(n, G)
                got = []  # no IK at the pick or the place for any roll: no branch
                if bound < math.inf:
                    source = (CANONICAL_BASE @ T_pick[b, g, 0] @ np.array([0.0, 0.0, -_HALF, 1.0]))[:3]
                    got = sorted(
                        (c, r, k, _Branch(c, path, sw, in_foot[g, r], source, self._shared))
                        for r, paths in enumerate(roll_paths(T_pick[b, g], T_place[b, g]))
                        for k, (c, path, sw) in enumerate(paths)
                    )
                self._situations[key] = got
            return got

        def branches() -> Iterator[tuple]:
            """Every branch in (travel, n, roll, branch) order: a situation is computed only when
            its travel bound is below the next branch's travel (its branches cannot come first)."""
            nxt = 0
            while heap or nxt < len(pending):
                while nxt < len(pending) and (not heap or pending[nxt][0] <= heap[0][0]):
                    bound, n, key = pending[nxt]
                    nxt += 1
                    for c, r, k, br in situation(n, key, bound):
                        heapq.heappush(heap, (c, n, r, k, br))
                if heap:
                    yield heapq.heappop(heap)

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
            for cost, n, r, _, br in branches():
                straight.append((n, r, br))
                if (c := candidate(cost, n, r, br)) is not None:
                    yield c
            if not self.detour:
                return
            # then (plan_handling's second pass) their via-posture detours, in its order
            # a detour keeps its straight path's lines: where those collide, every detour does
            variants = [
                (n, r, d) for n, r, br in straight if not br.lines_blocked(occ[n // G]) for d in br.detours()
            ]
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


#: The shared oracle: its memo grows with every relative situation seen (about 38 kB each, with
#: their line parts), up to :data:`MAX_SITUATIONS`.
ORACLE = CarryOracle()


def executable_from(config: Configuration, move: Move, base_face: tuple[int, int]) -> bool:
    """Whether ``move`` is executable with foot_a on ``base_face`` (the shared oracle)."""
    try:
        ORACLE.plan(config, move, base_face)
    except ValueError:
        return False
    return True


__all__ = ["CANONICAL_BASE", "ORACLE", "CarryOracle", "executable_from", "path_blocked_cells"]

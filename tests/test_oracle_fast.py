"""The oracle's faster pieces give the slow ones' answers: the batched handling paths of all rolls
(:func:`~maniskill_recon.motion.roll_paths.roll_paths`), the batched cube gap and the sweeps'
screens."""

from __future__ import annotations

import itertools

import numpy as np

from maniskill_recon.motion.collision import box_box_gap, cube_gap
from maniskill_recon.motion.handling import L, _paths, pose_matrix
from maniskill_recon.motion.path_tests import _lines_part, _swing_part
from maniskill_recon.motion.roll_paths import roll_paths
from maniskill_recon.motion.surface_map import CANONICAL_BASE, face_frames

_INV_BASE = np.linalg.inv(CANONICAL_BASE)


def _situations(count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Random lattice (pick, place) situations near the canonical base: ``(T_pick, T_place,
    in_foot)`` with the 4 rolls stacked, the module picked from a random face of a nearby cell
    and placed into another one with the same face up."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        start, dest = (tuple(int(v) for v in rng.integers(-1, 2, 3)) for _ in range(2))
        if start == dest or (0, 0, 0) in (start, dest):
            continue
        face = int(rng.integers(6))
        pick = face_frames(np.repeat([start], 4, axis=0), np.full(4, face), np.arange(4))
        place = face_frames(np.repeat([dest], 4, axis=0), np.full(4, face), np.arange(4))
        in_foot = np.linalg.inv(pick) @ pose_matrix(start, 0)
        out.append((_INV_BASE @ pick, _INV_BASE @ place, in_foot))
    return out


def test_roll_paths_are_the_paths_of_each_roll():
    branches = 0
    for T_pick, T_place, _ in _situations(30):
        got = roll_paths(T_pick, T_place)
        want = [_paths(T_pick[r], T_place[r]) for r in range(4)]
        assert [len(x) for x in got] == [len(x) for x in want]
        for (c1, p1, s1), (c2, p2, s2) in zip(itertools.chain(*got), itertools.chain(*want), strict=True):
            assert c1 == c2
            for a, b in ((p1.q_key, p2.q_key), (p1.retreat, p2.retreat), (p1.dock, p2.dock), (s1, s2)):
                np.testing.assert_array_equal(a, b)
            assert all(np.array_equal(a, b) for a, b in zip(p1.poses, p2.poses, strict=True))
            branches += 1
    assert branches > 30  # many situations have paths (some have none: the counts above)


def _cells_around(centres: np.ndarray) -> np.ndarray:
    lo = np.floor(centres.min(axis=0) / L) - 2
    hi = np.ceil(centres.max(axis=0) / L) + 2
    axes = [np.arange(a, b + 1) for a, b in zip(lo.astype(int), hi.astype(int), strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_the_sweeps_screens_only_decide_what_the_exact_tests_decide():
    """On every (item, cell) pair of the chain's and the carried module's sweeps along real
    paths: a pair the screen calls hit is hit by the exact test, one it calls clear is clear;
    and both shortcuts are taken (positive controls)."""
    decided = {"hit": 0, "clear": 0, "open": 0}
    for T_pick, T_place, in_foot in _situations(3, seed=1):
        for r, paths in enumerate(roll_paths(T_pick, T_place)):
            for _, path, swing in paths[:1]:
                lines = _lines_part(path.retreat, path.dock, in_foot[r], CANONICAL_BASE, None)
                parts = (lines, _swing_part(swing, in_foot[r], CANONICAL_BASE, lines, len(path.retreat)))
                for sweep in (sw for part in parts for sw in part.sweeps):
                    cells = _cells_around(parts[0].centres)
                    inside = ((sweep.lo[:, None] <= cells[None]) & (cells[None] <= sweep.hi[:, None])).all(-1)
                    item, m = np.nonzero(inside)
                    exact = sweep.test(item, cells[m])
                    sure, maybe = sweep.screen(item, cells[m])
                    assert exact[sure].all() and not exact[~maybe].any()
                    decided["hit"] += int(sure.sum())
                    decided["clear"] += int((~maybe).sum())
                    decided["open"] += int((maybe & ~sure).sum())
    assert min(decided.values()) > 0, decided


def test_cube_gap_is_box_box_gap_against_lattice_cubes():
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.normal(size=(3000, 3, 3)))
    R = q * np.sign(np.linalg.det(q))[:, None, None]  # proper rotations
    R[:300] = np.eye(3)  # the lattice-aligned poses of the lines (near-parallel edge axes dropped)
    d = rng.uniform(-2 * L, 2 * L, (3000, 3))
    want = box_box_gap(R, np.zeros(3), L / 2, np.eye(3), d, L / 2)
    np.testing.assert_array_equal(cube_gap(R, d, L / 2), want)
    assert (want < 0).any() and (want > 0).any()


def test_carries_of_one_module_share_their_retreat_tests():
    """Carries of one module: the branches of their situations hold the same retreat-line tests
    where the pick is the same (one object, one per-cell memo), and the answers stay
    plan_handling's."""
    from maniskill_recon.assets import bundled_task
    from maniskill_recon.bench.oracle import same_answer
    from maniskill_recon.motion.handling import plan_handling
    from maniskill_recon.motion.oracle import CarryOracle

    config = bundled_task("example-L4").initial
    oracle = CarryOracle()
    done: dict[int, int] = {}
    for move in config.legal_moves():
        try:
            got = oracle.plan(config, move)
        except ValueError:
            continue
        assert same_answer(plan_handling(config, move), got)
        done[move.module] = done.get(move.module, 0) + 1
        if done[move.module] == 3:
            break
    parts = [
        br._lines[0][1].parts[0]
        for situation in oracle._situations.values()
        for *_, br in situation
        if br._lines
    ]
    assert len(parts) > len({id(p) for p in parts})  # some retreat tests serve several paths

"""Two shortcuts of the oracle's collision tests keep the answers: the carried module's cell
range in the contact window (only cells it may penetrate deeper than DOCK_PENETRATION_M,
:mod:`maniskill_recon.motion.sweeps`) and the strided probe of a part's postures before its whole
sweep (:mod:`maniskill_recon.motion.path_tests`)."""

from __future__ import annotations

import numpy as np

from maniskill_recon.bench.oracle import compare
from maniskill_recon.model.orientation import ROTATION_MATRICES
from maniskill_recon.motion.arm_geometry import PLANNING_CLEARANCE_M
from maniskill_recon.motion.collision import cell_ranges
from maniskill_recon.motion.handling import L
from maniskill_recon.motion.path_tests import PROBE_MIN_POSTURES, _lines_part, _swing_part
from maniskill_recon.motion.roll_paths import roll_paths
from maniskill_recon.motion.surface_map import CANONICAL_BASE
from maniskill_recon.motion.sweeps import _codes, box_sweep
from tests.test_oracle_fast import _situations


def _box_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """Lattice-aligned module poses sliding along an axis out of a cell (as on the retreat and
    dock lines), half of them turned a little off the lattice, around random cells."""
    M = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        R = ROTATION_MATRICES[int(rng.integers(len(ROTATION_MATRICES)))]
        if k % 2:
            a = rng.normal(size=3) * 0.05  # a small rotation about a random axis
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            R = R @ (np.eye(3) + K + K @ K / 2)
            R = np.linalg.qr(R)[0] * np.sign(np.diag(np.linalg.qr(R)[1]))
        axis = np.zeros(3)
        axis[int(rng.integers(3))] = rng.choice([-1.0, 1.0])
        M[k, :3, :3] = R
        M[k, :3, 3] = (rng.integers(-2, 3, 3) + rng.uniform(0, 1) * axis + rng.normal(size=3) * 0.01) * L
    return M


def test_the_window_range_keeps_every_cell_the_exact_test_hits() -> None:
    """Every cell that the exact test finds hit is inside the narrowed range (in and out of the
    window), and the range does leave out cells that the clearance-padded one held (positive
    control: the shortcut takes effect), the neighbours a sliding module only touches among them."""
    rng = np.random.default_rng(0)
    M = _box_poses(rng, 400)
    window = rng.random(len(M)) < 0.7
    sweep = box_sweep(M, PLANNING_CLEARANCE_M, window)
    ext = np.abs(M[:, :3, :3]).sum(axis=2) * L / 2
    lo, hi = cell_ranges(M[:, :3, 3] - ext, M[:, :3, 3] + ext, PLANNING_CLEARANCE_M, L)
    counts = {"window hits": 0, "hits": 0, "left out": 0}
    for n in range(len(M)):
        grid = np.stack(
            np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo[n], hi[n], strict=True)], indexing="ij"), -1
        )
        cells = grid.reshape(-1, 3)
        hit = sweep.test(np.full(len(cells), n), cells)
        kept = ((sweep.lo[n] <= cells) & (cells <= sweep.hi[n])).all(-1)
        assert kept[hit].all(), (n, cells[hit & ~kept])
        counts["hits"] += int(hit.sum())
        counts["window hits"] += int(hit.sum()) if window[n] else 0
        counts["left out"] += int((~kept).sum())
    assert min(counts.values()) > 0, counts
    assert not window.all() and window.any()


def _parts(count: int) -> list:
    """Swing and line parts of real handling paths (fresh ones each call: no memo shared)."""
    out = []
    for T_pick, T_place, in_foot in _situations(count, seed=1)[:count]:
        for r, paths in enumerate(roll_paths(T_pick, T_place)):
            for _, path, swing in paths[:2]:
                lines = _lines_part(path.retreat, path.dock, in_foot[r], CANONICAL_BASE, None)
                out.append(_swing_part(swing, in_foot[r], CANONICAL_BASE, lines, len(path.retreat)))
                out.extend(lines.parts)
    return out


def test_the_probe_gives_the_whole_sweeps_answer() -> None:
    """blocked() (probe first) equals "some cell is hit by the chain's or the module's whole
    sweep" on random structures around real paths; both answers occur, and the probe alone
    decides some of the blocked parts (positive control)."""
    rng = np.random.default_rng(1)
    probed, reference = _parts(4), _parts(4)
    lengths = [len(p.q) for p in probed]
    assert max(lengths) >= PROBE_MIN_POSTURES > min(lengths)  # probed and unprobed parts
    outcomes = {True: 0, False: 0, "by probe": 0}
    for part, ref in zip(probed, reference, strict=True):
        near = np.unique(np.rint(part.centres / L).astype(int), axis=0)
        around = np.unique((near[:, None] + rng.integers(-1, 2, (len(near), 6, 3))).reshape(-1, 3), axis=0)
        for _ in range(3):
            pick = around[rng.random(len(around)) < 0.15]
            occupied = frozenset(_codes(pick).tolist())
            got = part.blocked(occupied)
            want = any(sw.hits(occupied) for sw in ref.sweeps)
            assert got == want
            outcomes[got] += 1
            outcomes["by probe"] += got and not part._sweeps
    assert min(outcomes.values()) > 0, outcomes


def test_oracle_answers_are_plan_handlings_at_16_modules() -> None:
    row = compare("station16", triples=8, seed=11)
    assert row["agree"] == row["triples"] == 8
    assert 0 < row["executable"] < 8  # both answers occur


def test_a_cleared_oracle_is_cold_and_gives_the_same_answer() -> None:
    from maniskill_recon.assets import bundled_task
    from maniskill_recon.motion.oracle import CarryOracle
    from maniskill_recon.planners import plan

    task = bundled_task("example-L4")
    move = plan(task, "best").plan.moves[0]
    oracle = CarryOracle()
    first = oracle.plan(task.initial, move)
    assert len(oracle) > 0
    oracle.clear()
    assert len(oracle) == 0 and not oracle.situation_keys()
    again = oracle.plan(task.initial, move)
    assert len(oracle) > 0
    assert (again.base, again.grasp_face, again.roll) == (first.base, first.grasp_face, first.roll)
    assert np.array_equal(again.path.q_key, first.path.q_key) and np.array_equal(
        again.path.dock, first.path.dock
    )

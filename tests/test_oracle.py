"""The memoised executability oracle gives plan_handling's answers, from per-cube blocked sets."""

from __future__ import annotations

import random

import numpy as np
import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.oracle import compare, same_answer
from maniskill_recon.kinematics import fk_batch
from maniskill_recon.model import Configuration
from maniskill_recon.model.orientation import DIRECTION_TUPLES
from maniskill_recon.motion.handling import L, _collides, _paths, plan_handling, pose_matrix
from maniskill_recon.motion.oracle import CANONICAL_BASE, CarryOracle, path_blocked_cells
from maniskill_recon.motion.surface_map import face_frame


def test_random_triples_agree_with_plan_handling():
    row = compare("line6", triples=12, seed=3)
    assert row["agree"] == row["triples"] == 12
    assert 0 < row["executable"] < 12  # both answers occur
    # warm answers are set tests: far faster than the direct check (a loose bound for noisy CI)
    assert row["warm_ms_median"] * 5 < row["direct_ms_median"]


def test_blocked_cells_match_the_per_cube_collision_test():
    """Every cell near a carry is in the blocked set exactly when plan_handling's collision test
    (the same samples, that one cube as the only obstacle) says the path collides."""
    pick, place = face_frame((2, 0, 0), 4), face_frame((0, 2, 0), 4)
    T_pick, T_place = np.linalg.inv(CANONICAL_BASE) @ pick, np.linalg.inv(CANONICAL_BASE) @ place
    in_foot = np.linalg.inv(pick) @ pose_matrix((2, 0, 0), 0)
    sets = []
    for _, path, swing in _paths(T_pick, T_place):
        qs = (path.retreat, swing[::3], path.dock)
        sets.append((qs, path_blocked_cells(qs, in_foot)))
    # some branch is free of itself and of its load (None: it collides whatever the structure)
    qs, blocked = next((x for x in sets if x[1] is not None), (None, None))
    assert blocked is not None
    hits = 0
    cells = [(x, y, z) for x in range(-2, 5) for y in range(-2, 5) for z in range(-1, 4)]
    for cell in cells:
        if cell in ((2, 0, 0), (0, 2, 0)):
            continue  # the module's own cells (picked from, docked into)
        hit = _collides(qs, CANONICAL_BASE, np.array([cell], dtype=float) * L, in_foot)
        assert hit == (cell in blocked), cell
        hits += hit
    assert 3 < hits < len(cells) - 50  # both outcomes are exercised


def test_a_module_on_the_route_flips_the_answer():
    """Positive control: a module added in a cell the chosen carry sweeps (next to the structure,
    so the configuration stays connected) makes the oracle refuse or choose another path, exactly
    as plan_handling does."""
    config = bundled_task("line6").initial
    oracle = CarryOracle()
    moves = (m for m in config.legal_moves() if not isinstance(_answer(oracle.plan, config, m), str))
    occupied = set(config.cells)
    for move in moves:
        setup = oracle.plan(config, move)
        q = np.concatenate([setup.path.retreat, setup.path.dock])
        M = setup.base_pose @ fk_batch(q) @ setup.module_in_foot[setup.roll]
        route = {tuple(int(v) for v in np.rint(c / L)) for c in M[:, :3, 3]}
        dest = config.apply(move).cells[config.ids.index(move.module)]
        start = config.cells[config.ids.index(move.module)]
        free = [
            c
            for c in sorted(route - occupied - {dest, start})
            if any(tuple(a + d for a, d in zip(c, dd, strict=True)) in occupied for dd in DIRECTION_TUPLES)
        ]
        if not free:
            continue
        blocked = Configuration(
            (*config.ids, max(config.ids) + 1),
            (*config.types, config.types[0]),
            (*config.cells, free[0]),
            (*config.orientations, 0),
        )
        direct = _answer(plan_handling, blocked, move)
        assert same_answer(direct, _answer(oracle.plan, blocked, move))
        assert isinstance(direct, str) or not same_answer(direct, setup)
        return
    pytest.fail("no carry of line6 passes next to the structure")


def _ok(oracle: CarryOracle, config, move) -> bool:
    try:
        oracle.plan(config, move)
        return True
    except ValueError:
        return False


def _answer(fn, *args):
    try:
        return fn(*args)
    except ValueError as err:
        return str(err)


def test_warm_checks_reuse_the_memo_and_errors_are_plan_handlings():
    task = bundled_task("example-L4")
    config = task.initial
    oracle = CarryOracle()
    move = config.legal_moves()[0]
    first = _answer(oracle.plan, config, move)
    n = len(oracle)
    assert n > 0
    assert same_answer(first, _answer(oracle.plan, config, move)) and len(oracle) == n
    assert same_answer(first, _answer(plan_handling, config, move))
    with pytest.raises(ValueError, match="not a free face"):
        oracle.plan(config, move, (config.ids[0], 99))
    rng = random.Random(0)
    bad = rng.choice([m for m in config.legal_moves() if m.module != move.module])
    assert same_answer(_answer(plan_handling, config, bad), _answer(oracle.plan, config, bad))


def test_via_posture_detour_when_every_straight_swing_collides():
    """The module beside the core moved to the cell beside it: no straight swing from the core is
    free, a raised detour is; the oracle and plan_handling agree, and the trajectory passes through
    the vias."""
    from maniskill_recon.model import Move

    config = Configuration.from_modules([(0, "core", (0, 0, 0), 0), (1, "a", (1, 0, 0), 0)])
    move = Move.make(1, 0, 1, 0)
    with pytest.raises(ValueError, match="without collisions"):
        CarryOracle(detour=False).plan(config, move)
    setup = CarryOracle().plan(config, move)
    assert len(setup.path.vias) > 0 and len(setup.durations) == len(setup.path.vias) + 3
    assert same_answer(setup, plan_handling(config, move))
    traj = setup.path.trajectory(0.05, setup.durations)
    for via in setup.path.vias:
        assert np.abs(traj.q - via).max(axis=1).min() < 1e-6  # at rest on each via
    with pytest.raises(ValueError, match="durations"):
        setup.path.trajectory(0.05, (1.0, 1.0, 1.0))


def test_setups_list_the_alternative_carries_in_the_planners_order():
    """The first of ``setups`` is ``plan``'s answer; the others are different carries from the
    same base (what execution falls back on when no swing reaches the first one's start)."""
    from itertools import islice

    config = bundled_task("default16").initial
    oracle = CarryOracle()
    move = next(m for m in config.legal_moves() if not isinstance(_answer(oracle.plan, config, m), str))
    best = oracle.plan(config, move)
    options = list(islice(oracle.setups(config, move, best.base), 4))
    assert same_answer(options[0], best)
    assert len(options) > 1 and all(o.base == best.base for o in options)
    keys = {(o.grasp_face, o.roll, tuple(np.round(o.path.q_key[0], 6))) for o in options}
    assert len(keys) == len(options)  # each a different grasp, roll or IK branch

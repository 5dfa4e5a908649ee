"""A detour shares its straight path's line tests; the oracle skips the detours of blocked lines."""

from __future__ import annotations

import numpy as np

from maniskill_recon.bench.oracle import same_answer
from maniskill_recon.model import Configuration, Move
from maniskill_recon.motion.arm_geometry import chain_collides
from maniskill_recon.motion.handling import L, _collides, _paths, dense_line, plan_handling, pose_matrix
from maniskill_recon.motion.oracle import CANONICAL_BASE, CarryOracle, _Branch, _codes
from maniskill_recon.motion.surface_map import face_frame


def _branches() -> list[_Branch]:
    """The straight branches of one carry (a module beside cell 0 to a cell beside it)."""
    pick, place = face_frame((2, 0, 0), 4), face_frame((0, 2, 0), 4)
    T_pick, T_place = np.linalg.inv(CANONICAL_BASE) @ pick, np.linalg.inv(CANONICAL_BASE) @ place
    in_foot = np.linalg.inv(pick) @ pose_matrix((2, 0, 0), 0)
    source = (pick @ np.array([0.0, 0.0, -L / 2, 1.0]))[:3]
    return [_Branch(c, p, sw, in_foot, source) for c, p, sw in _paths(T_pick, T_place)]


def _tiers(br: _Branch) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """plan_handling's samples of ``br``: the coarse tier, then the dense one."""
    path = br.path
    retreat = dense_line(path.poses[0], path.poses[1], path.q_key[0], guide=path.retreat)
    dock = dense_line(path.poses[2], path.poses[3], path.q_key[2], guide=path.dock)
    coarse = (path.retreat, br.swing[:: max(1, len(br.swing) // 40)], path.dock)
    return [coarse, (retreat, br.swing, dock)]


def _direct_free(br: _Branch, tiers: list, cell: tuple[int, int, int]) -> bool:
    """plan_handling's test of ``br`` (both tiers) with ``cell`` as the only obstacle."""
    obstacle = np.array([cell], dtype=float) * L
    return not any(
        chain_collides(CANONICAL_BASE, qs[0], br.source[None]).any()
        or _collides(qs, CANONICAL_BASE, obstacle, br.in_foot)
        for qs in tiers
    )


def test_detours_share_the_lines_and_answer_like_the_direct_test():
    branches = _branches()
    assert branches
    cells = [(x, y, z) for x in range(-1, 4) for y in range(-1, 4) for z in range(0, 2)]
    cells = [c for c in cells if c not in ((2, 0, 0), (0, 2, 0))]
    compared = blocked_lines = 0
    for br in branches[:2]:
        for d in br.detours():
            assert d.lines(0)[1] is br.lines(0)[1]  # one test of the lines for the path and its detours
        samples = {id(d): _tiers(d) for d in br.detours()[:2]}
        for cell in cells:
            occ = frozenset(_codes(np.array([cell])).tolist())
            if br.lines_blocked(occ):
                blocked_lines += 1
                assert not any(d.free(occ) for d in br.detours())
            for d in br.detours()[:2]:
                assert d.free(occ) == _direct_free(d, samples[id(d)], cell), (cell, d.travel)
                compared += 1
    assert compared > 20 and blocked_lines > 0  # the pruning is exercised


def test_oracle_with_detours_agrees_where_the_lines_are_blocked():
    """Positive control of the pruning: a module on the straight lines of the only candidates
    (the module beside the core to the next cell, a third module beside the target) and the
    oracle still gives plan_handling's answer, detour or refusal."""
    for extra in ((1, 1, 0), (0, 1, 0), (1, -1, 0)):
        config = Configuration.from_modules(
            [(0, "core", (0, 0, 0), 0), (1, "a", (1, 0, 0), 0), (2, "b", extra, 0)]
        )
        move = Move.make(1, 0, 1, 0)
        if config.illegal_reason(move) is not None:
            continue
        try:
            direct = plan_handling(config, move)
        except ValueError as err:
            direct = str(err)
        try:
            got = CarryOracle().plan(config, move)
        except ValueError as err:
            got = str(err)
        assert same_answer(direct, got), extra

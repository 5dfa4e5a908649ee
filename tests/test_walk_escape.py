"""The swing planner's escape from a stretched start (:mod:`maniskill_recon.motion.walk_escape`).

The fixture holds the two walks of the arm_planning leaderboard (scramble16, arm_aware) that
stopped with ``walking: no collision-free step from surface node ...``: each task, the moves of
its plan executed before that walk, and the arm's joints at the step where it stopped (rooted at
that node's canonical foothold frame, as a planned walk leaves it). At both the arm lies stretched
along the structure and foot_b cannot be lifted along its face normal.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from maniskill_recon.kinematics import fk, ik
from maniskill_recon.model import Configuration
from maniskill_recon.model.files import plan_from_dict, task_from_dict
from maniskill_recon.motion import chain_collides, swing_plan, walking
from maniskill_recon.motion.handling import L, _inv
from maniskill_recon.motion.joint_planner import EDGE_STEP_RAD, edge_free
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.swing_plan import WalkError, free_lift, lift
from maniskill_recon.motion.walk_escape import ESCAPE_RISE_M, escape_posture, plate_rise
from maniskill_recon.motion.walk_model import ArmModel
from maniskill_recon.motion.walking import ArmState, account, walk

CASES = json.loads((Path(__file__).parent / "data" / "walk_escape_cases.json").read_text())["cases"]
NAMES = [c["name"] for c in CASES]


@cache
def _case(name: str) -> tuple[Configuration, SurfaceMap, ArmState, list[int]]:
    """The configuration the walk starts in, its surface map, the arm at the stuck step and that
    step's ``[from, to]`` surface nodes."""
    case = next(c for c in CASES if c["name"] == name)
    config = task_from_dict(case["task"]).initial
    for move in plan_from_dict(case["plan"]).moves:
        config = config.apply(move)
    smap = SurfaceMap.build(config)
    a, b = case["step"]
    return config, smap, ArmState(smap.foothold(a, 0), np.array(case["q"])), [a, b]


def _ends(smap: SurfaceMap, state: ArmState, b: int, cubes: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """The landings a walk's step onto node ``b`` considers (as :func:`walk` builds them)."""
    return [
        (r, q)
        for r in range(4)
        for q in ik(_inv(state.root) @ smap.foothold(b, r), tol=state.reach_tol)
        if not chain_collides(state.root, q, cubes)
    ]


@pytest.mark.parametrize("name", NAMES)
def test_the_stretched_start_has_no_free_lift(name: str) -> None:
    """What makes the RRT stage skip these steps: foot_b cannot be lifted off its face."""
    config, smap, state, (_, b) = _case(name)
    cubes = np.asarray(config.cells, dtype=float) * L
    for _, q1 in _ends(smap, state, b, cubes):
        model = ArmModel.for_swing(state.root, cubes, [state.q, q1])
        assert free_lift(state.q, model.collides) is None


@pytest.mark.parametrize("name", NAMES)
def test_the_stuck_step_is_walked_through_an_escape(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    config, smap, state, step = _case(name)
    # the step itself, with no detour to fall back on (where these walks had spent theirs)
    monkeypatch.setattr(walking, "MAX_DETOURS", 0)
    swings: list[swing_plan.Swing] = []

    def accounted(
        stats: dict, root: np.ndarray, cubes: np.ndarray, swing: swing_plan.Swing, physics: None
    ) -> None:
        swings.append(swing)
        account(stats, root, cubes, swing, physics)

    monkeypatch.setattr(walking, "account", accounted)
    end, stats = walk(config, smap, step, state)
    assert stats["steps"] == 1 and stats["nodes"] == step
    assert stats["collision_samples"] == 0 and stats["self_collision_samples"] == 0
    # rooted on the foothold it stepped onto (planned: exactly its canonical frame)
    assert np.array_equal(end.root, smap.foothold(step[1], 0))
    # the swing really is an escape: leaves the face without a lift, foot_b's plate never below it
    (swing,) = swings
    kind, start, _ = swing.parts[0]
    assert kind == "line" and len(start) == 1 and np.array_equal(start[0], state.q)  # no lift line
    e = swing.parts[1][1][1]  # the first quintic's end: the escape posture
    k = int(np.flatnonzero(np.abs(swing.samples - e).max(axis=1) < 1e-9)[0])
    assert plate_rise(state.q, swing.samples[1 : k + 1]).min() >= -1e-9
    assert plate_rise(state.q, e[None])[0] >= ESCAPE_RISE_M
    # and lands: foot_b at the foothold it stepped onto
    F = state.root @ fk(swing.samples[-1])
    assert min(float(np.abs(F - smap.foothold(step[1], r)).max()) for r in range(4)) < 1e-9

    # the positive control: without the escape stage the same walk stops there
    monkeypatch.setattr(swing_plan, "escape_vias", lambda *args, **kwargs: None)
    with pytest.raises(WalkError, match=f"no collision-free step from surface node {step[0]}$"):
        walk(config, smap, step, state)


def test_plate_rise_measures_the_lift_off_the_face() -> None:
    q = np.array([0.3, -0.8, -1.4, -0.9, 0.2])
    up = lift(q, L / 5)
    assert len(up) > 1
    assert plate_rise(q, q[None])[0] == pytest.approx(0.0, abs=1e-12)
    assert plate_rise(q, up[-1:])[0] == pytest.approx(L / 5, abs=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_no_escape_into_the_face(name: str) -> None:
    """The line towards the upright arm raises foot_b off its face; the mirrored line, away from
    the upright arm, presses the plate into the face at once: no escape there."""
    config, smap, state, (_, b) = _case(name)
    cubes = np.asarray(config.cells, dtype=float) * L
    q1 = _ends(smap, state, b, cubes)[0][1]
    model = ArmModel.for_swing(state.root, cubes, [state.q, q1])
    upright = swing_plan._upright(state.q)
    assert escape_posture(model, state.q, upright) is not None
    mirrored = 2.0 * state.q - upright
    assert plate_rise(state.q, (state.q + 0.02 * (mirrored - state.q))[None])[0] < 0.0
    assert escape_posture(model, state.q, mirrored) is None


def test_a_finer_edge_step_finds_what_the_default_step_misses() -> None:
    """``step_rad``: a thin wall between two of the default step's checks."""

    def thin_wall(qs: np.ndarray) -> bool:
        return bool((np.abs(qs[:, 0] - 0.51) < 0.003).any())

    a, b = np.zeros(2), np.array([1.0, 0.0])
    assert edge_free(thin_wall, a, b)  # checks at 0.50 and 0.52
    assert not edge_free(thin_wall, a, b, step_rad=EDGE_STEP_RAD / 4)

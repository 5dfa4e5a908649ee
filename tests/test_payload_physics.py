"""The carried module as a dynamic body in physics: latch, docking error measured before the latch
to the structure, contacts by class with positive controls, and tracking enforced."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from maniskill_recon.assets import bundled_task, default_task, module_mass
from maniskill_recon.kinematics import MODULE_EDGE_M, ik

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")
L = MODULE_EDGE_M


@pytest.fixture()
def env():
    from maniskill_recon.sim.episodes import make_env

    e = make_env("SpacecraftHandling-v1", None)
    e.reset(seed=0)
    yield e
    e.close()


def _grasp(env) -> np.ndarray:
    """Play the scripted approach until the latch; returns the remaining scripted targets."""
    u = env.unwrapped
    targets = u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True)
    for k, a in enumerate(targets.astype(np.float32)):
        _, _, _, _, info = env.step(a)
        if bool(info["is_grasped"][0]):
            return targets[k + 1 :]
    raise AssertionError("the scripted approach never latched")


def test_payload_is_a_dynamic_body_of_its_type_mass(env) -> None:
    u = env.unwrapped
    body = u.carried._bodies[0]
    mtype = u.task.initial.types[u.setup.module_index]
    mass, inertia = module_mass(mtype)
    assert body.mass == pytest.approx(mass) and np.allclose(body.inertia, inertia)
    assert body.kinematic  # part of the structure until grasped
    rest = _grasp(env)
    assert not body.kinematic and u._drive is not None
    # the arm moves it: a few steps of the retreat carry it away from its cell
    p0 = u.carried.pose.p[0].numpy().copy()
    for a in rest[:40].astype(np.float32):
        env.step(a)
    assert np.linalg.norm(u.carried.pose.p[0].numpy() - p0) > 0.01


def test_dock_error_is_measured_before_the_latch_and_matches_the_poses(env) -> None:
    u = env.unwrapped
    targets = u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True)
    info = None
    for a in targets.astype(np.float32):
        _, _, terminated, _, info = env.step(a)
        if bool(terminated[0]):
            break
    assert bool(info["success"][0]) and bool(info["is_docked"][0])
    err = float(info["dock_pos_error"][0])
    ang = float(info["dock_angle_error"][0])
    # measured, not zero by construction, within the tolerance
    assert 0.0 < err <= u.SUCCESS_POS_TOL and 0.0 < ang <= u.SUCCESS_ANGLE_TOL
    # the module stays where the arm left it (no snap): its pose gives the same error
    T = u.carried.pose.to_transformation_matrix()[0].numpy().astype(float)
    assert np.linalg.norm(T[:3, 3] - u.setup.goal_pose[:3, 3]) == pytest.approx(err, abs=1e-6)
    c = (np.trace(u.setup.goal_pose[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0
    assert math.acos(min(1.0, c)) == pytest.approx(ang, abs=2e-3)
    assert u.carried._bodies[0].kinematic and u._drive is None  # latched to the structure


def test_a_carry_driven_into_a_neighbour_registers_carried_structure_contacts(env) -> None:
    """Positive control: right after the grasp the base roll joint turns the whole arm by
    +-0.08 rad, sweeping the module sideways into its flush neighbours: carried_structure
    contacts with impulse, and the move fails on tracking."""
    from maniskill_recon.sim.tracking import motion_error, track

    u = env.unwrapped
    _grasp(env)
    cfg, i = u.task.initial, u.setup.module_index
    q = u.agent.robot.get_qpos()[0].numpy().astype(float)
    turn = np.array([0.08, 0.0, 0.0, 0.0, 0.0])
    line = np.concatenate([np.linspace(q, q + turn, 30), np.linspace(q + turn, q - turn, 60)])
    targets = np.hstack([line, np.zeros_like(line)])
    res = track(env, targets, None, lambda _: (f"module_{cfg.ids[i]}", False, {}), until_success=False)
    hit = res["contacts"]["carried_structure"]
    assert hit["steps"] > 0 and hit["max_impulse"] > 0.0
    assert res["unexpected_contact_steps"] >= hit["steps"]
    why = motion_error(res)
    assert why is not None and why.startswith("unexpected contact: contacts.carried_structure in")


def test_links_driven_into_the_structure_register_link_or_foot_contacts() -> None:
    """Positive control for the arm's own classes: foot_b sent into a structure module."""
    from maniskill_recon.sim.episodes import make_env
    from maniskill_recon.sim.tracking import track

    task = default_task()
    e = make_env("SpacecraftWalkStep-v1", None, task=task)
    try:
        e.reset(seed=0)
        u = e.unwrapped
        cells = np.array(task.initial.cells, dtype=float) * L
        q0 = u.agent.robot.get_qpos()[0].numpy().astype(float)
        # a pose of foot_b at the centre of a module it can reach
        goal = None
        for c in cells:
            T = np.eye(4)
            T[:3, :3] = u.base_pose[:3, :3]
            T[:3, 3] = c
            sols = ik(np.linalg.inv(u.base_pose) @ T)
            if len(sols):
                goal = sols[int(np.argmin(np.abs(sols - q0).sum(axis=1)))]
                break
        assert goal is not None
        line = np.linspace(q0, goal, 120)
        targets = np.hstack([line, np.zeros_like(line)])
        res = track(e, targets, None, lambda _: (None, False, {}), until_success=False)
        arm = res["contacts"]["link_structure"]["steps"] + res["contacts"]["foot_structure"]["steps"]
        assert arm > 0 and res["unexpected_contact_steps"] > 0
    finally:
        e.close()


def test_a_tracking_violation_stops_the_run_and_keeps_its_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from maniskill_recon.planners import plan
    from maniskill_recon.sim import execute, tracking

    monkeypatch.setattr(tracking, "PATH_TOL_MM", 0.1)  # tighter than any real PD loop tracks
    task = bundled_task("example-L4")
    p = plan(task, "best").plan
    report = tmp_path / "r.json"
    out = execute.execute_plan(task, p, report=report)
    assert not out["success"] and out["failed_move"] == 0
    assert out["reason"].startswith("tracking: foot_b left its planned path by"), out["reason"]
    saved = json.loads(report.read_text())
    assert saved["reason"] == out["reason"] and saved["moves"][0]["max_path_deviation_mm"] > 0.1

"""The free-floating spacecraft (``bus="free"``): one articulation rooted at the structure, momentum
conserved (with a positive control: the world-fixed structure does not conserve it), the bus
moved by the arm, docking measured in the bus frame, contacts on the bus named by module."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest

from maniskill_recon.assets import module_mass
from maniskill_recon.kinematics import MODULE_EDGE_M

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")
L = MODULE_EDGE_M


def test_bus_body_mass_properties_are_the_welded_cubes() -> None:
    from maniskill_recon.sim.bus import BusBody

    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, 3] = (L, 0.0, 0.0)
    body = BusBody.of([("module_0", "core", T0), ("module_1", "structure", T1)])
    (m0, i0), (m1, i1) = module_mass("core"), module_mass("structure")
    assert body.mass == pytest.approx(m0 + m1)
    com = m1 * L / (m0 + m1)
    assert np.allclose(body.com, (com, 0.0, 0.0))
    # parallel axes: about x only the cubes' own inertia; about y and z the offsets too
    offsets = m0 * com**2 + m1 * (L - com) ** 2
    assert np.allclose(np.diag(body.inertia), (i0 + i1, i0 + i1 + offsets, i0 + i1 + offsets))
    frame, moments = body.principal()
    R = frame.to_transformation_matrix()[:3, :3]
    assert np.allclose(R @ np.diag(moments) @ R.T, body.inertia, atol=1e-4)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)


def _walk_step(bus: str):
    from maniskill_recon.assets import default_task
    from maniskill_recon.kinematics import ik
    from maniskill_recon.motion.swing_plan import plan_swing
    from maniskill_recon.sim.episodes import make_env
    from maniskill_recon.sim.tracking import track
    from maniskill_recon.sim.walk_env import default_step

    task = default_task()
    base, q0, foothold = default_step(task)
    q1 = ik(np.linalg.inv(base) @ foothold)[0]
    _, _, swing = plan_swing(base, q0, [(0, q1)], np.asarray(task.initial.cells, float) * L, land=True)
    env = make_env(
        "SpacecraftWalkStep-v1", None, task=task, base_pose=base, init_qpos=q0, foothold=foothold, bus=bus
    )
    try:
        u = env.unwrapped
        env.reset(seed=0)
        res = track(env, swing.targets(1.0 / u.CONTROL_FREQ), None, lambda e: (None, False, {}), False)
        totals = u.momentum()
    finally:
        env.close()
    return res, totals


def test_a_free_bus_conserves_momentum_and_is_pushed_by_the_arm() -> None:
    res, (total, peak) = _walk_step("free")
    assert bool(res["info"]["success"][0])  # the foot lands, measured in the bus frame
    assert res["peak_link_momentum"] > 0.1  # the arm moved
    assert res["momentum_ratio"] < 1e-4
    T = np.asarray(res["bus_pose"])
    assert np.linalg.norm(T[:3, 3]) > 1e-4  # the spacecraft moved under the arm
    assert np.abs(res["bus_twist"]).max() > 0.0


def test_the_momentum_check_fails_on_the_world_fixed_structure() -> None:
    """Positive control: on the world-fixed structure the arm pushes against the world, and the
    same check, stepped alongside, reports the momentum it gains and loses."""
    from maniskill_recon.assets import default_task
    from maniskill_recon.kinematics import ik
    from maniskill_recon.motion.swing_plan import plan_swing
    from maniskill_recon.sim.episodes import make_env
    from maniskill_recon.sim.tracking import _Momentum
    from maniskill_recon.sim.walk_env import default_step

    task = default_task()
    base, q0, foothold = default_step(task)
    q1 = ik(np.linalg.inv(base) @ foothold)[0]
    _, _, swing = plan_swing(base, q0, [(0, q1)], np.asarray(task.initial.cells, float) * L, land=True)
    env = make_env("SpacecraftWalkStep-v1", None, task=task, base_pose=base, init_qpos=q0, foothold=foothold)
    try:
        u = env.unwrapped
        env.reset(seed=0)
        check = _Momentum()
        for a in swing.targets(1.0 / u.CONTROL_FREQ)[:80].astype(np.float32):
            env.step(a)
            check.add(*u.momentum())
    finally:
        env.close()
    assert check.summary()["momentum_ratio"] > 0.1


def test_a_free_bus_carry_docks_in_the_bus_frame_and_moves_the_bus() -> None:
    from maniskill_recon.assets import default_task
    from maniskill_recon.motion.oracle import ORACLE
    from maniskill_recon.sim.bus import BusTracker
    from maniskill_recon.sim.episodes import run_carry
    from maniskill_recon.sim.task_setup import best_first_move

    task = default_task()
    setup = ORACLE.plan(task.initial, best_first_move(task))
    bus = BusTracker("free", centroid=np.asarray(task.initial.cells, float).mean(axis=0) * L)
    res = run_carry(task, task.initial, setup, None, bus=bus)
    assert res["docked"] and res["unexpected_contact_steps"] == 0
    assert 0.0 < res["dock_pos_error_mm"] <= 2.0
    assert len(bus.history) == 2  # the approach, then the carry with the module held
    drift, turn = bus.drift()
    assert drift > 1.0 and turn > 0.1  # a 45 kg module swung around a 775 kg bus turns it
    assert res["momentum_ratio"] < 3e-4
    # the held module carries far more momentum than any link: the drift against it is smaller
    assert res["peak_body_momentum"] > 10.0 * res["peak_link_momentum"]
    assert res["body_momentum_ratio"] <= res["momentum_ratio"]  # each episode's body peak >= link peak
    assert res["body_momentum_ratio"] < 1e-4
    assert max(c["body_momentum_ratio"] for _, c in bus.history) == bus.summary()["body_momentum_ratio"] > 0.0
    # the module's reported pose is in the final bus frame: its error there is the dock error
    n = setup.module_index
    assert np.linalg.norm(res["poses"][n][:3, 3] - setup.goal_pose[:3, 3]) * 1e3 == pytest.approx(
        res["dock_pos_error_mm"], abs=0.05
    )
    # the bus frame is not the world frame any more
    assert np.linalg.norm(bus.pose[:3, 3]) > 1e-3


def test_a_contact_on_the_bus_is_named_by_its_module() -> None:
    from maniskill_recon import contacts

    class Point:
        def __init__(self, p):
            self.position, self.impulse = np.asarray(p, dtype=float), np.array([0.0, 0.0, 1.0])

    class Body:
        def __init__(self, name):
            self.entity = type("E", (), {"name": name})()

    class Contact:
        def __init__(self, a, b, p):
            self.bodies, self.points = (Body(a), Body(b)), [Point(p)]

    scene = type("S", (), {})()
    scene.px = type("P", (), {"get_contacts": lambda self: [Contact("scene-0_bus", "link2", (1.0, 0, 0))]})()
    out = contacts.step_contacts(scene, module_at=lambda p: "module_7" if p[0] > 0.5 else "module_1")
    assert out["link_structure"][1] > 0.0
    hit = contacts.step_contacts(scene, feet_on={"foot_a": {"module_7"}}, module_at=lambda p: "module_7")
    assert hit["link_structure"][1] > 0.0  # a link is never expected on the structure
    with pytest.raises(ValueError, match="module_at"):
        contacts.step_contacts(scene)


def test_a_free_bus_needs_simulated_walking() -> None:
    from maniskill_recon.assets import bundled_task
    from maniskill_recon.model import Plan
    from maniskill_recon.sim.execute import execute_plan

    task = bundled_task("example-L4")
    with pytest.raises(ValueError, match="walking='physical'"):
        execute_plan(task, Plan([]), walking="kinematic", bus="free")
    with pytest.raises(ValueError, match="bus must be"):
        execute_plan(task, Plan([]), bus="floating")

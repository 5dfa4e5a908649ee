"""Tests of the SAPIEN/ManiSkill simulation: walker5 agent, module meshes, SpacecraftHandling-v1.

Everything runs on the CPU (physx_cpu, and the CPU Vulkan device for the one camera test, which is
skipped where no rendering device exists). The envs are module-scoped: building one costs about a
second, planning the default task's first move (cached per process) a few more.
"""

from __future__ import annotations

import importlib.util
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.agents.registration import REGISTERED_AGENTS
from mani_skill.utils.structs import Pose

import maniskill_recon.sim  # noqa: F401  (registers walker5 and SpacecraftHandling-v1)
from maniskill_recon.assets import ASSETS_DIR, default_task
from maniskill_recon.kinematics import JOINT_LIMITS_RAD, MODULE_EDGE_M, fk, ik
from maniskill_recon.model import Move
from maniskill_recon.model.orientation import DIRECTION_VECTORS, ROTATION_FACES, ROTATION_MATRICES
from maniskill_recon.sim import SpacecraftHandlingEnv, plan_handling

# SAPIEN's Vulkan loader wants a runtime dir; the first env of this module is made after this line.
os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2

L = MODULE_EDGE_M
IDENTITY_FACES = ("+x", "+y", "-x", "-y", "+z", "-z")
MODULE_DIR = ASSETS_DIR / "modules"
ENV_ID = "SpacecraftHandling-v1"


def make_env(**kwargs: Any) -> gym.Env:
    kwargs.setdefault("obs_mode", "state")
    return gym.make(ENV_ID, render_backend="cpu", **kwargs)


@pytest.fixture(scope="module")
def env() -> Iterator[gym.Env]:
    e = make_env(control_mode="pd_joint_pos")
    yield e
    e.close()


def raw_poses(actors: list) -> torch.Tensor:
    return torch.cat([a.pose.raw_pose for a in actors])


def matrix(pose: Pose) -> np.ndarray:
    return pose.to_transformation_matrix()[0].cpu().numpy().astype(float)


def lattice_poses(env: SpacecraftHandlingEnv) -> tuple[np.ndarray, np.ndarray]:
    """Expected centres ``(N, 3)`` and rotations ``(N, 3, 3)`` of the initial configuration."""
    cfg = env.task.initial
    return np.array(cfg.cells, dtype=float) * L, ROTATION_MATRICES[list(cfg.orientations)].astype(float)


# -- module meshes --------------------------------------------------------------------------------
def load_generator() -> Any:
    """``assets/modules/make_modules.py``, imported by path (it is a script, not a package module)."""
    spec = importlib.util.spec_from_file_location("make_modules", MODULE_DIR / "make_modules.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_module_meshes_committed_inside_envelope_and_small() -> None:
    trimesh = pytest.importorskip("trimesh")
    gen = load_generator()
    files = sorted(MODULE_DIR.glob("module_*.glb"))
    assert {f.name for f in files} == {f"module_{t}.glb" for t in gen.MODULE_TYPES}
    assert sum(f.stat().st_size for f in files) < 2 * 1024 * 1024
    for f in files:
        bounds = trimesh.load(f).bounds
        assert np.all(bounds >= -L / 2 - 1e-9) and np.all(bounds <= L / 2 + 1e-9), f.name


def test_committed_meshes_are_generator_output(tmp_path: Path) -> None:
    gen = load_generator()
    gen.main(["--out", str(tmp_path)])
    for t in gen.MODULE_TYPES:
        name = f"module_{t}.glb"
        assert (tmp_path / name).read_bytes() == (MODULE_DIR / name).read_bytes(), name


# -- agent ----------------------------------------------------------------------------------------
def test_agent_registered_with_controllers(env: gym.Env) -> None:
    assert "walker5" in REGISTERED_AGENTS
    agent = env.unwrapped.agent
    assert agent.uid == "walker5" and agent.robot.dof[0] == 5
    assert {"pd_joint_pos", "pd_joint_delta_pos"} <= set(agent.supported_control_modes)
    np.testing.assert_array_equal(agent.keyframes["rest"].qpos, np.zeros(5))


def test_agent_foot_b_pose_matches_closed_form_fk(env: gym.Env) -> None:
    u: SpacecraftHandlingEnv = env.unwrapped
    rng = np.random.default_rng(0)
    lo, hi = np.array(JOINT_LIMITS_RAD).T
    for _ in range(20):
        q = rng.uniform(lo, hi)
        u.agent.robot.set_qpos(torch.tensor(q, dtype=torch.float32)[None])
        rel = np.linalg.inv(matrix(u.agent.foot_a.pose)) @ matrix(u.agent.foot_b.pose)
        np.testing.assert_allclose(rel, fk(q.astype(np.float32)), atol=1e-5)
    env.reset(seed=0)


# -- environment ----------------------------------------------------------------------------------
def test_setup_is_consistent_with_the_lattice_model(env: gym.Env) -> None:
    u: SpacecraftHandlingEnv = env.unwrapped
    s = u.setup
    cfg, after = u.task.initial, u.task.initial.apply(s.move)
    i = s.module_index
    np.testing.assert_allclose(s.goal_pose[:3, 3], np.array(after.cells[i]) * L)
    np.testing.assert_allclose(s.goal_pose[:3, :3], ROTATION_MATRICES[after.orientations[i]])
    # foot_a stands on a face that is free before and after the move, z along its normal.
    p = cfg.ids.index(s.base[0])
    normal = DIRECTION_VECTORS[ROTATION_FACES[cfg.orientations[p]][s.base[1]]]
    free_cell = tuple(int(c) for c in np.array(cfg.cells[p]) + normal)
    assert p != i and free_cell not in cfg.cells and free_cell not in after.cells
    np.testing.assert_allclose(s.base_pose[:3, 2], normal)
    np.testing.assert_allclose(s.base_pose[:3, 3], (np.array(cfg.cells[p]) + normal / 2) * L)
    # The planned path docks foot_b on the grasp face at the pick and carries the module onto its goal.
    pick = s.base_pose @ s.path.poses[0]
    np.testing.assert_allclose(pick, s.grasp_frames[s.roll], atol=1e-9)
    place = s.base_pose @ fk(s.path.q_key[3]) @ s.module_in_foot[s.roll]
    np.testing.assert_allclose(place, s.goal_pose, atol=1e-9)


def test_plan_handling_respects_and_checks_the_base_face(env: gym.Env) -> None:
    u: SpacecraftHandlingEnv = env.unwrapped
    cfg, s = u.task.initial, u.setup
    assert plan_handling(cfg, s.move, base_face=s.base).base == s.base
    with pytest.raises(ValueError, match="base face"):
        plan_handling(cfg, s.move, base_face=(0, 4))  # module 0's +z face is covered by module 8
    with pytest.raises(ValueError):
        plan_handling(cfg, Move.make(0, 1, 0, 0))  # the anchor never moves


def test_plan_handling_refuses_a_move_no_single_base_serves() -> None:
    # After module 1 went under module 0, module 2 ((2, 0, 0)) cannot reach (0, -2, 0) from any one
    # face without the arm hitting something: the arm would have to walk first.
    cfg = default_task().initial.apply(Move(1, 0, 3, IDENTITY_FACES))
    with pytest.raises(ValueError, match="no base face"):
        plan_handling(cfg, Move(2, 1, 3, IDENTITY_FACES))


def test_compose_raw_poses_equals_maniskill_pose_product() -> None:
    from maniskill_recon.sim.handling_env import compose_raw_poses

    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(6, 7, generator=g), torch.randn(6, 7, generator=g)
    a[:, 3:] /= a[:, 3:].norm(dim=-1, keepdim=True)
    b[:, 3:] /= b[:, 3:].norm(dim=-1, keepdim=True)
    ref, out = (Pose.create(a) * Pose.create(b)).raw_pose, compose_raw_poses(a, b)
    assert torch.allclose(out[:, :3], ref[:, :3], atol=1e-5)
    sign = torch.sign((out[:, 3:] * ref[:, 3:]).sum(-1, keepdim=True))  # q and -q are one rotation
    assert torch.allclose(sign * out[:, 3:], ref[:, 3:], atol=1e-5)


def test_walk_step_env_docks_foot_b_on_the_foothold() -> None:
    from maniskill_recon.motion.swing_plan import plan_swing

    env = gym.make("SpacecraftWalkStep-v1", robot_init_qpos_noise=0.0, control_mode="pd_joint_pos_vel")
    try:
        u = env.unwrapped
        env.reset(seed=0)
        assert not bool(u.evaluate()["success"][0])  # the default step starts on another face
        cubes = np.asarray(default_task().initial.cells, dtype=float) * MODULE_EDGE_M
        ends = [(0, q) for q in ik(np.linalg.inv(u.base_pose) @ u.foothold)]
        hits, q_end, swing = plan_swing(u.base_pose, u.init_qpos, ends, cubes, land=True)
        assert hits == 0
        np.testing.assert_allclose(u.base_pose @ fk(q_end), u.foothold, atol=1e-9)
        for a in swing.targets(1.0 / u.CONTROL_FREQ).astype(np.float32):
            _, reward, _, _, info = env.step(a)
        assert bool(info["success"][0]) and float(info["foot_to_target_dist"][0]) < 1e-3
        assert float(reward[0]) == 1.0  # the (default) normalised dense reward at success
    finally:
        env.close()


def test_reset_and_zero_actions_leave_the_structure_in_place() -> None:
    e = make_env(control_mode="pd_joint_delta_pos")
    try:
        u: SpacecraftHandlingEnv = e.unwrapped
        obs, _ = e.reset(seed=1)
        assert obs.shape[0] == 1 and torch.isfinite(obs).all()
        before = raw_poses(u.modules).clone()
        centres, rotations = lattice_poses(u)
        foot_a0, foot_b0 = matrix(u.agent.foot_a.pose), matrix(u.agent.foot_b.pose)
        for _ in range(40):
            obs, reward, terminated, truncated, info = e.step(np.zeros(5, dtype=np.float32))
        assert not bool(terminated[0]) and torch.isfinite(reward).all()
        assert torch.equal(raw_poses(u.modules), before)  # kinematic: bit-for-bit unchanged
        for n, actor in enumerate(u.modules):
            T = matrix(actor.pose)
            np.testing.assert_allclose(T[:3, 3], centres[n], atol=1e-7)
            np.testing.assert_allclose(T[:3, :3], rotations[n], atol=1e-6)
        np.testing.assert_array_equal(matrix(u.agent.foot_a.pose), foot_a0)
        np.testing.assert_allclose(matrix(u.agent.foot_b.pose), foot_b0, atol=1e-4)  # a held pose
        np.testing.assert_allclose(foot_a0, u.setup.base_pose, atol=1e-6)
    finally:
        e.close()


def test_evaluate_false_at_reset_true_at_the_target_pose(env: gym.Env) -> None:
    u: SpacecraftHandlingEnv = env.unwrapped
    env.reset(seed=2)
    assert not bool(u.evaluate()["success"][0])
    goal = torch.tensor(np.concatenate([u.goal_marker.pose.p[0], u.goal_marker.pose.q[0]]))[None]
    u.carried.set_pose(Pose.create(goal))
    info = u.evaluate()
    # at the goal but not docked there by the arm: no success (it is the arm's docking that counts)
    assert float(info["module_to_goal_dist"][0]) < 1e-6 and not bool(info["success"][0])
    assert math.isnan(float(info["dock_pos_error"][0]))
    # Just outside the tolerances: 3 mm off, or turned by 1 degree about the lattice z axis.
    u.carried.set_pose(Pose.create_from_pq(goal[:, :3] + torch.tensor([0.0, 0.003, 0.0]), goal[:, 3:]))
    assert abs(float(u.evaluate()["module_to_goal_dist"][0]) - 0.003) < 1e-6
    half = math.radians(1.0) / 2
    turn = Pose.create_from_pq(torch.zeros(1, 3), torch.tensor([[math.cos(half), 0.0, 0.0, math.sin(half)]]))
    u.carried.set_pose(Pose.create_from_pq(goal[:, :3], (turn * Pose.create(goal)).q))
    info = u.evaluate()
    assert not bool(info["success"][0]) and abs(float(info["module_to_goal_angle"][0]) - 2 * half) < 1e-4
    env.reset(seed=2)


def max_contact_impulse(env: SpacecraftHandlingEnv) -> float:
    """Largest impulse of a contact with an arm link (the carried module sliding along its
    neighbours on its retreat and dock lines is expected, and counted in the execution report)."""
    impulses = [
        float(np.linalg.norm(p.impulse))
        for c in env.scene.px.get_contacts()
        if any(b.entity.name.startswith(("link", "foot")) for b in c.bodies)
        for p in c.points
    ]
    return max(impulses, default=0.0)


@pytest.mark.parametrize("control_mode", ["pd_joint_pos", "pd_joint_pos_vel"])
def test_scripted_handling_grasps_carries_and_docks(env: gym.Env, control_mode: str) -> None:
    e = env if control_mode == "pd_joint_pos" else make_env(control_mode=control_mode)
    u: SpacecraftHandlingEnv = e.unwrapped
    e.reset(seed=3)
    others = [a for a in u.modules if a is not u.carried]
    before = raw_poses(others).clone()
    grasped, rewards, impulse = False, [], 0.0
    for a in u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=control_mode == "pd_joint_pos_vel"):
        _, reward, terminated, _, info = e.step(a.astype(np.float32))
        grasped |= bool(info["is_grasped"][0])
        rewards.append(float(reward[0]))
        impulse = max(impulse, max_contact_impulse(u))
        if terminated[0]:
            break
    assert grasped and bool(info["success"][0]) and bool(info["is_docked"][0])
    # released where the arm left it (no snap): a measured, non-zero error within tolerance
    err = float(info["module_to_goal_dist"][0])
    assert 0.0 < err <= u.SUCCESS_POS_TOL and err == pytest.approx(float(info["dock_pos_error"][0]), abs=1e-6)
    assert torch.equal(raw_poses(others), before)
    assert impulse == 0.0  # no arm link touches anything on the planned path
    assert rewards[-1] == pytest.approx(1.0) and max(rewards[:-1]) < 1.0  # normalised dense reward
    if e is not env:
        e.close()


def test_sensor_camera_frame() -> None:
    e = make_env(obs_mode="rgb")
    try:
        if not e.unwrapped.scene.can_render():
            pytest.skip("no rendering device")
        obs, _ = e.reset(seed=0)
        rgb = obs["sensor_data"]["base_camera"]["rgb"]
        assert tuple(rgb.shape) == (1, 128, 128, 3) and rgb.dtype == torch.uint8
        colours = torch.unique(rgb.reshape(-1, 3), dim=0)
        assert len(colours) > 20  # structure and arm on the black background, not one flat colour
    finally:
        e.close()


def test_default_task_is_the_bundled_one(env: gym.Env) -> None:
    assert env.unwrapped.task == default_task()

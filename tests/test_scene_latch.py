"""``latch="scene"`` (the GPU's latch, run here on the CPU): both latches of the carried module are
drives made with the scene and switched on and off; against ``latch="grasp"`` (the drive created
at the grasp), with positive controls for what each latch holds."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")


@pytest.fixture(scope="module")
def envs():
    from maniskill_recon.sim.episodes import make_env

    made = {latch: make_env("SpacecraftHandling-v1", None, latch=latch) for latch in ("grasp", "scene")}
    yield made
    for e in made.values():
        e.close()


def _play(env, stop=None):
    """The scripted carry from a reset; stops when ``stop(info)`` holds (default: success).
    Returns (steps taken, last info, remaining targets)."""
    u = env.unwrapped
    env.reset(seed=0)
    targets = u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True).astype(np.float32)
    stop = stop or (lambda info: bool(info["success"][0]))
    for k, a in enumerate(targets):
        *_, info = env.step(a)
        if stop(info):
            return k + 1, info, targets[k + 1 :]
    raise AssertionError("the scripted carry never reached the stop condition")


def _position(u) -> np.ndarray:
    return u.carried.pose.p[0].numpy().astype(float).copy()


def _kick(env, target: np.ndarray, speed: float = 0.05, steps: int = 20) -> float:
    """The module's displacement (m) after a push of ``speed`` m/s out through its grasp face
    (free space: its other faces may have neighbours), the arm holding ``target``."""
    u = env.unwrapped
    p0 = _position(u)
    out = u.setup.grasp_frames[0][:3, 3] - p0
    v = speed * out / np.linalg.norm(out)
    u.carried.set_linear_velocity(torch.tensor(v[None], dtype=torch.float32))
    for _ in range(steps):
        env.step(target)
    return float(np.linalg.norm(_position(u) - p0))


def test_scene_latch_docks_like_the_latch_made_at_the_grasp(envs) -> None:
    runs = {}
    for latch, env in envs.items():
        u = env.unwrapped
        assert u.latch_mode == latch and u.dynamic_payload
        steps, info, _ = _play(env)
        runs[latch] = (steps, float(info["dock_pos_error"][0]), float(info["dock_angle_error"][0]))
    assert not envs["scene"].unwrapped.carried._bodies[0].kinematic  # dynamic throughout
    (s1, p1, a1), (s2, p2, a2) = runs["grasp"], runs["scene"]
    assert abs(s1 - s2) <= 5
    assert 0.0 < p2 <= envs["scene"].unwrapped.SUCCESS_POS_TOL
    assert abs(p1 - p2) < 5e-5 and abs(a1 - a2) < 1e-4  # within 0.05 mm, 0.006 deg


def test_the_structure_latch_holds_the_module_before_the_grasp(envs) -> None:
    env = envs["scene"]
    u = env.unwrapped
    env.reset(seed=0)
    hold = u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True).astype(np.float32)[0]
    assert _kick(env, hold) < 1e-3
    # positive control: with the structure's latch off the same push carries it away
    env.reset(seed=0)
    u._set_drive(u._structure_latch._objs[0], None)
    assert _kick(env, hold) > 0.02


def test_foot_latch_carries_the_module_and_switching_it_off_drops_it(envs) -> None:
    env = envs["scene"]
    u = env.unwrapped
    for off in (False, True):
        _, _, rest = _play(env, lambda info: bool(info["is_grasped"][0]))
        if off:  # positive control: foot_b's latch off, nothing holds the module
            u._set_drive(u._foot_latch._objs[0], None)
        p0 = _position(u)
        for a in rest[:40]:
            env.step(a)
        moved = float(np.linalg.norm(_position(u) - p0))
        assert (moved < 1e-3) if off else (moved > 0.01)


def test_after_the_dock_the_structure_latch_holds_it_where_it_docked(envs) -> None:
    env = envs["scene"]
    u = env.unwrapped
    _, info, rest = _play(env)
    err = float(info["dock_pos_error"][0])
    p = _position(u)
    assert np.linalg.norm(p - u.setup.goal_pose[:3, 3]) == pytest.approx(err, abs=1e-6)  # no snap
    np.testing.assert_allclose(u._structure_target[0, :3].numpy(), p, atol=1e-6)
    hold = rest[-1] if len(rest) else u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True)[-1]
    assert _kick(env, hold.astype(np.float32)) < 1e-3
    u._set_drive(u._structure_latch._objs[0], None)  # positive control: nothing holds it now
    assert _kick(env, hold.astype(np.float32)) > 0.02


def test_a_scene_latch_state_replays_after_the_grasp(envs) -> None:
    env = envs["scene"]
    u = env.unwrapped
    env.reset(seed=0)
    actions = u.scripted_actions()
    k = u.setup.latch_step(1.0 / u.CONTROL_FREQ) - 15
    for a in actions[:k]:
        env.step(a)
    state, flat = u.get_state_dict(), u.get_state()
    assert "structure_latch" in state["task"] and u.flat_state_dict() is None
    expected, *_ = env.step(actions[k])
    for a in actions[k + 1 : k + 40]:
        *_, info = env.step(a)
    assert bool(info["is_grasped"][0])
    for restore in (lambda: u.set_state_dict(state), lambda: u.set_state(flat)):
        restore()
        assert not bool(u.evaluate()["is_grasped"][0])
        got, *_ = env.step(actions[k])
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
    task = {key: v for key, v in state["task"].items() if key != "structure_latch"}
    before = u.get_state()  # a step after the saved state: the arm has moved since
    with pytest.raises(ValueError, match="no structure_latch"):
        u.set_state_dict({**state, "task": task})
    # refused before anything was restored: the bodies are where they were, not at the saved state
    torch.testing.assert_close(u.get_state(), before, rtol=0, atol=0, equal_nan=True)
    assert not torch.equal(before, flat)


def test_bad_latch_options_are_refused() -> None:
    from maniskill_recon.sim.episodes import make_env

    with pytest.raises(ValueError, match="latch must be one of auto, grasp, scene, kinematic, not 'drive'"):
        make_env("SpacecraftHandling-v1", None, latch="drive")
    with pytest.raises(ValueError, match="latch='scene' needs bus='fixed'"):
        make_env("SpacecraftHandling-v1", None, latch="scene", bus="free")


def test_the_kinematic_latch_is_opt_in_and_snaps_onto_the_goal() -> None:
    """``latch="kinematic"`` (scripted, not simulated): the module follows foot_b kinematically and
    is put exactly on its goal at the dock; ``"auto"`` never picks it."""
    from maniskill_recon.sim.episodes import make_env

    env = make_env("SpacecraftHandling-v1", None, latch="kinematic")
    try:
        u = env.unwrapped
        assert not u.dynamic_payload and u.carried._bodies[0].kinematic
        _play(env)
        np.testing.assert_allclose(_position(u), u.setup.goal_pose[:3, 3], atol=1e-6)
    finally:
        env.close()


def test_auto_resolves_on_the_backend_and_the_gpu_refuses_a_latch_made_at_the_grasp() -> None:
    from types import SimpleNamespace

    from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv

    def env(latch: str, backend: str) -> SimpleNamespace:
        return SimpleNamespace(latch=latch, backend=SimpleNamespace(sim_backend=backend))

    mode = SpacecraftHandlingEnv.latch_mode.fget
    assert mode(env("auto", "physx_cpu")) == "grasp" and mode(env("auto", "physx_cuda")) == "scene"
    assert mode(env("kinematic", "physx_cuda")) == "kinematic"
    gpu = SimpleNamespace(latch_mode="grasp", backend=SimpleNamespace(sim_backend="physx_cuda"))
    with pytest.raises(ValueError, match="latch='grasp' creates its drive at the grasp"):
        SpacecraftHandlingEnv._load_scene(gpu, {})

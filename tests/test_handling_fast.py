"""The per-step shortcuts of one env on the CPU (``SINGLE_ENV_SHORTCUTS``) give the tensor code's
values bit for bit: the same observations, rewards, states, latch and dock steps of a scripted
episode, the same joint-limit fail, and the same staged reward."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")


def _flat(x: object) -> np.ndarray:
    """A nested dict of tensors as one float64 vector (a fixed key order)."""
    if isinstance(x, dict):
        return np.concatenate([_flat(x[k]) for k in sorted(x)]) if x else np.zeros(0)
    return np.asarray(torch.as_tensor(x).double().reshape(-1))


def _play(env_id: str, seed: int, shortcuts: bool) -> dict[str, np.ndarray]:
    """Every step's observation, reward, info and full state of the scripted episode of ``seed``,
    in a fresh env with the shortcuts on or off."""
    from maniskill_recon.sim.demos import make_demo_env

    env = make_demo_env(env_id)
    try:
        u = env.unwrapped
        u.SINGLE_ENV_SHORTCUTS = shortcuts
        assert u._single_cpu is shortcuts
        env.reset(seed=seed)
        rows: dict[str, list[np.ndarray]] = dict(obs=[], reward=[], info=[], state=[])
        for a in u.scripted_actions():
            obs, rew, terminated, truncated, info = env.step(a)
            rows["obs"].append(_flat(obs))
            rows["reward"].append(_flat(rew))
            rows["info"].append(_flat({k: v for k, v in info.items() if k != "elapsed_steps"}))
            rows["state"].append(_flat(u.get_state_dict()))
            if bool(terminated[0]) or bool(truncated[0]):
                break
        out = {k: np.stack(v) for k, v in rows.items()}
        out["keys"] = np.array(sorted(k for k in info if k != "elapsed_steps"))
        return out
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ["SpacecraftHandling-v1", "SpacecraftWalkStep-v1"])
def test_a_scripted_episode_is_the_same_with_and_without_the_shortcuts(env_id: str) -> None:
    fast, slow = _play(env_id, 0, True), _play(env_id, 0, False)
    assert fast["keys"].tolist() == slow["keys"].tolist()
    assert len(fast["reward"]) == len(slow["reward"]) > 100
    for key in ("obs", "reward", "info", "state"):
        assert np.array_equal(fast[key], slow[key], equal_nan=True), key
    keys = fast["keys"].tolist()
    success = fast["info"][:, keys.index("success")]
    assert success[-1] == 1.0 and success[:-1].max() == 0.0  # it ends at the dock, and only there
    assert fast["info"][:, keys.index("fail")].max() == 0.0
    if env_id == "SpacecraftHandling-v1":
        grasped = fast["info"][:, keys.index("is_grasped")]
        assert 0 < int(np.argmax(grasped)) < len(grasped) - 1  # the latch happens mid-episode


def test_the_joint_limit_fail_is_the_tensor_expressions() -> None:
    from maniskill_recon.kinematics import JOINT_LIMITS_RAD
    from maniskill_recon.sim.demos import make_demo_env
    from maniskill_recon.sim.structure_env import JOINT_LIMIT_MARGIN_RAD

    env = make_demo_env("SpacecraftHandling-v1")
    try:
        u = env.unwrapped
        env.reset(seed=0)
        robot = u.agent.robot
        lo, hi = (torch.tensor(v, dtype=torch.float32) for v in zip(*JOINT_LIMITS_RAD, strict=True))
        m = JOINT_LIMIT_MARGIN_RAD
        seen = set()
        for j, push in ((1, 0.05), (1, -0.05), (2, 0.0), (3, -0.05)):
            q = robot.get_qpos().clone()
            at = hi[j] if push >= 0 else lo[j]
            q[0, j] = at
            robot.set_qpos(q)
            targets = q.clone()
            targets[0, j] = at + push
            robot.set_joint_drive_targets(targets, joints=robot.active_joints)
            expected = (
                ((robot.get_qpos() <= lo + m) & (robot.get_drive_targets() < lo - m))
                | ((robot.get_qpos() >= hi - m) & (robot.get_drive_targets() > hi + m))
            ).any(dim=-1)
            assert u._joint_at_limit_single() is bool(expected[0])
            assert torch.equal(u._joints_at_limit(), expected)
            seen.add(bool(expected[0]))
            if bool(expected[0]):
                assert bool(u.evaluate()["fail"][0])  # the fail reports it
        assert seen == {True, False}  # both answers were tested
    finally:
        env.close()


def test_the_one_env_reward_is_the_batched_rewards_row() -> None:
    from maniskill_recon.sim.reward import HANDLING_MAX_REWARD, handling_reward, walk_reward

    g = torch.Generator().manual_seed(0)
    scales = {k: torch.rand(1, generator=g) for k in ("reach_d0", "reach_a0", "carry_d0", "carry_a0")}
    stages = dict(reach=(False, False, False), carry=(True, False, False), docked=(False, True, True))
    got = {}
    for name, (grasped, docked, success) in stages.items():
        info = {
            k: torch.rand(1, generator=g)
            for k in (
                "foot_to_grasp_dist",
                "foot_to_grasp_angle",
                "module_to_goal_dist",
                "module_to_goal_angle",
            )
        }
        info.update(
            is_grasped=torch.tensor([grasped]),
            is_docked=torch.tensor([docked]),
            success=torch.tensor([success]),
        )
        batched = {k: v.repeat(2) for k, v in info.items()}
        one = handling_reward(info, scales)
        assert torch.equal(one, handling_reward(batched, {k: v.repeat(2) for k, v in scales.items()})[:1])
        got[name] = float(one[0])
        walk_info = dict(
            foot_to_target_dist=info["foot_to_grasp_dist"], foot_to_target_angle=info["foot_to_grasp_angle"]
        )
        walk_info["success"] = info["success"]
        walk_batched = {k: v.repeat(2) for k, v in walk_info.items()}
        w_scales = {k: scales[k] for k in ("reach_d0", "reach_a0")}
        assert torch.equal(
            walk_reward(walk_info, w_scales),
            walk_reward(walk_batched, {k: v.repeat(2) for k, v in w_scales.items()})[:1],
        )
    assert 0.0 < got["reach"] < 1.0 < 2.0 <= got["carry"] <= 4.0 < got["docked"] == HANDLING_MAX_REWARD

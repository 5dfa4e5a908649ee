"""The cheap per-step reads and caches of the CPU simulation give ManiSkill's own values exactly,
follow every change of the state (no stale cache), and leave the scenes collectable."""

from __future__ import annotations

import gc
import os
import tempfile
import weakref

import numpy as np
import pytest
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")


@pytest.fixture(scope="module")
def env():
    from maniskill_recon.sim.episodes import make_env

    e = make_env("SpacecraftHandling-v1", None)
    e.reset(seed=0)
    yield e
    e.close()


def _targets(env) -> np.ndarray:
    u = env.unwrapped
    return u.setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True).astype(np.float32)


def test_pose_reads_equal_maniskill_poses_and_follow_the_state(env) -> None:
    from mani_skill.utils.structs import Pose

    from maniskill_recon.sim.fast_reads import pose_of, raw_pose_of

    env.reset(seed=0)
    u = env.unwrapped
    bodies = (u.agent.foot_b, u.agent.foot_a, u.carried)  # two links, one actor
    before = [pose_of(b).raw_pose.clone() for b in bodies]
    for a in _targets(env)[:15]:
        env.step(a)
    for body in bodies:
        fast, ref = pose_of(body).raw_pose, body.pose.raw_pose
        assert fast.dtype == ref.dtype == torch.float32 and torch.equal(fast, ref)
        assert np.array_equal(raw_pose_of(body), ref[0].numpy())
    assert not torch.equal(pose_of(u.agent.foot_b).raw_pose, before[0])  # foot_b moved
    # a pose set from outside is read at once
    raw = u.carried.pose.raw_pose.clone()
    raw[0, 0] += 0.125
    u.carried.set_pose(Pose.create(raw))
    assert torch.equal(pose_of(u.carried).raw_pose, raw)


def test_matrix_memo_matches_maniskill_and_recomputes_when_the_pose_changes() -> None:
    from mani_skill.utils.structs import Pose

    from maniskill_recon.sim.fast_reads import MatrixMemo

    rng = np.random.default_rng(3)
    memo = MatrixMemo()
    for _ in range(20):
        q = rng.normal(size=4)
        raw = np.concatenate([rng.normal(size=3), q / np.linalg.norm(q)]).astype(np.float32)
        ref = Pose.create(torch.from_numpy(raw)[None]).to_transformation_matrix()[0].numpy().astype(float)
        first = memo(raw).copy()
        assert np.array_equal(first, ref)  # bit for bit
        assert np.array_equal(memo(raw.copy()), ref)  # the same pose again: the same answer
    other = raw.copy()
    other[0] += 1.0
    assert memo(other)[0, 3] == pytest.approx(first[0, 3] + 1.0)  # not the stale matrix


def test_drive_targets_are_written_and_read_as_maniskill_does(env) -> None:
    from maniskill_recon.sim.fast_reads import drive_targets_of

    env.reset(seed=0)
    u = env.unwrapped
    for a in _targets(env)[:5]:
        env.step(a)
    robot = u.agent.robot
    assert torch.equal(robot.get_drive_targets()[0, :5], torch.from_numpy(a[:5]))
    assert torch.equal(robot.get_drive_velocities()[0, :5], torch.from_numpy(a[5:]))
    assert torch.equal(drive_targets_of(robot), robot.get_drive_targets())


def test_cached_reads_follow_a_reconfigured_scene() -> None:
    """Randomised episodes rebuild the scene (another structure): the per-articulation joint
    list and the controllers' direct writes belong to the new arm, not the old one."""
    from maniskill_recon.sim.demos import make_demo_env
    from maniskill_recon.sim.fast_reads import drive_targets_of

    env = make_demo_env("SpacecraftHandling-v1", task=["default16", "example-L4"], obs_mode="none")
    try:
        seen = set()
        for seed in range(6):
            env.reset(seed=seed)
            u = env.unwrapped
            seen.add(len(u.task.initial.cells))
            a = u.scripted_actions()[0]
            env.step(a)
            robot = u.agent.robot
            assert torch.equal(robot.get_drive_targets(), drive_targets_of(robot))
            assert torch.equal(robot.get_drive_targets()[0, :5], torch.from_numpy(a[:5]))
        assert len(seen) == 2, "the seeds should draw both structures (a reconfiguration)"
    finally:
        env.close()


def test_step_errors_are_taken_once_and_never_survive_a_state_change(env) -> None:
    env.reset(seed=0)
    u = env.unwrapped
    targets = _targets(env)
    for a in targets[:10]:
        _, _, _, _, info = env.step(a)
    # the step's info is what a fresh measurement gives (positive control of the cache's use)
    dist, angle, _ = u._foot_errors()
    pos, ang = u._goal_errors()
    assert torch.equal(info["foot_to_grasp_dist"], dist) and torch.equal(info["module_to_goal_dist"], pos)
    assert u._step_errors is None  # consumed by that step's evaluate
    state = u.get_state_dict()
    for a in targets[10:30]:
        env.step(a)
    moved = u.evaluate()["foot_to_grasp_dist"]
    u.set_state_dict(state)
    back = u.evaluate()
    assert torch.allclose(back["foot_to_grasp_dist"], dist, atol=1e-6)
    assert not torch.allclose(back["foot_to_grasp_dist"], moved)
    # the control step's own measurement, before its evaluate: equal to a fresh one, taken once
    u._step_action(targets[30])
    cached = u._step_errors
    assert cached is not None
    assert torch.equal(cached[0][0], u._foot_errors()[0]) and torch.equal(cached[1][0], u._goal_errors()[0])
    assert u.evaluate()["foot_to_grasp_dist"] is cached[0][0] and u._step_errors is None
    # a state restored between a control step and its evaluate: the restored state is measured
    u._step_action(targets[31])
    assert u._step_errors is not None
    u.set_state_dict(state)
    assert torch.allclose(u.evaluate()["foot_to_grasp_dist"], dist, atol=1e-6)


def test_the_executor_env_computes_no_reward_and_builds_no_camera() -> None:
    from maniskill_recon.sim.demos import make_demo_env
    from maniskill_recon.sim.episodes import make_env

    e = make_env("SpacecraftWalkStep-v1", None)
    try:
        e.reset(seed=0)
        assert e.unwrapped.reward_mode == "none" and e.unwrapped._sensors == {}
        _, reward, *_ = e.step(e.unwrapped.scripted_actions()[0])
        assert float(reward[0]) == 0.0
    finally:
        e.close()
    demo = make_demo_env("SpacecraftWalkStep-v1")  # observations and rewards as before
    try:
        demo.reset(seed=0)
        u = demo.unwrapped
        assert u.reward_mode == "normalized_dense" and "base_camera" in u._sensors
        _, reward, *_ = demo.step(u.scripted_actions()[0][:5])
        assert 0.0 < float(reward[0]) <= 1.0
    finally:
        demo.close()


def test_frozen_between_scenes_still_collects_every_cleared_scene() -> None:
    """Randomised episodes on two structures reconfigure: every scene cleared inside the block
    is collected (none is kept alive by the freeze), and the block restores the collector."""
    from maniskill_recon.sim.demos import make_demo_env
    from maniskill_recon.sim.scene_gc import freezing, frozen_between_scenes

    assert gc.get_freeze_count() == 0 and not freezing()
    with frozen_between_scenes():
        assert freezing()
        env = make_demo_env("SpacecraftHandling-v1", task=["default16", "example-L4"], obs_mode="none")
        scenes = []
        for seed in range(6):
            env.reset(seed=seed)
            scenes.append(weakref.ref(env.unwrapped.scene))
        rebuilt = len({id(r()) for r in scenes if r() is not None}) + sum(r() is None for r in scenes)
        assert rebuilt >= 3, "the seeds should reconfigure the scene a few times"
        alive = [r for r in scenes[:-1] if r() is not None and r() is not env.unwrapped.scene]
        assert not alive, f"{len(alive)} cleared scenes kept alive"
        assert gc.get_freeze_count() > 0
        env.close()
        assert scenes[-1]() is None  # closed: collected too
    assert gc.get_freeze_count() == 0 and not freezing()

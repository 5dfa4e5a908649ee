"""The demonstration generator records what the reference computations record, bit for bit.

The reference: ManiSkill's own recorder and state read (``scene.get_sim_state``), the tensor
expressions of every error, latch, dock and fail (no one-env shortcuts: ``SINGLE_ENV_SHORTCUTS``
off, the errors as they were written before ``quat_angle_to`` and ``_errors_single``), numpy
actions. The fast
path: :func:`~maniskill_recon.sim.demos.generate_demos` itself (the buffered recorder, the state
read as one row, the shortcuts). And the pieces of the shortcuts agree with their tensor
expressions where the episodes do not reach (a module at the edge of the arm's reach)."""

from __future__ import annotations

import json
import os
import tempfile
import types
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2

ENV_ID = "SpacecraftHandling-v1"
#: Two short episodes of the default task (the generator's): a move whose target pose is the module's
#: start pose (it latches and docks in one step), then a whole carry.
SEEDS = (17, 18)


def _datasets(path: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    with h5py.File(path) as f:
        f.visititems(
            lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None
        )
    return out


def _reference_foot_errors(u: object) -> tuple[torch.Tensor, ...]:
    """``_foot_errors`` as written before its views: ManiSkill's pose, the quaternion copied per roll."""
    from maniskill_recon.sim.structure_env import quat_angle

    foot = u.in_bus(u.agent.foot_b.pose)
    dist = torch.linalg.norm(foot.p - u._grasp_pos, dim=-1)
    b = len(dist)
    angles = quat_angle(foot.q[:, None].expand(b, 4, 4).reshape(-1, 4), u._grasp_q.reshape(-1, 4))
    angle, roll = angles.reshape(b, 4).min(dim=-1)
    return dist, angle, roll


def _reference_goal_errors(u: object) -> tuple[torch.Tensor, torch.Tensor]:
    from maniskill_recon.sim.structure_env import quat_angle

    pose = u.in_bus(u.carried.pose)
    return torch.linalg.norm(pose.p - u._goal[:, :3], dim=-1), quat_angle(pose.q, u._goal[:, 3:])


def _reference_state(u: object) -> dict:
    """ManiSkill's state dict (its own reads of the bodies) with the task's latch state."""
    from mani_skill.envs.sapien_env import BaseEnv

    state = BaseEnv.get_state_dict(u)
    state["task"] = u._task_state()
    return state


def _reference_recording(out: Path) -> tuple[dict[str, np.ndarray], dict]:
    from mani_skill.utils.wrappers.record import RecordEpisode

    from maniskill_recon.sim.demos import make_demo_env

    env = RecordEpisode(
        make_demo_env(ENV_ID),
        output_dir=str(out),
        trajectory_name="ref",
        save_video=False,
        save_on_reset=False,
        record_reward=True,
    )
    try:
        u = env.unwrapped
        u.SINGLE_ENV_SHORTCUTS = False
        u._foot_errors = types.MethodType(_reference_foot_errors, u)
        u._goal_errors = types.MethodType(_reference_goal_errors, u)
        u.get_state_dict = types.MethodType(_reference_state, u)
        assert not u._single_cpu  # none of the one-env shortcuts
        for seed in SEEDS:
            env.reset(seed=seed)
            info: dict = {}
            for a in u.scripted_actions():  # numpy rows, as a caller would send them
                _, _, terminated, truncated, info = env.step(a)
                if bool(terminated[0]) or bool(truncated[0]):
                    break
            assert bool(info["success"][0]), seed  # a complete carry: reach, latch, carry, dock
            env.flush_trajectory(save=True)
    finally:
        env.close()
    return _datasets(out / "ref.h5"), json.loads((out / "ref.json").read_text())


def test_the_generator_records_the_reference_computations_bit_for_bit(tmp_path: Path) -> None:
    from maniskill_recon.sim.demos import generate_demos

    got = generate_demos(
        ENV_ID, len(SEEDS), tmp_path / "fast", seed=SEEDS[0], chunk=len(SEEDS), progress=False
    )
    assert got["kept"] == len(SEEDS) and got["failed"] == 0
    chunk = next((tmp_path / "fast").glob("chunk-*.h5"))
    fast, fast_meta = _datasets(chunk), json.loads(chunk.with_suffix(".json").read_text())
    ref, ref_meta = _reference_recording(tmp_path / "ref")
    assert sorted(fast) == sorted(ref)
    assert "traj_1/env_states/task/latch" in ref and "traj_0/env_states/actors/module_15" in ref
    for name, value in ref.items():
        mine = fast[name]
        assert mine.dtype == value.dtype and mine.shape == value.shape, name
        assert mine.tobytes() == value.tobytes(), name  # the same bits (NaN included)
    grasped = ref["traj_1/env_states/task/is_grasped"][:, 0]
    assert grasped.min() == 0.0 and grasped.max() == 1.0  # the states before and after the latch
    assert fast_meta["episodes"] == ref_meta["episodes"] and fast_meta["env_info"] == ref_meta["env_info"]


def test_every_step_reports_the_reference_infos() -> None:
    """What is not recorded either: every step's info (the errors, latch and dock) is the
    reference computation's, bit for bit."""
    from maniskill_recon.sim.demos import make_demo_env

    def play(reference: bool) -> list[dict[str, torch.Tensor]]:
        env = make_demo_env(ENV_ID)
        try:
            u = env.unwrapped
            if reference:
                u.SINGLE_ENV_SHORTCUTS = False
                u._foot_errors = types.MethodType(_reference_foot_errors, u)
                u._goal_errors = types.MethodType(_reference_goal_errors, u)
            env.reset(seed=SEEDS[1])
            infos = []
            for a in u.scripted_actions():
                *_, terminated, _, info = env.step(a)
                infos.append({k: v.clone() for k, v in info.items() if k != "elapsed_steps"})
                if bool(terminated[0]):
                    break
            return infos
        finally:
            env.close()

    fast, ref = play(False), play(True)
    assert len(fast) == len(ref) > 100 and bool(ref[-1]["success"][0])
    for step, (mine, theirs) in enumerate(zip(fast, ref, strict=True)):
        assert list(mine) == list(theirs), step
        for k, v in theirs.items():
            same = torch.equal(
                torch.nan_to_num(mine[k].double(), nan=7.0), torch.nan_to_num(v.double(), nan=7.0)
            )
            assert mine[k].dtype == v.dtype and same, (step, k)


def test_quat_angle_to_is_quat_angle_bit_for_bit_in_any_batch() -> None:
    """:func:`quat_angle_to` is :func:`quat_angle` to the bit, and a row's angle or distance does not
    depend on the rows beside it: what ``_errors_single`` (foot_b's 4 rolls and the module's row
    in one batch) relies on."""
    from maniskill_recon.sim.handling_latch import quat_angle_to
    from maniskill_recon.sim.structure_env import quat_angle

    g = torch.Generator().manual_seed(0)

    def unit(n: int) -> torch.Tensor:
        q = torch.randn(n, 4, generator=g)
        return q / torch.linalg.norm(q, dim=-1, keepdim=True)

    def parts(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return q, q[:, :1], q[:, 1:]

    for k in range(300):
        grasp, goal, foot, module = unit(4), unit(1), unit(1), unit(1)
        if k % 3 == 0:  # nearly aligned: the small angles of a latch and a dock
            module = goal + 1e-5 * torch.randn(1, 4, generator=g)
        rolls = quat_angle(foot.expand(4, 4).reshape(-1, 4), grasp)
        assert torch.equal(quat_angle_to(foot.expand(4, 4), parts(grasp)), rolls)
        assert torch.equal(quat_angle_to(module, parts(goal)), quat_angle(module, goal))
        both = quat_angle_to(torch.cat([foot.expand(4, 4), module]), parts(torch.cat([grasp, goal])))
        assert torch.equal(both, torch.cat([rolls, quat_angle(module, goal)]))
        p, t = torch.randn(2, 3, generator=g), torch.randn(2, 3, generator=g)
        dist = torch.linalg.norm(p - t, dim=-1)
        assert torch.equal(
            dist, torch.cat([torch.linalg.norm(p[i : i + 1] - t[i : i + 1], dim=-1) for i in (0, 1)])
        )
    many, other = unit(12), unit(12)
    assert torch.equal(quat_angle_to(many, parts(other)), quat_angle(many, other))


def test_the_reach_shortcut_decides_as_the_tensor_expression() -> None:
    """The module at distances about the arm's reach from the base, the float64 shortcut's
    margin included (there the tensor expression decides): the same answer as the expression."""
    from mani_skill.utils.structs import Pose

    from maniskill_recon.kinematics.constants import ARM_LENGTH_M
    from maniskill_recon.motion.handling import L
    from maniskill_recon.sim.demos import make_demo_env
    from maniskill_recon.sim.handling_fail import _FAR_MARGIN
    from maniskill_recon.sim.handling_latch import f32

    env = make_demo_env(ENV_ID, task="tee8", obs_mode="none")
    try:
        env.reset(seed=0)
        u = env.unwrapped
        limit = f32(ARM_LENGTH_M + L)
        base = u._base_raw[0, :3].double()
        direction = torch.tensor([0.6, -0.48, 0.64], dtype=torch.float64)
        start = u.carried.pose.raw_pose.clone()
        seen, in_margin = set(), 0
        for d in (
            0.5,
            limit * (1 - 1e-3),
            limit - 2e-6,
            limit - 1e-7,
            limit,
            limit + 1e-7,
            limit + 2e-6,
            3.2,
        ):
            raw = start.clone()
            raw[0, :3] = (base + d * direction).float()
            u.carried.set_pose(Pose.create(raw))
            dist = torch.linalg.norm(u.carried.pose.p - u._base_raw[:, :3], dim=-1)
            expected = float(dist[0]) > limit
            assert u._too_far_single() is expected, d
            seen.add(expected)
            in_margin += abs(float(dist[0]) - limit) <= _FAR_MARGIN * limit
        assert seen == {True, False} and in_margin >= 4  # both answers; the expression's band
    finally:
        env.close()

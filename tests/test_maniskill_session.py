"""A ManiSkill user's session from ``import maniskill_recon`` alone: make, reset over randomised
episodes, step in every control mode and the observation modes, record with ``RecordEpisode``,
replay and convert with ManiSkill's own ``replay_trajectory`` in a fresh process, get/set state.
Also: importing the package registers every id without loading SAPIEN.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

import maniskill_recon  # noqa: F401  (the only import a user needs)

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = [
    pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning"),  # ManiSkill + numpy 2
    pytest.mark.slow,  # about 45 s: four envs, a camera frame and two replays in fresh processes
]

ENV_ID = "SpacecraftHandling-v1"
TASK = "example-L4"  # small: the session is about the interfaces, not the structure


def _python(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=180
    )


def test_import_registers_every_id_without_loading_sapien(tmp_path: Path) -> None:
    code = (
        "import sys, gymnasium as gym, maniskill_recon\n"
        "ids = [i for i in ('SpacecraftReconfig-v1', 'SpacecraftHandling-v1', 'SpacecraftWalkStep-v1')"
        " if i in gym.registry]\n"
        "env = gym.make('SpacecraftReconfig-v1'); env.reset(seed=0)\n"
        "print(len(ids), 'sapien' in sys.modules, 'mani_skill' in sys.modules)\n"
    )
    proc = _python(["-c", code], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["3", "False", "False"]


def _replay(traj: Path, *extra: str) -> Path:
    """ManiSkill's replay tool on ``traj`` in a fresh process (outside the checkout: it finds the
    env by the recorded id alone); returns the trajectory it saved."""
    args = ["-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(traj), "--save-traj"]
    proc = _python([*args, "--allow-failure", "-o", "state", *extra], traj.parent)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Replayed 1 episodes" in proc.stdout + proc.stderr
    mode = extra[extra.index("--target-control-mode") + 1] if extra else "pd_joint_pos"
    return traj.with_name(f"{traj.name.split('.')[0]}.state.{mode}.physx_cpu.h5")


def test_a_maniskill_users_session(tmp_path: Path) -> None:
    from mani_skill.utils.wrappers.record import RecordEpisode

    modes = [("pd_joint_delta_pos", "rgb"), ("pd_joint_pos", "state_dict"), ("pd_joint_pos_vel", "none")]
    for control_mode, obs_mode in modes:
        env = gym.make(ENV_ID, task=TASK, control_mode=control_mode, obs_mode=obs_mode, render_backend="cpu")
        try:
            u = env.unwrapped
            if obs_mode == "rgb" and not u.scene.can_render():
                obs_mode = "state"  # no rendering device here: the camera is tested where there is one
            for seed in (0, 1):
                env.reset(seed=seed)
                for _ in range(3):
                    obs, reward, *_ = env.step(env.action_space.sample())
                assert torch.isfinite(reward).all()
            if obs_mode == "rgb":
                assert tuple(obs["sensor_data"]["base_camera"]["rgb"].shape) == (1, 128, 128, 3)
            elif obs_mode == "state_dict":
                assert obs["extra"]["is_grasped"].shape == (1, 1) and "task" not in obs
        finally:
            env.close()

    # record a few steps of a scripted episode in ManiSkill's format
    env = RecordEpisode(
        gym.make(ENV_ID, task=TASK, obs_mode="state", control_mode="pd_joint_pos", render_backend="cpu"),
        output_dir=str(tmp_path),
        trajectory_name="session",
        save_video=False,
        save_on_reset=False,
    )
    u = env.unwrapped
    env.reset(seed=5)
    for a in u.scripted_actions()[:9]:
        env.step(a)
    env.flush_trajectory(save=True)
    state = u.get_state()  # (after the flush: the recorded episode ends here)
    later, *_ = env.step(u.scripted_actions()[9])
    u.set_state(state)
    again, *_ = env.step(u.scripted_actions()[9])
    torch.testing.assert_close(again, later, rtol=0, atol=1e-6)
    env.close()
    traj = tmp_path / "session.h5"
    meta = json.loads(traj.with_suffix(".json").read_text())
    assert meta["env_info"]["env_id"] == f"maniskill_recon:{ENV_ID}"  # a fresh process can import it
    assert meta["env_info"]["env_kwargs"]["task"] == TASK

    replayed = _replay(traj)
    with h5py.File(traj) as a, h5py.File(replayed) as b:  # the seed rebuilt the same episode
        np.testing.assert_allclose(b["traj_0/obs"][:], a["traj_0/obs"][:], atol=1e-5)
    converted = _replay(traj, "--target-control-mode", "pd_joint_delta_pos")
    with h5py.File(converted) as b:
        actions = b["traj_0/actions"][:]
    assert len(actions) >= 9 and np.abs(actions).max() <= 1.0

"""``baselines/ppo_handling.py``: tiny PPO runs on ``SpacecraftHandling-v1`` with 2 CPU env processes.

One module-scoped run of 2 updates (checkpoint, summary, evaluation) and its resume to 4 updates;
the CPU vector recipe's truncation and final observations.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from baselines import ppo_handling
from maniskill_recon.policies.handling_policy import load_policy, make_cpu_vector_env

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(run_dir: Path, **kw) -> ppo_handling.Args:
    # 2 envs x 16 steps an update; 12-step episodes, so that every rollout has episode ends
    base = ppo_handling.Args(
        run_dir=str(run_dir), num_envs=2, num_steps=16, max_episode_steps=12, total_timesteps=64,
        num_minibatches=2, update_epochs=2, checkpoint_interval=1, eval_episodes=1, eval_max_steps=5,
        eval_workers=1, progress=False,
    )  # fmt: skip
    return replace(base, **kw)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict, dict]:
    run_dir = tmp_path_factory.mktemp("ppo_handling")
    first = ppo_handling.main(tiny(run_dir))
    weights = {k: v.clone() for k, v in load_policy(run_dir / "policy.safetensors")[0].state_dict().items()}
    resumed = ppo_handling.main(tiny(run_dir, total_timesteps=128, resume=True, eval_episodes=0))
    return run_dir, first, {"summary": resumed, "first_weights": weights}


def test_a_run_writes_a_checkpoint_that_reloads_and_its_evaluation(run) -> None:
    run_dir, first, _ = run
    assert first["step"] == 64 and len(first["history"]) == 2
    assert sum(h["episodes"] for h in first["history"]) >= 4  # 12-step episodes end in every rollout
    assert all(np.isfinite(h["value_loss"]) for h in first["history"])
    ev = first["eval"]
    assert ev["episodes"] == 1 and ev["per_episode"][0]["seed"] == 1_000_000
    ep = ev["per_episode"][0]
    # 5 steps, or fewer when a fail condition ended it (this episode starts with j5 at its -pi limit)
    assert ep["steps"] == 5 or ep["fail"]
    assert ev["success_rate"] == 0.0 and ev["fail_rate"] == float(ep["fail"])
    meta = json.loads((run_dir / "policy.json").read_text())
    assert (
        meta["class"] == "HandlingPolicy"
        and meta["config"]["obs_dim"] == 35
        and meta["config"]["act_dim"] == 5
    )


def test_resume_continues_the_step_counter_and_the_training(run) -> None:
    run_dir, _, later = run
    s = later["summary"]
    assert s["start_step"] == 64 and s["step"] == 128 and len(s["history"]) == 4
    model, meta = load_policy(run_dir / "policy.safetensors")
    assert meta["extra"]["step"] == 128
    changed = [not torch.equal(v, later["first_weights"][k]) for k, v in model.state_dict().items()]
    assert any(changed)  # the resumed updates trained the loaded weights further


def test_a_bad_checkpoint_is_refused(tmp_path: Path, run) -> None:
    run_dir = run[0]
    bad = tmp_path / "policy.safetensors"
    bad.write_bytes((run_dir / "policy.safetensors").read_bytes()[:-8] + b"\0" * 8)
    (tmp_path / "policy.json").write_text((run_dir / "policy.json").read_text())
    with pytest.raises(ValueError, match="do not match the hash"):
        load_policy(bad)


def test_the_cpu_vector_env_gives_final_observations_at_truncation() -> None:
    env = make_cpu_vector_env(2, max_episode_steps=3)
    try:
        obs, _ = env.reset(seed=[5, 6])
        assert obs.shape == (2, 35)
        for _ in range(2):
            _, _, _, trunc, info = env.step(np.zeros((2, 5), np.float32))
            assert not trunc.any()
        nxt, _, term, trunc, info = env.step(np.zeros((2, 5), np.float32))
        assert trunc.all() and not term.any()
        assert info["_final_obs"].all()
        final = np.stack(info["final_obs"])
        # the returned observation is already the next episode's first one
        assert final.shape == (2, 35) and not np.allclose(final, nxt)
    finally:
        env.close()

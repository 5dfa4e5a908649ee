"""The RL baselines (``baselines/il.py``, ``a3c.py``, ``ppo.py``) and their shared rollout pieces.

Tiny learning runs on ``example-L4`` (4 modules, scrambles of depth 1-2), run in-process through the
scripts' ``main`` functions with small ``Args``.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from baselines import a3c, il, ppo
from maniskill_recon.assets import bundled_task
from maniskill_recon.envs import ScrambleSource
from maniskill_recon.policies.checkpoint import load_checkpoint
from maniskill_recon.policies.network import SequencePolicy
from maniskill_recon.policies.rollout import (
    evaluate_policy,
    gae,
    load_training_state,
    make_source,
    nstep_returns,
)

L4 = {"task": "example-L4", "scramble_min": 1, "scramble_max": 2}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def il_run(tmp_path_factory) -> dict:
    """The IL stage: BC on 300 reversed walks (depth 1-2), then 2 GAIL discriminator rounds."""
    run_dir = tmp_path_factory.mktemp("il")
    return il.main(
        il.Args(
            run_dir=str(run_dir),
            num_walks=300,
            walk_max=2,
            bc_steps=40,
            gail_rounds=2,
            gail_envs=8,
            disc_steps=20,
            eval_episodes=50,
            track=False,
            seed=0,
            **L4,
        )
    )


def init_path(il_run: dict) -> str:
    return str(Path(il_run["run_dir"]) / "policy.safetensors")


def a3c_args(tmp: Path, **kw) -> a3c.Args:
    base = dict(
        run_dir=str(tmp),
        envs_per_worker=8,
        actor_lr=1e-4,
        critic_lr=2e-4,
        eval_episodes=50,
        progress=False,
        track=False,
        **L4,
    )
    base.update(kw)
    return a3c.Args(**base)


def ppo_args(tmp: Path, **kw) -> ppo.Args:
    base = dict(
        run_dir=str(tmp), num_envs=16, num_steps=24, eval_episodes=50, progress=False, track=False, **L4
    )
    base.update(kw)
    return ppo.Args(**base)


def test_nstep_returns_and_gae_by_hand() -> None:
    r = torch.tensor([[1.0], [2.0], [3.0]])
    d = torch.tensor([[0.0], [1.0], [0.0]])  # the episode ends at step 1
    ret = nstep_returns(r, d, torch.tensor([10.0]), gamma=0.5)
    assert torch.allclose(ret.flatten(), torch.tensor([1 + 0.5 * 2, 2.0, 3 + 0.5 * 10]))
    v = torch.tensor([[0.5], [1.0], [2.0]])
    adv, returns = gae(r, v, d, torch.tensor([4.0]), gamma=0.5, lam=1.0)
    assert torch.allclose(returns, nstep_returns(r, d, torch.tensor([4.0]), 0.5))  # lambda 1 = MC
    assert torch.allclose(adv, returns - v)


def test_evaluation_reports_success_and_moves_per_lb(il_run: dict) -> None:
    source = ScrambleSource(bundled_task("example-L4"), 1, 2)
    torch.manual_seed(0)
    untrained = evaluate_policy(SequencePolicy(), source, 50)
    trained = evaluate_policy(load_checkpoint(init_path(il_run))[0], source, 50)
    assert untrained["success_rate"] < 0.5 <= 0.9 <= trained["success_rate"]
    assert trained["moves_per_lb"] >= 1.0 and trained["mean_lb"] >= 1.0  # LB is a lower bound
    assert trained == evaluate_policy(load_checkpoint(init_path(il_run))[0], source, 50)  # fixed tasks


def test_il_writes_policy_and_discriminator(il_run: dict) -> None:
    run_dir = Path(il_run["run_dir"])
    assert il_run["bc_eval"]["success_rate"] >= 0.9
    assert il_run["disc_final"]["accuracy"] > 0.5
    for name in ("policy", "discriminator"):
        model, meta = load_checkpoint(run_dir / f"{name}.safetensors")
        assert meta["extra"]["task"] == "example-L4"
    assert json.loads((run_dir / "summary.json").read_text())["expert_pairs"] == il_run["expert_pairs"]


def test_a3c_workers_update_the_shared_parameters(il_run: dict) -> None:
    """Two workers' gradients each change theta (in-process, so the check is exact)."""
    args = a3c_args(Path("unused"), init=init_path(il_run), total_steps=0)
    shared = load_checkpoint(init_path(il_run))[0].train()
    target = load_checkpoint(init_path(il_run))[0].eval()
    opt = a3c.SharedAdam(a3c.param_groups(shared, 1e-3, 1e-3))
    workers = [a3c.Worker(args, r, shared.config) for r in range(2)]
    for w in workers:
        before = [p.detach().clone() for p in shared.parameters()]
        grads, stats = w.gradients(shared.state_dict(), target)
        assert stats["steps"] == 24 * 8 and any(g is not None and g.abs().sum() > 0 for g in grads)
        a3c.apply_gradients(shared, opt, grads)
        assert any(not torch.equal(b, p) for b, p in zip(before, shared.parameters(), strict=True))
    assert all(float(s[0]) == 2 for s in opt.shared_state)  # one shared Adam state saw both updates


def test_il_a3c_two_worker_processes_keep_solving(il_run: dict, tmp_path: Path) -> None:
    """IL + A3C (GAIL reward on), 2 asynchronous worker processes, ~5k env steps: >= 90% greedy success
    on depth 1-2 scrambles; both workers' updates reach the shared parameters."""
    summary = a3c.main(
        a3c_args(
            tmp_path,
            init=init_path(il_run),
            gail=True,
            num_workers=2,
            total_steps=4800,
            eval_interval=2400,
            target_interval=960,
        )
    )
    assert summary["final"]["success_rate"] >= 0.9, summary["final"]
    assert len(summary["worker_updates"]) == 2 and min(summary["worker_updates"]) >= 1
    assert sum(summary["worker_updates"]) * 24 * 8 == summary["step"] >= 4800
    init, final = load_checkpoint(init_path(il_run))[0], load_checkpoint(tmp_path / "policy.safetensors")[0]
    assert any(not torch.equal(a, b) for a, b in zip(init.parameters(), final.parameters(), strict=True))


def test_a3c_in_process_is_deterministic_and_resumes(il_run: dict, tmp_path: Path) -> None:
    runs = [
        a3c.main(
            a3c_args(
                tmp_path / f"r{i}", init=init_path(il_run), num_workers=0, total_steps=1920, eval_interval=960
            )
        )
        for i in range(2)
    ]
    weights = [load_checkpoint(tmp_path / f"r{i}" / "policy.safetensors")[0].state_dict() for i in range(2)]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert runs[0]["step"] == 1920
    resumed = a3c.main(
        a3c_args(tmp_path / "r0", num_workers=0, total_steps=2880, eval_interval=960, resume=True)
    )
    assert resumed["start_step"] == 1920 and resumed["step"] == 2880
    assert resumed["final"]["success_rate"] >= 0.9


def test_ppo_from_il_keeps_success_and_is_deterministic(il_run: dict, tmp_path: Path) -> None:
    """PPO from the IL init, 3k env steps: the >= 90% greedy success is kept; same seed, same weights."""
    runs = [
        ppo.main(ppo_args(tmp_path / f"r{i}", init=init_path(il_run), total_steps=3072, eval_interval=1536))
        for i in range(2)
    ]
    assert runs[0]["final"]["success_rate"] >= 0.9, runs[0]["final"]
    weights = [load_checkpoint(tmp_path / f"r{i}" / "policy.safetensors")[0].state_dict() for i in range(2)]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    init = load_checkpoint(init_path(il_run))[0].state_dict()
    assert any(not torch.equal(init[k], weights[0][k]) for k in init)  # it did train


def test_ppo_improves_a_weak_il_init(tmp_path: Path) -> None:
    """From a barely trained BC policy (2 Adam steps, ~46% greedy success), 12k env steps of PPO reach
    >= 75% (seeded and deterministic on one CPU: 1.0 on an AMD EPYC; with 6k steps 0.84 on an Intel
    Xeon but 0.46 on the AMD, whose float rounding takes another path: that budget was on the edge)."""
    weak = il.main(
        il.Args(
            run_dir=str(tmp_path / "il"),
            num_walks=300,
            walk_max=2,
            bc_steps=2,
            gail_rounds=0,
            eval_episodes=50,
            track=False,
            seed=0,
            **L4,
        )
    )
    start = weak["bc_eval"]["success_rate"]
    assert start < 0.6
    summary = ppo.main(
        ppo_args(
            tmp_path / "ppo",
            init=str(tmp_path / "il" / "policy.safetensors"),
            total_steps=12288,
            eval_interval=12288,
            learning_rate=1e-3,
        )
    )
    assert summary["final"]["success_rate"] >= max(0.75, start + 0.2), (start, summary["final"])


def test_ppo_checkpoint_round_trip_and_resume(tmp_path: Path) -> None:
    first = ppo.main(ppo_args(tmp_path, total_steps=768, eval_interval=384, eval_episodes=8))
    assert first["step"] == 768 and first["history"][-1]["step"] == 768
    # the checkpoint holds the weights, the optimiser state and the step
    agent = SequencePolicy()
    opt = torch.optim.Adam(agent.parameters())
    assert load_training_state(tmp_path, agent, opt) == 768
    saved = load_checkpoint(tmp_path / "policy.safetensors")[0].state_dict()
    assert all(torch.equal(v, agent.state_dict()[k]) for k, v in saved.items())
    assert len(opt.state) == len(list(agent.parameters()))
    resumed = ppo.main(ppo_args(tmp_path, total_steps=1536, eval_interval=384, eval_episodes=8, resume=True))
    assert resumed["start_step"] == 768 and resumed["step"] == 1536
    assert [h["step"] for h in resumed["history"]] == [1152, 1536]


def test_sources_and_ray_message() -> None:
    assert isinstance(make_source("example-L4", 1, 2), ScrambleSource)
    assert make_source("example-L4", 0, 0).num_modules == 4
    if importlib.util.find_spec("ray") is None:
        with pytest.raises(SystemExit, match="needs Ray"):
            a3c.import_ray()
        with pytest.raises(SystemExit, match="needs Ray"):
            a3c.main(a3c.Args(ray_address="local", track=False, progress=False))

"""GAIL (Alg. 1's imitation loop): the discriminator's reward drives the policy, GAIL alone learns, and
every checkpoint's sidecar carries its training record through the pipeline."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import torch

from baselines import gail, il
from maniskill_recon.policies.checkpoint import load_checkpoint, sidecar_path
from maniskill_recon.policies.curriculum import TrainingDistribution
from maniskill_recon.policies.gail import GailSettings, GailTrainer, gail_returns, imitation_reward
from maniskill_recon.policies.network import Discriminator, NetConfig, SequencePolicy
from maniskill_recon.policies.rollout import collect_rollout, make_env, make_source, nstep_returns
from maniskill_recon.policies.training_record import method_name, read_record

L4 = {"task": "example-L4", "scramble_max": 2, "track": False}


def _nets(seed: int = 0) -> tuple[SequencePolicy, Discriminator]:
    torch.manual_seed(seed)
    return SequencePolicy(NetConfig(dim=16)), Discriminator(NetConfig(dim=16))


def _rollout(policy: SequencePolicy, steps: int = 6):
    env = make_env(make_source("example-L4", 1, 2), 4, seed=3, max_steps=4)  # short: truncations occur
    obs, _ = env.reset(seed=3)
    return collect_rollout(policy, env, obs, steps, 0.9, torch.Generator().manual_seed(0))


def test_the_discriminator_reward_enters_the_returns() -> None:
    policy, disc = _nets()
    ro = _rollout(policy)
    assert ro.dones.any(), "the roll-out should contain episode ends"
    s = GailSettings(gamma=0.9, env_reward_coef=0.0, gail_coef=1.0)
    boot = torch.zeros(ro.rewards.shape[1])
    rewards, returns = gail_returns(ro, disc, boot, s)
    r_disc = imitation_reward(disc, ro.obs, ro.actions.flatten(), "logit").view_as(ro.rewards)
    torch.testing.assert_close(rewards, r_disc + ro.boot)
    torch.testing.assert_close(returns, nstep_returns(r_disc + ro.boot, ro.dones, boot, 0.9))
    # a discriminator that rates every pair 2 logits higher raises each reward by exactly 2
    shifted = copy.deepcopy(disc)
    with torch.no_grad():
        shifted.head[-1].bias += 2.0
    rewards2, returns2 = gail_returns(ro, shifted, boot, s)
    torch.testing.assert_close(rewards2 - rewards, torch.full_like(rewards, 2.0))
    gain = nstep_returns(torch.full_like(rewards, 2.0), ro.dones, boot, 0.9)
    torch.testing.assert_close(returns2 - returns, gain)
    assert gain.min() >= 2.0
    # with the env reward mixed in, it is the env reward (less the bootstrap) scaled, plus D's reward
    mixed, _ = gail_returns(ro, disc, boot, GailSettings(gamma=0.9, env_reward_coef=0.5, gail_coef=2.0))
    torch.testing.assert_close(mixed, 0.5 * (ro.rewards - ro.boot) + 2.0 * r_disc + ro.boot)


def test_the_policy_step_follows_the_discriminator() -> None:
    """Two discriminators -> two different policy updates; without D's reward (control) the same."""

    def one_step(disc_seed: int, gail_coef: float) -> torch.Tensor:
        policy, _ = _nets(0)
        torch.manual_seed(disc_seed)
        disc = Discriminator(NetConfig(dim=16))
        args = il.Args(**L4, num_walks=16)
        dist = TrainingDistribution(args, 4, seed=5, expert_walks=16)
        s = GailSettings(t_max=4, gail_coef=gail_coef, env_reward_coef=1.0 - gail_coef, disc_steps=1)
        trainer = GailTrainer(policy, disc, s, seed=0)
        trainer.iteration(dist.next(1.0))
        return torch.cat([p.detach().flatten() for p in policy.parameters()])

    assert not torch.allclose(one_step(1, 1.0), one_step(2, 1.0))
    torch.testing.assert_close(one_step(1, 0.0), one_step(2, 0.0))


@pytest.fixture(scope="module")
def gail_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    run = tmp_path_factory.mktemp("gail")
    return gail.main(
        gail.Args(
            **L4,
            run_dir=str(run),
            seed=1,
            num_envs=16,
            total_steps=12_288,
            eval_interval=12_288,
            eval_episodes=32,
            progress=False,
        )
    )


def test_gail_alone_improves_an_untrained_policy_on_l4(gail_run: dict) -> None:
    first, last = gail_run["history"][0], gail_run["history"][-1]
    assert first["step"] == 0 and last["step"] == 12_288
    assert first["success_rate"] <= 0.2  # the untrained policy (greedy, 32 fixed episodes)
    assert last["success_rate"] >= first["success_rate"] + 0.25, gail_run["history"]


def test_sidecars_round_trip_the_training_record(gail_run: dict, tmp_path: Path) -> None:
    # the GAIL run from scratch: one stage with its rates, steps, seed and commit
    policy_path = Path(gail_run["run_dir"]) / "policy.safetensors"
    (rec,) = read_record(policy_path)
    assert (rec["algo"], rec["seed"], rec["steps"]) == ("gail", 1, 12_288)
    assert rec["rates"] == {"actor_lr": 1e-3, "critic_lr": 1e-3, "disc_lr": 1e-3}
    assert rec["commit"] and rec["args"]["reward_form"] == "logit" and rec["init"] is None
    assert read_record(policy_path.with_name("discriminator.safetensors")) == [rec]
    # bc -> bc+gail: the record grows by one stage, and loads back exactly as written
    bc = il.main(
        il.Args(**L4, run_dir=str(tmp_path / "bc"), seed=3, num_walks=32, bc_steps=10, gail_rounds=1)
    )
    bc_path = Path(bc["run_dir"]) / "policy.safetensors"
    out = gail.main(
        gail.Args(
            **L4,
            run_dir=str(tmp_path / "bcgail"),
            seed=3,
            init=str(bc_path),
            num_envs=4,
            total_steps=192,
            eval_interval=192,
            eval_episodes=4,
            actor_lr=5e-4,
            progress=False,
        )
    )
    path = Path(out["run_dir"]) / "policy.safetensors"
    record = read_record(path)
    assert method_name(record) == "bc+gail"
    assert record[0] == read_record(bc_path)[0] and record[0]["rates"] == {"bc_lr": 3e-3}
    assert record[1]["init"] == str(bc_path) and record[1]["rates"]["actor_lr"] == 5e-4
    _, meta = load_checkpoint(path)
    assert meta["extra"]["training"] == json.loads(sidecar_path(path).read_text())["extra"]["training"]
    assert json.loads(json.dumps(record)) == record  # plain JSON: nothing lost on the round trip

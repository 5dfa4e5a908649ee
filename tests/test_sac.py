"""Discrete SAC (``baselines/sac.py``) on ``example-L4`` (4 modules, scrambles of depth 1-2), in-process
with small ``Args``: soft target updates, the critic regression, a tiny run from an IL init, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from baselines import il, sac
from maniskill_recon.policies.checkpoint import load_checkpoint
from maniskill_recon.policies.network import SequencePolicy
from maniskill_recon.policies.replay import ReplayBuffer, pack_bits, unpack_bits
from maniskill_recon.policies.rollout import make_env, make_source

L4 = {"task": "example-L4", "scramble_min": 1, "scramble_max": 2}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def il_init(tmp_path_factory) -> str:
    """BC on 300 reversed walks (depth 1-2): 100% greedy success on depth 1-2 scrambles."""
    run_dir = tmp_path_factory.mktemp("il")
    il.main(
        il.Args(
            run_dir=str(run_dir),
            num_walks=300,
            walk_max=2,
            bc_steps=40,
            gail_rounds=0,
            eval_episodes=50,
            track=False,
            seed=0,
            **L4,
        )
    )
    return str(run_dir / "policy.safetensors")


def sac_args(tmp: Path, **kw) -> sac.Args:
    base = dict(
        run_dir=str(tmp),
        num_envs=4,
        buffer_size=4096,
        learning_starts=128,
        critic_lr=1e-3,
        eval_episodes=50,
        progress=False,
        track=False,
        **L4,
    )
    base.update(kw)
    return sac.Args(**base)


def filled_buffer(steps: int = 64, seed: int = 0) -> ReplayBuffer:
    """Transitions of a random masked policy on example-L4, through the script's own bookkeeping."""
    torch.manual_seed(seed)
    env = make_env(make_source("example-L4", 1, 2), 8, seed)
    obs, _ = env.reset(seed=seed)
    rb, policy = ReplayBuffer(1024, env.n), SequencePolicy()
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps // 8):
        a = policy.act(obs, False, gen)
        nxt, r, term, trunc, info = env.step(a)
        rb.add(obs, a, r, sac.real_next_obs(env, nxt, term | trunc, info), term)
        obs = nxt
    return rb


def test_replay_buffer_packs_masks_and_keeps_transitions() -> None:
    mask = torch.rand(5, 99) < 0.3
    assert torch.equal(unpack_bits(pack_bits(mask), 99), mask)
    rb = filled_buffer(64)
    assert len(rb) == 64 and rb.data["move_mask"].shape[1] == 12  # 96 bits in 12 bytes
    obs, actions, rewards, next_obs, terminated = rb.sample(16, torch.Generator().manual_seed(0))
    assert obs["move_mask"].dtype == torch.bool and obs["cells"].dtype == torch.long
    legal = obs["move_mask"].gather(1, (actions // 24)[:, None]).squeeze(1)
    assert legal.all() and (rewards <= 0).all() and set(terminated.tolist()) <= {0.0, 1.0}
    # a terminated transition's next_obs is the solved final state, not the next episode's start
    if (terminated > 0).any():
        assert next_obs["satisfied"][terminated > 0].all()


def test_soft_update_moves_targets_by_exactly_tau() -> None:
    torch.manual_seed(0)
    online, target = SequencePolicy(), SequencePolicy()
    before = [p.detach().clone() for p in target.parameters()]
    sac.soft_update(target, online, 0.25)
    for b, t, p in zip(before, target.parameters(), online.parameters(), strict=True):
        assert torch.allclose(t - b, 0.25 * (p - b), atol=1e-6)
    agent = sac.SAC(sac.Args(tau=1e-3, batch_size=16), SequencePolicy())
    rb = filled_buffer(64)
    before = [p.detach().clone() for p in agent.q1_target.parameters()]
    agent.update(rb.sample(16, torch.Generator().manual_seed(1)))  # critic step, then the soft update
    for b, t, p in zip(before, agent.q1_target.parameters(), agent.q1.parameters(), strict=True):
        assert torch.allclose(t - b, 1e-3 * (p - b), atol=1e-7)


def test_soft_value_matches_the_flat_policy() -> None:
    """E_pi[Q] over the factorised policy equals the sum over the flat softmax of ``policy_logits``."""
    torch.manual_seed(0)
    rb = filled_buffer(16)
    obs = rb.sample(8, torch.Generator().manual_seed(0))[0]
    pi, q = SequencePolicy(), SequencePolicy()
    out, qout = pi(obs), q(obs)
    every = sac.columns(qout, legal_only=False)
    table = sac.q_table(qout, every)
    flat_p = pi.policy_logits(obs, out).softmax(-1)
    ref = (flat_p * table.flatten(1).masked_fill(flat_p == 0, 0.0)).sum(-1)
    assert torch.allclose(sac.expected_q(out, table, every), ref, atol=1e-5)
    legal = sac.columns(qout)  # the legal columns alone give the same soft value with a narrower table
    assert legal.idx.shape[1] == int(out.mask.flatten(1).sum(-1).max()) < every.idx.shape[1]
    assert legal.valid.sum() == out.mask.sum()
    assert torch.allclose(sac.expected_q(out, sac.q_table(qout, legal), legal), ref, atol=1e-5)
    actions = SequencePolicy.select(out, False, torch.Generator().manual_seed(0))
    assert torch.allclose(sac.q_of_actions(qout, actions), table.flatten(1).gather(1, actions[:, None])[:, 0])


def test_critic_loss_decreases_on_a_fixed_batch() -> None:
    torch.manual_seed(0)
    agent = sac.SAC(sac.Args(critic_lr=1e-3), SequencePolicy())
    batch = filled_buffer(64).sample(64, torch.Generator().manual_seed(0))
    obs, actions, rewards, next_obs, terminated = batch
    y = agent.td_target(rewards, next_obs, terminated)
    losses = []
    for _ in range(30):
        loss = agent.critic_losses(obs, actions, y)[0]
        agent.q1_opt.zero_grad()
        agent.q2_opt.zero_grad()
        loss.backward()
        agent.q1_opt.step()
        agent.q2_opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.2 * losses[0], losses


def test_sac_from_il_keeps_success(il_init: str, tmp_path: Path) -> None:
    """SAC from the IL init (Table I actor lr 1e-5, critic lr 1e-3), 1k env steps on 8 envs, 113 updates:
    the 100% greedy success of the init stays >= 90% (1.0 when written); the actor did train."""
    summary = sac.main(sac_args(tmp_path, init=il_init, num_envs=8, total_steps=1024, eval_interval=1024))
    assert summary["final"]["success_rate"] >= 0.9, summary["final"]
    assert summary["updates"] == (1024 - 128) // 8 + 1
    assert all(torch.isfinite(torch.tensor(v)) for v in summary["last_losses"].values())
    init = load_checkpoint(il_init)[0].state_dict()
    final = load_checkpoint(tmp_path / "policy.safetensors")[0].state_dict()
    assert any(not torch.equal(init[k], final[k]) for k in init)


def test_sac_from_scratch_learns_depth_1_2(tmp_path: Path) -> None:
    """From random weights (10% greedy success), 1.5k env steps / 161 updates with actor lr 3e-4 and
    critic lr 1e-3 (tuned up from Table I's 1e-5 / 2e-5 for the budget): >= 80% (0.98 when written;
    seeded and deterministic on CPU)."""
    summary = sac.main(
        sac_args(
            tmp_path,
            num_envs=8,
            total_steps=1536,
            learning_starts=256,
            eval_interval=1536,
            actor_lr=3e-4,
            seed=1,
        )
    )
    assert summary["updates"] == 161
    assert summary["final"]["success_rate"] >= 0.8, summary["final"]


def test_sac_checkpoint_round_trip_and_resume(tmp_path: Path) -> None:
    kw = dict(learning_starts=64, batch_size=32, eval_interval=160, eval_episodes=8, save_buffer=True)
    first = sac.main(sac_args(tmp_path, total_steps=320, **kw))
    assert first["step"] == 320 and [h["step"] for h in first["history"]] == [0, 160, 320]  # 0: the start
    restored = sac.SAC(sac_args(tmp_path), SequencePolicy())
    assert restored.load(tmp_path) == 320
    assert restored.alpha == pytest.approx(first["alpha"])
    nets = {"policy": restored.actor, "critic1": restored.q1, "critic2_target": restored.q2_target}
    for name, net in nets.items():
        saved = load_checkpoint(tmp_path / f"{name}.safetensors")[0].state_dict()
        assert all(torch.equal(v, net.state_dict()[k]) for k, v in saved.items())
    assert len(restored.q1_opt.state) == len(list(restored.q1.parameters()))
    assert len(restored.alpha_opt.state) == 1
    rb = ReplayBuffer(4096, 4)
    rb.load(tmp_path / "replay.safetensors")
    assert len(rb) == 320
    # the resumed run continues updating at once (its buffer came back) and evaluates on the same grid
    resumed = sac.main(sac_args(tmp_path, total_steps=480, resume=True, **kw))
    assert resumed["start_step"] == 320 and resumed["step"] == 480
    assert resumed["updates"] == 160 // 4 and [h["step"] for h in resumed["history"]] == [480]


def test_the_update_to_data_ratio_sets_the_number_of_updates(tmp_path: Path) -> None:
    """8 envs, 256 transitions, updates from 64 on (25 batched steps): 1 update per step by default,
    one per 16 transitions (every second step) with --utd 1/16; the sidecar records the ratio."""
    kw = dict(
        num_envs=8, total_steps=256, learning_starts=64, batch_size=16, eval_episodes=4, eval_interval=256
    )
    default = sac.main(sac_args(tmp_path / "default", **kw))
    ratio = sac.main(sac_args(tmp_path / "utd", utd=1 / 16, **kw))
    assert (default["updates"], ratio["updates"]) == (25, 12)
    (stage,) = json.loads((tmp_path / "utd" / "policy.json").read_text())["extra"]["training"]
    assert (stage["algo"], stage["steps"], stage["utd"]) == ("sac", 256, 1 / 16)
    assert stage["rates"] == {"actor_lr": 1e-5, "critic_lr": 1e-3, "alpha_lr": 3e-4}


def test_on_random_targets_each_module_count_has_its_own_buffer_and_a_run_resumes(tmp_path: Path) -> None:
    """Two module counts (4 and 6), 8 batched steps a turn: both buffers fill, each update samples one
    of them (a batch of one module count), --save-buffer writes one file per count and a resumed run
    reads them back."""
    kw = dict(
        targets="random", sizes="4,6", scramble_max=2, bank_size=4, num_envs=4, total_steps=192,
        learning_starts=16, batch_size=8, eval_episodes=2, eval_interval=192, steps_per_turn=8,
        buffer_size=400, save_buffer=True,
    )  # fmt: skip
    run = tmp_path / "random"
    out = sac.main(sac_args(run, **kw))
    assert out["updates"] > 0
    sizes = {}
    for n in (4, 6):
        rb = ReplayBuffer(200, n)
        rb.load(run / f"replay_n{n}.safetensors")
        sizes[n] = len(rb)
        assert rb.data["cells"].shape[1] == n
    # 192 steps = 48 batched steps of 4 envs, 8 a turn: 3 turns each, 96 transitions per count
    assert sizes == {4: 96, 6: 96}
    (stage,) = json.loads((run / "policy.json").read_text())["extra"]["training"]
    assert stage["algo"] == "sac" and stage["steps"] == 192
    more = sac.main(sac_args(run, **{**kw, "total_steps": 256, "resume": True}))
    assert (more["start_step"], more["step"]) == (192, 256)
    rb = ReplayBuffer(200, 4)
    rb.load(run / "replay_n4.safetensors")
    assert len(rb) > 96  # resumed from the saved buffer and went on filling it
    with pytest.raises(SystemExit, match="--steps-per-turn"):
        sac.main(sac_args(tmp_path / "bad", **{**kw, "steps_per_turn": 0}))

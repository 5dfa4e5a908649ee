"""The learned-policy foundation: masking, size/name agnosticism, expert data, BC, GAIL, checkpoints."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from maniskill_recon.assets import bundled_task
from maniskill_recon.envs import BatchedSpacecraftReconfigEnv, ScrambleSource, SpacecraftReconfigEnv
from maniskill_recon.model.generators import reversed_random_walk, scramble
from maniskill_recon.model.task import Target, Task
from maniskill_recon.policies.checkpoint import load_checkpoint, save_checkpoint, sidecar_path
from maniskill_recon.policies.expert import ExpertDataset, encode_observation, trajectory_pairs
from maniskill_recon.policies.imitation import (
    collect_pairs,
    discriminator_accuracy,
    evaluate,
    gail_reward,
    random_legal_actions,
    train_bc,
    train_discriminator,
)
from maniskill_recon.policies.network import Discriminator, SequencePolicy, as_batch, legal_moves

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def l4() -> Task:
    return bundled_task("example-L4")


def policy(seed: int = 0) -> SequencePolicy:
    torch.manual_seed(seed)
    return SequencePolicy().eval()


def scrambled_obs(task: Task, count: int, depth: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    configs = [scramble(task, task.initial.types, depth, rng).initial for _ in range(count)]
    return as_batch([encode_observation(task, c) for c in configs])


def test_masked_logits_put_zero_probability_on_illegal_actions(l4: Task) -> None:
    net = policy()
    env = BatchedSpacecraftReconfigEnv(8, ScrambleSource(bundled_task("tee8"), 1, 6), seed=0)
    obs, _ = env.reset()
    single, _ = SpacecraftReconfigEnv(l4).reset(seed=0)
    for o in (obs, as_batch(single)):
        with torch.no_grad():
            out = net(o)
            logits = net.policy_logits(o, out)
        mask = o["action_mask"].bool()
        probs = logits.softmax(-1)
        assert torch.isneginf(logits[~mask]).all() and torch.isfinite(logits[mask]).all()
        assert (probs[~mask] == 0).all()
        assert torch.allclose(probs.sum(-1), torch.ones(len(probs)))
        # the factorised log-probability and entropy agree with the flat distribution
        gen = torch.Generator().manual_seed(0)
        for deterministic in (True, False):
            a = SequencePolicy.select(out, deterministic, gen)
            assert mask.gather(1, a[:, None]).all()
            flat = logits.log_softmax(-1).gather(1, a[:, None]).squeeze(1)
            assert torch.allclose(SequencePolicy.log_prob(out, a), flat, atol=1e-5)
        lp = logits.log_softmax(-1)
        h = -(lp.exp() * lp.masked_fill(~mask, 0)).sum(-1)
        assert torch.allclose(SequencePolicy.entropy(out), h, atol=1e-4)
        assert torch.equal(SequencePolicy.select(out, True), logits.argmax(-1))
    # the losses an RL learner uses have finite gradients despite the -inf of illegal moves
    out = net(obs)
    (
        SequencePolicy.entropy(out).sum()
        + SequencePolicy.log_prob(out, SequencePolicy.select(out, False)).sum()
        + out.value.sum()
    ).backward()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_sampling_follows_the_policy_distribution(l4: Task) -> None:
    obs = scrambled_obs(l4, 1, seed=3)
    net = policy()
    with torch.no_grad():
        out = net(obs)
        probs = out.move_logits.flatten(1).softmax(-1)[0]
    rep = {k: v.expand(20000, *v.shape[1:]) for k, v in obs.items()}
    with torch.no_grad():
        a = net.act(rep, generator=torch.Generator().manual_seed(1))
    freq = torch.bincount(a // 24, minlength=len(probs)).float() / len(a)
    assert 0.5 * (freq - probs).abs().sum() < 0.05  # total variation of the (i, j, k) marginal


def test_one_set_of_weights_runs_on_any_module_count() -> None:
    net = policy()
    for name in ("example-L4", "line6", "tee8"):
        task = bundled_task(name)
        obs = scrambled_obs(task, 3)
        n = task.num_modules
        with torch.no_grad():
            logits, value = net.policy_logits(obs), net.value(obs)
            a = net.act(obs, deterministic=True)
        assert logits.shape == (3, n * n * 144) and value.shape == (3,)
        assert legal_moves(obs).flatten(1).repeat_interleave(24, 1).gather(1, a[:, None]).all()
    env = BatchedSpacecraftReconfigEnv(4, full_mask=False, seed=0)  # the 16-module default task
    obs, _ = env.reset()
    with torch.no_grad():
        assert env.action_masks().gather(1, net.act(obs)[:, None]).all()


def rename_types(task: Task, mapping: dict[str, str]) -> Task:
    initial = dataclasses.replace(task.initial, types=tuple(mapping[t] for t in task.initial.types))
    target = Target(tuple(dataclasses.replace(e, type=mapping[e.type]) for e in task.target.entries))
    return Task(task.name + "-renamed", initial, target)


def test_renaming_every_type_gives_identical_outputs(l4: Task) -> None:
    # the new names sort in a different order, so the type indices in the observation change
    renamed = rename_types(l4, {"core": "zz-hub", "power": "aa-battery", "camera": "mm-eye"})
    rng = np.random.default_rng(0)
    configs = [scramble(l4, l4.initial.types, 3, rng).initial for _ in range(6)]
    obs = as_batch([encode_observation(l4, c) for c in configs])
    obs2 = as_batch(
        [encode_observation(renamed, dataclasses.replace(c, types=renamed.initial.types)) for c in configs]
    )
    assert not torch.equal(obs["types"], obs2["types"])
    net = policy()
    torch.manual_seed(1)
    disc = Discriminator()
    actions = random_legal_actions(obs, torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.equal(net.policy_logits(obs), net.policy_logits(obs2))
        assert torch.equal(net.value(obs), net.value(obs2))
        assert torch.equal(disc(obs, actions), disc(obs2, actions))


def test_expert_pairs_replay_in_the_env(l4: Task) -> None:
    rng = np.random.default_rng(5)
    env = SpacecraftReconfigEnv(l4)
    for _ in range(20):
        traj = reversed_random_walk(l4.target, l4.initial.types, 3, rng)
        obs, info = env.reset(options={"task": traj.task})
        for expert_obs, action in trajectory_pairs(traj):
            for key, value in expert_obs.items():  # the env's own encoding, compact mask
                want = obs["action_mask"].reshape(-1, 24)[:, 0] if key == "move_mask" else obs[key]
                assert np.array_equal(value.astype(np.int64), want.astype(np.int64)), key
            obs, _, _, _, info = env.step(action)
            assert not info["illegal"]
        assert info["is_success"] or l4.target.is_reached(traj.configs[0])
    data = ExpertDataset.reversed_walks(l4, 50, 1, 2, seed=0)
    again = ExpertDataset.reversed_walks(l4, 50, 1, 2, seed=0)
    assert torch.equal(data.actions, again.actions) and len(data) >= 50
    assert legal_moves(data.obs).flatten(1).gather(1, (data.actions // 24)[:, None]).all()


def test_behaviour_cloning_solves_shallow_scrambles(l4: Task) -> None:
    """BC on 300 reversed walks (depth 1-2) for 40 Adam steps of 128 pairs: >= 90% greedy success."""
    data = ExpertDataset.reversed_walks(l4, num_walks=300, min_length=1, max_length=2, seed=0)
    net = policy()
    env = SpacecraftReconfigEnv(ScrambleSource(l4, 1, 2))
    untrained = evaluate(net, env, episodes=50, seed=123)["success_rate"]
    history = train_bc(net, data, steps=40, batch_size=128, lr=3e-3, seed=0)
    assert history[-1]["loss"] < history[0]["loss"]
    result = evaluate(net, env, episodes=50, seed=123)
    assert untrained < 0.5  # the score is learned, not built in
    assert result["success_rate"] >= 0.9, result


def test_bc_is_deterministic_for_a_seed(l4: Task) -> None:
    data = ExpertDataset.reversed_walks(l4, 40, 1, 2, seed=0)
    states = []
    for _ in range(2):
        net = policy(seed=7)
        train_bc(net, data, steps=5, batch_size=32, seed=3)
        states.append(net.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_discriminator_separates_expert_from_random_legal_pairs(l4: Task) -> None:
    train = ExpertDataset.reversed_walks(l4, 300, 1, 2, seed=0)
    held_out = ExpertDataset.reversed_walks(l4, 300, 1, 2, seed=1)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    disc = Discriminator()
    train_discriminator(disc, train, train.obs, random_legal_actions(train.obs, gen), steps=100, seed=0)
    random_actions = random_legal_actions(held_out.obs, gen)
    acc = discriminator_accuracy(disc, held_out.obs, held_out.actions, held_out.obs, random_actions)
    assert acc > 0.8, acc
    # r = -log(1 - D): larger on expert pairs, never negative
    r_expert, r_random = (
        gail_reward(disc, held_out.obs, held_out.actions),
        gail_reward(disc, held_out.obs, random_actions),
    )
    assert (r_expert >= 0).all() and r_expert.mean() > r_random.mean()


def test_policy_rollouts_feed_the_discriminator(l4: Task) -> None:
    env = BatchedSpacecraftReconfigEnv(8, ScrambleSource(l4, 1, 4), full_mask=False, seed=0)
    net = policy()
    obs, actions, last = collect_pairs(net, env, steps=6, generator=torch.Generator().manual_seed(0))
    assert len(actions) == 48 and obs["cells"].shape == (48, 4, 3) and last["cells"].shape == (8, 4, 3)
    assert legal_moves(obs).flatten(1).gather(1, (actions // 24)[:, None]).all()
    torch.manual_seed(0)
    disc = Discriminator()
    expert = ExpertDataset.reversed_walks(l4, 30, 1, 2, seed=0)
    history = train_discriminator(disc, expert, obs, actions, steps=3, batch_size=16)
    assert len(history) == 3 and gail_reward(disc, obs, actions).shape == (48,)


def test_checkpoint_round_trip(tmp_path, l4: Task) -> None:
    obs = scrambled_obs(l4, 4)
    net = policy(seed=2)
    train_bc(net, ExpertDataset.reversed_walks(l4, 20, 1, 2, seed=0), steps=2, batch_size=16)
    torch.manual_seed(3)
    disc = Discriminator()
    actions = random_legal_actions(obs, torch.Generator().manual_seed(0))
    path = save_checkpoint(net, tmp_path / "policy.safetensors", extra={"task": l4.name})
    save_checkpoint(disc, tmp_path / "disc.safetensors")
    meta = json.loads(sidecar_path(path).read_text())
    assert meta["class"] == "SequencePolicy" and meta["extra"] == {"task": l4.name}
    assert set(load_file(path)) == set(net.state_dict())  # plain safetensors, no pickled code
    loaded, _ = load_checkpoint(path)
    loaded_disc, _ = load_checkpoint(tmp_path / "disc.safetensors")
    with torch.no_grad():
        assert torch.equal(loaded.policy_logits(obs), net.policy_logits(obs))
        assert torch.equal(loaded.value(obs), net.value(obs))
        assert torch.equal(loaded_disc(obs, actions), disc(obs, actions))
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "disc.json",
        "disc.safetensors",
        "policy.json",
        "policy.safetensors",
    ]  # no temp files left
    path.write_bytes(path.read_bytes()[:-1] + b" ")
    with pytest.raises(ValueError, match="hash"):
        load_checkpoint(path)

"""Pieces every RL baseline (``baselines/a3c.py``, ``baselines/ppo.py``) shares, so no script copies code.

- :func:`set_torch_threads`, :func:`seed_everything`: CPU determinism and thread settings.
- :func:`make_source`, :func:`make_env`: a task source (a bundled task, optionally scrambled) and the
  batched env on it, with the compact ``move_mask`` observation.
- :func:`collect_rollout`: ``T`` steps of a batched env, with rewards corrected for truncation
  (``r + gamma V(final_obs)``, the value of a cut-off episode is not zero) and an optional GAIL reward.
- :func:`nstep_returns` (A3C, Alg. 1's ``R = r_i + gamma R``) and :func:`gae` (PPO).
- :func:`evaluate_policy`: greedy episodes on a task source in one batched env: success rate, moves,
  moves / LB (LB = unsatisfied entries at the start, a proven lower bound on the moves), return, steps;
  :func:`evaluate_tasks`: every task of a fixed list once (the benchmark's held-out suites).
- :func:`save_training_state` / :func:`load_training_state`: atomic model checkpoint (through
  :mod:`.checkpoint`) plus the optimiser state and the step counter, for ``--resume``.
"""

from __future__ import annotations

import json
import os
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from maniskill_recon.envs.batched import BatchedSpacecraftReconfigEnv
from maniskill_recon.envs.task_sources import ScrambleSource, TaskList, TaskSource, as_task_source
from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.model.task import Task
from maniskill_recon.policies.checkpoint import load_checkpoint, save_checkpoint
from maniskill_recon.policies.expert import ObsBatch, cat_obs
from maniskill_recon.policies.network import Discriminator, SequencePolicy

RewardFn = Callable[[ObsBatch, torch.Tensor], torch.Tensor]


# -- set-up --------------------------------------------------------------------------------------
def set_torch_threads(threads: int) -> None:
    """Intra-op threads (1 by default in the scripts: the tensors are small and 2 OpenMP threads
    collapse on a loaded 2-core machine); 0 leaves torch's default."""
    if threads > 0:
        torch.set_num_threads(threads)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


def make_source(task: str, scramble_min: int = 1, scramble_max: int = 8) -> TaskSource:
    """A bundled task by name (or a task file / folder path); ``scramble_max > 0`` scrambles its target
    by ``scramble_min..scramble_max`` random moves (the paper's generator), 0 uses the task as it is."""
    from maniskill_recon.assets import bundled_task

    path = Path(task)
    base = as_task_source(path) if path.exists() else as_task_source(bundled_task(task))
    if scramble_max <= 0:
        return base
    tasks = getattr(base, "tasks", None)
    if not tasks or len(tasks) != 1:
        raise ValueError(f"{task}: scrambling needs exactly one task")
    return ScrambleSource(tasks[0], scramble_min, scramble_max)


def make_env(
    source: TaskSource, num_envs: int, seed: int, max_steps: int | None = None
) -> BatchedSpacecraftReconfigEnv:
    return BatchedSpacecraftReconfigEnv(num_envs, source, max_steps=max_steps, full_mask=False, seed=seed)


def load_init(path: str | os.PathLike[str]) -> SequencePolicy:
    """The policy of an IL checkpoint (``baselines/il.py`` output), in train mode."""
    model, _ = load_checkpoint(path)
    if not isinstance(model, SequencePolicy):
        raise ValueError(f"{path}: not a SequencePolicy checkpoint")
    return model.train()


def load_discriminator(path: str | os.PathLike[str]) -> Discriminator:
    model, _ = load_checkpoint(path)
    if not isinstance(model, Discriminator):
        raise ValueError(f"{path}: not a Discriminator checkpoint")
    return model.eval()


def gail_reward_fn(disc: Discriminator, coef: float) -> RewardFn:
    """``coef * -log(1 - D(s, a))``, added to the env reward."""
    from maniskill_recon.policies.imitation import gail_reward

    return lambda obs, actions: coef * gail_reward(disc, obs, actions)


# -- rollouts and returns ------------------------------------------------------------------------
@dataclass
class Rollout:
    """``T`` steps of ``B`` envs; ``obs`` is flat (T*B, ...) in time-major order."""

    obs: ObsBatch
    actions: torch.Tensor  # (T, B)
    log_probs: torch.Tensor  # (T, B) of the behaviour policy
    values: torch.Tensor  # (T, B) V(s_t) of the value network used for collection
    rewards: torch.Tensor  # (T, B) env (+ imitation) reward, + gamma V(final) on truncation
    dones: torch.Tensor  # (T, B) float: the episode ended at this step (terminated or truncated)
    last_obs: ObsBatch  # the observation after the last step (continue from it)
    episodes: list[dict[str, float]]  # finished episodes: return, length, success
    boot: torch.Tensor  # (T, B) the gamma V(final) part of ``rewards`` (0 where not truncated)


def collect_rollout(
    policy: SequencePolicy,
    env: BatchedSpacecraftReconfigEnv,
    obs: ObsBatch,
    steps: int,
    gamma: float,
    generator: torch.Generator | None = None,
    value_net: SequencePolicy | None = None,
    reward_fn: RewardFn | None = None,
    tracker: EpisodeTracker | None = None,
) -> Rollout:
    """Sample ``steps`` steps of ``policy`` (no gradient); ``value_net`` (default ``policy``) gives the
    values and the bootstrap of truncated episodes (A3C passes its target network)."""
    value_net = value_net or policy
    parts, acts, logps, vals, rews, dones, boots = [], [], [], [], [], [], []
    with torch.no_grad():
        for _ in range(steps):
            out = policy(obs)
            a = SequencePolicy.select(out, False, generator)
            v = out.value if value_net is policy else value_net(obs).value
            parts.append(obs)
            acts.append(a)
            logps.append(SequencePolicy.log_prob(out, a))
            vals.append(v)
            next_obs, reward, terminated, truncated, info = env.step(a)
            reward = reward.clone()
            if reward_fn is not None:
                reward += reward_fn(obs, a)
            boot = torch.zeros_like(reward)
            if truncated.any():  # bootstrap a cut-off episode from its last observation
                final = dict(info["final_obs"])
                final["move_mask"] = torch.ones(env.num_envs, env.n * env.n * 6, dtype=torch.bool)
                boot = gamma * truncated.float() * value_net(final).value
                reward += boot
            boots.append(boot)
            done = terminated | truncated
            if tracker is not None:
                tracker.update(reward, done, terminated)
            rews.append(reward)
            dones.append(done.float())
            obs = next_obs
    episodes = tracker.pop() if tracker is not None else []
    return Rollout(
        cat_obs(parts),
        torch.stack(acts),
        torch.stack(logps),
        torch.stack(vals),
        torch.stack(rews),
        torch.stack(dones),
        obs,
        episodes,
        torch.stack(boots),
    )


class EpisodeTracker:
    """Running returns and lengths of a batched env's episodes."""

    def __init__(self, num_envs: int) -> None:
        self.ret = torch.zeros(num_envs)
        self.len = torch.zeros(num_envs, dtype=torch.long)
        self.finished: list[dict[str, float]] = []

    def update(self, reward: torch.Tensor, done: torch.Tensor, success: torch.Tensor) -> None:
        self.ret += reward
        self.len += 1
        for i in done.nonzero().flatten().tolist():
            self.finished.append(
                {"return": float(self.ret[i]), "length": int(self.len[i]), "success": float(success[i])}
            )
        self.ret[done] = 0.0
        self.len[done] = 0

    def pop(self) -> list[dict[str, float]]:
        out, self.finished = self.finished, []
        return out


def nstep_returns(
    rewards: torch.Tensor, dones: torch.Tensor, bootstrap: torch.Tensor, gamma: float
) -> torch.Tensor:
    """(T, B) discounted n-step returns ``R_i = r_i + gamma (1 - done_i) R_{i+1}``, ``R_T = bootstrap``."""
    out = torch.empty_like(rewards)
    ret = bootstrap
    for t in range(len(rewards) - 1, -1, -1):
        ret = rewards[t] + gamma * (1.0 - dones[t]) * ret
        out[t] = ret
    return out


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantages, returns), each (T, B): generalised advantage estimation."""
    adv = torch.empty_like(rewards)
    last = torch.zeros_like(last_value)
    for t in range(len(rewards) - 1, -1, -1):
        nonterminal = 1.0 - dones[t]
        next_value = last_value if t == len(rewards) - 1 else values[t + 1]
        delta = rewards[t] + gamma * next_value * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv, adv + values


# -- evaluation ----------------------------------------------------------------------------------
@torch.no_grad()
def greedy_episodes(
    policy: SequencePolicy,
    env: BatchedSpacecraftReconfigEnv,
    obs: ObsBatch,
    lb0: torch.Tensor,
    generator: torch.Generator,
    deterministic: bool = True,
) -> dict[str, torch.Tensor]:
    """Play one episode in every env of ``env`` (already reset to ``obs``); per-episode tensors:
    ``success``, ``moves`` (steps taken), ``lb`` (LB at the start) and ``return`` (summed reward)."""
    was_training = policy.training
    policy.eval()
    b = lb0.numel()
    done = lb0 == 0  # already solved at the start: 0 moves
    success, moves, ret = done.clone(), torch.zeros(b, dtype=torch.long), torch.zeros(b)
    while not done.all():
        a = policy.act(obs, deterministic, generator)
        obs, reward, terminated, truncated, _ = env.step(a)
        active = ~done
        moves += active.long()
        ret += torch.where(active, reward.float().cpu(), 0.0)
        success |= active & terminated
        done |= terminated | truncated
    policy.train(was_training)
    return {"success": success, "moves": moves, "lb": lb0, "return": ret}


def summarise_episodes(ep: dict[str, torch.Tensor]) -> dict[str, float]:
    """Success rate, mean moves and moves / LB of the solved, mean return, mean LB."""
    success, moves, lb = ep["success"], ep["moves"], ep["lb"]
    solved = success & (lb > 0)
    nan = float("nan")
    ratio = (moves[solved].float() / lb[solved].float()).mean().item() if solved.any() else nan
    return {
        "success_rate": success.float().mean().item(),
        "mean_moves": moves[success].float().mean().item() if success.any() else nan,
        "moves_per_lb": ratio,
        "mean_return": ep["return"].mean().item(),
        "mean_lb": lb.float().mean().item(),
    }


def evaluate_policy(
    policy: SequencePolicy,
    source: TaskSource,
    episodes: int = 64,
    seed: int = 12345,
    max_steps: int | None = None,
    deterministic: bool = True,
) -> dict[str, float]:
    """``episodes`` greedy episodes (one per env of a batched env, seeded, so the tasks are the same on
    every call): success rate, mean moves of the solved, mean moves / LB of the solved, mean return, env
    steps."""
    env = make_env(source, episodes, seed, max_steps)
    obs, info = env.reset(seed=seed)
    ep = greedy_episodes(
        policy, env, obs, info["lower_bound"].clone(), torch.Generator().manual_seed(seed), deterministic
    )
    return {**summarise_episodes(ep), "env_steps": int(ep["moves"].max().item()) * episodes}


def evaluate_tasks(
    policy: SequencePolicy, tasks: Sequence[Task], max_steps: int | None = None, seed: int = 12345
) -> dict[str, torch.Tensor]:
    """Every task of ``tasks`` (same module count) played once, greedily; per-episode tensors as
    :func:`greedy_episodes` returns them, in the order of ``tasks``."""
    env = make_env(TaskList(tasks), len(tasks), seed, max_steps)
    obs, info = env.reset(seed=seed, options={"task_index": torch.arange(len(tasks))})
    return greedy_episodes(policy, env, obs, info["lower_bound"].clone(), torch.Generator().manual_seed(seed))


# -- checkpoints ---------------------------------------------------------------------------------
def optimizer_tensors(opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """The optimiser's per-parameter state as flat named tensors (for safetensors)."""
    flat = {}
    for idx, state in opt.state_dict()["state"].items():
        for name, value in state.items():
            t = value if torch.is_tensor(value) else torch.tensor(value)
            flat[f"{idx}.{name}"] = t.detach().to("cpu").contiguous().clone()
    return flat


def load_optimizer_tensors(opt: torch.optim.Optimizer, flat: dict[str, torch.Tensor]) -> None:
    """Copy saved state into ``opt`` in place (so a shared-memory optimiser stays shared)."""
    params = [p for g in opt.param_groups for p in g["params"]]
    for key, value in flat.items():
        idx, name = key.split(".", 1)
        state = opt.state[params[int(idx)]]
        if name in state and torch.is_tensor(state[name]):
            state[name].copy_(value)
        else:
            state[name] = value.clone()


def save_training_state(
    run_dir: str | os.PathLike[str],
    model: SequencePolicy,
    opt: torch.optim.Optimizer,
    step: int,
    extra: dict[str, Any] | None = None,
    name: str = "policy",
) -> Path:
    """Atomically write ``run_dir/{name}.safetensors`` (+ sidecar) and ``run_dir/{name}.optim.safetensors``.

    The optimiser file is written first and the step goes into the policy's sidecar, which is written
    last, so a crash leaves the previous complete checkpoint or the new one.
    """
    run_dir = Path(run_dir)
    write_bytes_atomic(
        run_dir / f"{name}.optim.safetensors", st_save(optimizer_tensors(opt), metadata={"step": str(step)})
    )
    return save_checkpoint(model, run_dir / f"{name}.safetensors", extra={"step": step, **(extra or {})})


def load_training_state(
    run_dir: str | os.PathLike[str],
    model: SequencePolicy,
    opt: torch.optim.Optimizer | None = None,
    name: str = "policy",
) -> int:
    """Load weights (in place) and optimiser state written by :func:`save_training_state`.

    Returns the saved step.
    """
    run_dir = Path(run_dir)
    saved, meta = load_checkpoint(run_dir / f"{name}.safetensors")
    with torch.no_grad():
        for p, q in zip(model.state_dict().values(), saved.state_dict().values(), strict=True):
            p.copy_(q)
    optim_path = run_dir / f"{name}.optim.safetensors"
    if opt is not None and optim_path.exists():
        load_optimizer_tensors(opt, st_load(optim_path.read_bytes()))
    return int(meta["extra"].get("step", 0))


def write_json(path: str | os.PathLike[str], data: dict[str, Any]) -> None:
    write_bytes_atomic(Path(path), (json.dumps(data, indent=1, sort_keys=True) + "\n").encode())

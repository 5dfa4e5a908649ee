"""Imitation learning for the sequence policy: behaviour cloning and the GAIL discriminator (Alg. 1).

Behaviour cloning maximises the masked log-likelihood of the expert's moves. Several (j, k) can name
the same destination cell (every neighbour of the cell is a possible "onto" module), and the expert
data always picks one of them by a rule the network cannot see (the lowest-id neighbour, see
:func:`~maniskill_recon.model.generators.move_to`), so by default the loss is the likelihood of the
expert's *effect* -- same module, same destination cell, same orientation -- summed over those aliases.

GAIL, sign convention. Here D(s, a) is the probability that (s, a) is an *expert* pair; the
discriminator minimises the binary cross-entropy

    L(phi) = -E_expert[log D(s, a)] - E_policy[log(1 - D(s, a))],

and the policy's imitation reward is r(s, a) = -log(1 - D(s, a)) = softplus(logit D) >= 0, large
where the pair looks like the expert's. The paper's eq. (1) is the same game with the roles of D and
1 - D swapped (its D scores the policy's pairs); as printed, its second term has the wrong sign
(+E_E[log(1 - D)] would push D towards 1 on both data sets), which this form corrects.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from maniskill_recon.envs.action_layout import FACES
from maniskill_recon.envs.batched import BatchedSpacecraftReconfigEnv
from maniskill_recon.envs.single import SpacecraftReconfigEnv
from maniskill_recon.model.orientation import NUM_ORIENTATIONS
from maniskill_recon.policies.expert import ExpertDataset, ObsBatch, cat_obs
from maniskill_recon.policies.network import (
    Discriminator,
    Obs,
    PolicyOutput,
    SequencePolicy,
    as_batch,
    cell_key,
    gumbel_argmax,
    legal_moves,
    split_actions,
)


# -- behaviour cloning ---------------------------------------------------------------------------
def same_effect(out: PolicyOutput, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B,) bool: actions ``a`` and ``b`` move the same module to the same cell with the same orientation."""
    n = out.move_logits.shape[1]
    ia, ja, ka, oa = split_actions(a, n)
    ib, jb, kb, ob = split_actions(b, n)
    rows = torch.arange(len(a), device=a.device)
    same_dest = cell_key(out.dest[rows, ja, ka]) == cell_key(out.dest[rows, jb, kb])
    return (ia == ib) & (oa == ob) & same_dest


def effect_log_prob(out: PolicyOutput, actions: torch.Tensor) -> torch.Tensor:
    """(B,) log of the total probability of the legal actions with the same effect as ``actions``.

    The aliases share i's destination cell, so they share the slot's type match and required
    orientation, hence the orientation factor: it is added once outside the logsumexp.
    """
    b, n = out.move_logits.shape[:2]
    i, j, k, o = split_actions(actions, n)
    rows = torch.arange(b, device=actions.device)
    lm = out.move_logits.flatten(1).log_softmax(-1).view(b, n, n, FACES)[rows, i]  # (B, Nj, 6)
    alias = (cell_key(out.dest) == cell_key(out.dest[rows, j, k])[:, None, None]) & out.mask[rows, i]
    lo = out.orient_logp[out.type_match[rows, i, j, k].long(), out.req[rows, j, k], o]
    return lm.masked_fill(~alias, float("-inf")).flatten(1).logsumexp(-1) + lo


def bc_loss(
    policy: SequencePolicy, obs: Obs, actions: torch.Tensor, merge_aliases: bool = True
) -> tuple[torch.Tensor, dict[str, float]]:
    """Masked cross-entropy of the expert actions; stats: loss and greedy agreement (same effect)."""
    out = policy(obs)
    logp = effect_log_prob(out, actions) if merge_aliases else SequencePolicy.log_prob(out, actions)
    loss = -logp.mean()
    with torch.no_grad():
        agree = same_effect(out, SequencePolicy.select(out, deterministic=True), actions).float().mean()
    return loss, {"loss": loss.item(), "agreement": float(agree)}


def train_bc(
    policy: SequencePolicy,
    data: ExpertDataset | Sequence[ExpertDataset],
    steps: int,
    batch_size: int = 128,
    lr: float = 3e-3,
    seed: int = 0,
    merge_aliases: bool = True,
) -> list[dict[str, float]]:
    """Adam on :func:`bc_loss` for ``steps`` minibatches (shuffled epochs); deterministic for ``seed``.

    Several data sets (one per module count: a batch holds one size) are visited in turn, one
    minibatch each. Returns the per-step stats.
    """
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))  # settle at the end
    history: list[dict[str, float]] = []
    policy.train()
    sets = [data] if isinstance(data, ExpertDataset) else list(data)
    while len(history) < steps:
        epoch = zip(*(d.batches(batch_size, gen) for d in sets), strict=False)
        for obs, actions in (pair for batches in epoch for pair in batches):
            loss, stats = bc_loss(policy, obs, actions, merge_aliases)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            opt.step()
            sched.step()
            history.append(stats)
            if len(history) >= steps:
                break
    policy.eval()
    return history


# -- GAIL ----------------------------------------------------------------------------------------
def random_legal_actions(obs: Obs, generator: torch.Generator | None = None) -> torch.Tensor:
    """(B,) uniformly random legal actions: a legal (i, j, k), then any of the 24 orientations."""
    mask = legal_moves(obs).flatten(1)
    logits = torch.zeros(mask.shape, device=mask.device).masked_fill(~mask, float("-inf"))
    m = gumbel_argmax(logits, generator)
    o = torch.randint(NUM_ORIENTATIONS, m.shape, generator=generator, device=m.device)
    return m * NUM_ORIENTATIONS + o


def discriminator_loss(
    disc: Discriminator,
    expert_obs: Obs,
    expert_actions: torch.Tensor,
    policy_obs: Obs,
    policy_actions: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The corrected eq. (1): BCE with expert pairs labelled 1 and policy pairs labelled 0."""
    ze = disc.logits(expert_obs, expert_actions)
    zp = disc.logits(policy_obs, policy_actions)
    loss = F.binary_cross_entropy_with_logits(ze, torch.ones_like(ze)) + F.binary_cross_entropy_with_logits(
        zp, torch.zeros_like(zp)
    )
    acc = 0.5 * ((ze > 0).float().mean() + (zp < 0).float().mean())
    return loss, {"loss": loss.item(), "accuracy": acc.item()}


@torch.no_grad()
def discriminator_accuracy(
    disc: Discriminator,
    expert_obs: Obs,
    expert_actions: torch.Tensor,
    policy_obs: Obs,
    policy_actions: torch.Tensor,
) -> float:
    """Balanced accuracy of D > 1/2 on expert pairs and D < 1/2 on policy pairs."""
    return discriminator_loss(disc, expert_obs, expert_actions, policy_obs, policy_actions)[1]["accuracy"]


def gail_reward(disc: Discriminator, obs: Obs, actions: torch.Tensor) -> torch.Tensor:
    """(B,) imitation reward r = -log(1 - D(s, a)) = softplus(logit), computed stably; no gradient."""
    with torch.no_grad():
        return F.softplus(disc.logits(obs, actions))


def train_discriminator(
    disc: Discriminator,
    expert: ExpertDataset,
    policy_obs: Obs,
    policy_actions: torch.Tensor,
    steps: int,
    batch_size: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
) -> list[dict[str, float]]:
    """Adam on :func:`discriminator_loss`, minibatches drawn from the expert set and the policy buffer."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(disc.parameters(), lr=lr)
    history = []
    disc.train()
    for _ in range(steps):
        eo, ea = expert.sample(batch_size, gen)
        idx = torch.randint(len(policy_actions), (batch_size,), generator=gen)
        loss, stats = discriminator_loss(
            disc, eo, ea, {k: v[idx] for k, v in policy_obs.items()}, policy_actions[idx]
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(stats)
    disc.eval()
    return history


# -- rollouts and evaluation ---------------------------------------------------------------------
@torch.no_grad()
def collect_pairs(
    policy: SequencePolicy,
    env: BatchedSpacecraftReconfigEnv,
    steps: int,
    deterministic: bool = False,
    generator: torch.Generator | None = None,
    obs: Obs | None = None,
) -> tuple[ObsBatch, torch.Tensor, ObsBatch]:
    """Policy (s, a) pairs from ``steps`` steps of a batched env (auto-reset), for the discriminator.

    Returns (observations, actions, last observation); pass the last back as ``obs`` to continue.
    """
    if obs is None:
        obs, _ = env.reset()
    parts, acts = [], []
    for _ in range(steps):
        a = policy.act(obs, deterministic, generator)
        parts.append({k: v.clone() for k, v in obs.items()})
        acts.append(a)
        obs, *_ = env.step(a)
    return cat_obs(parts), torch.cat(acts), dict(obs)


@torch.no_grad()
def evaluate(
    policy: SequencePolicy,
    env: SpacecraftReconfigEnv,
    episodes: int,
    seed: int = 0,
    deterministic: bool = True,
) -> dict[str, float]:
    """Success rate of ``policy`` over ``episodes`` episodes of the single env (greedy by default).

    The env is seeded once, so the task sequence is deterministic. An episode whose initial state
    already satisfies the target (possible with scrambles) counts as solved in 0 moves: the env does
    not end such an episode by itself.
    """
    gen = torch.Generator().manual_seed(seed)
    solved, moves, trivial = 0, [], 0
    for ep in range(episodes):
        obs, info = env.reset(seed=seed if ep == 0 else None)
        steps, done = 0, bool(info["is_success"])
        trivial += done
        while not done:
            a = int(policy.act(as_batch(obs), deterministic, gen)[0])
            obs, _, terminated, truncated, info = env.step(a)
            steps += 1
            done = terminated or truncated
        if info["is_success"]:
            solved += 1
            moves.append(steps)
    return {
        "success_rate": solved / episodes,
        "mean_moves": float(np.mean(moves)) if moves else float("nan"),
        "already_solved": trivial / episodes,
    }

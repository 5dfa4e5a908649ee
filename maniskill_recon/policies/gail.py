"""Adversarial imitation, the first loop of the paper's Alg. 1: GAIL with an actor-critic policy step.

One iteration (:meth:`GailTrainer.iteration`):

1. sample ``t_max`` steps of the *current* policy in a batched env (trajectories tau_i ~ pi_theta_i);
2. update the discriminator omega_i -> omega_{i+1} for ``disc_steps`` minibatches of eq. (1) (the
   corrected sign, :func:`~maniskill_recon.policies.imitation.discriminator_loss`): expert pairs
   against the pairs just sampled;
3. reward every sampled pair with the *updated* discriminator (:func:`imitation_reward`), add
   ``env_reward_coef`` times the env reward (0 by default: pure imitation), take n-step returns and
   one advantage actor-critic step (:func:`~maniskill_recon.policies.actor_critic.actor_critic_loss`,
   the same step as A3C's) on them.

Reward form. ``-log(1 - D)`` (the classic GAIL reward, >= 0) pays the policy for every step it stays
in an episode; here an episode ends when the target is reached, so that reward teaches the policy not
to finish. The default ``logit`` = ``log D - log(1 - D)`` (the AIRL form) is negative on pairs that
look like the policy's and positive on expert-like pairs, with no such bias; ``softplus`` keeps the
classic form for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from maniskill_recon.policies.actor_critic import actor_critic_loss, param_groups
from maniskill_recon.policies.curriculum import Stream
from maniskill_recon.policies.expert import ObsBatch, take_obs
from maniskill_recon.policies.imitation import discriminator_loss
from maniskill_recon.policies.network import Discriminator, SequencePolicy
from maniskill_recon.policies.rollout import EpisodeTracker, Rollout, collect_rollout, nstep_returns

REWARD_FORMS = ("logit", "softplus")


@dataclass
class GailSettings:
    """Rates and sizes of the adversarial loop (``baselines/gail.py`` exposes each as an option)."""

    t_max: int = 24
    gamma: float = 0.5
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    disc_lr: float = 1e-3
    disc_steps: int = 4
    disc_batch_size: int = 64
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 1.0
    reward_form: str = "logit"
    gail_coef: float = 1.0
    env_reward_coef: float = 0.0


def imitation_reward(disc: Discriminator, obs: ObsBatch, actions: torch.Tensor, form: str) -> torch.Tensor:
    """(B,) the discriminator's reward of (s, a) pairs, no gradient (see the module docstring)."""
    if form not in REWARD_FORMS:
        raise ValueError(f"reward form must be one of {', '.join(REWARD_FORMS)} (got {form!r})")
    with torch.no_grad():
        z = disc.logits(obs, actions)
        return z if form == "logit" else F.softplus(z)


def gail_returns(
    ro: Rollout, disc: Discriminator, bootstrap: torch.Tensor, s: GailSettings
) -> tuple[torch.Tensor, torch.Tensor]:
    """(rewards, returns), each (T, B): the discriminator's reward (+ the scaled env reward) of a
    roll-out, and its n-step returns bootstrapped from ``bootstrap`` (V of the last observation).

    The truncation bootstrap ``gamma V(final)`` that :func:`collect_rollout` folded into the env
    reward is kept whatever ``env_reward_coef`` is.
    """
    r_disc = imitation_reward(disc, ro.obs, ro.actions.flatten(), s.reward_form).view_as(ro.rewards)
    rewards = s.env_reward_coef * (ro.rewards - ro.boot) + s.gail_coef * r_disc + ro.boot
    return rewards, nstep_returns(rewards, ro.dones, bootstrap, s.gamma)


class GailTrainer:
    """The policy, the discriminator and their optimisers; :meth:`iteration` is one round of Alg. 1."""

    def __init__(
        self, policy: SequencePolicy, disc: Discriminator, settings: GailSettings, seed: int
    ) -> None:
        self.policy, self.disc, self.s = policy.train(), disc.train(), settings
        self.opt = torch.optim.Adam(param_groups(policy, settings.actor_lr, settings.critic_lr))
        self.disc_opt = torch.optim.Adam(disc.parameters(), lr=settings.disc_lr)
        self.gen = torch.Generator().manual_seed(seed)
        self.trackers: dict[int, EpisodeTracker] = {}

    def discriminator_step(self, stream: Stream, ro: Rollout) -> dict[str, float]:
        """``disc_steps`` minibatches of eq. (1): the stream's expert pairs against the roll-out's."""
        assert stream.expert is not None, "GAIL needs expert data in every stream"
        s, stats = self.s, {}
        actions = ro.actions.flatten()
        for _ in range(s.disc_steps):
            eo, ea = stream.expert.sample(s.disc_batch_size, self.gen)
            idx = torch.randint(len(actions), (s.disc_batch_size,), generator=self.gen)
            loss, stats = discriminator_loss(self.disc, eo, ea, take_obs(ro.obs, idx), actions[idx])
            self.disc_opt.zero_grad()
            loss.backward()
            self.disc_opt.step()
        return stats

    def iteration(self, stream: Stream) -> dict[str, Any]:
        """Sample, update D, update pi on D's reward; returns the losses, rewards and finished episodes."""
        s = self.s
        tracker = self.trackers.setdefault(id(stream.env), EpisodeTracker(stream.env.num_envs))
        ro = collect_rollout(self.policy, stream.env, stream.obs, s.t_max, s.gamma, self.gen, tracker=tracker)
        stream.obs = ro.last_obs
        d_stats = self.discriminator_step(stream, ro)
        with torch.no_grad():
            bootstrap = self.policy(ro.last_obs).value
        rewards, returns = gail_returns(ro, self.disc, bootstrap, s)
        loss, parts = actor_critic_loss(
            self.policy,
            ro.obs,
            ro.actions.flatten(),
            returns.flatten(),
            s.value_coef,
            s.entropy_coef,
            norm_adv=True,
        )
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), s.max_grad_norm)
        self.opt.step()
        return {
            **parts,
            "disc_loss": d_stats["loss"],
            "disc_accuracy": d_stats["accuracy"],
            "imitation_reward": float(rewards.mean()),
            "return_mean": float(returns.mean()),
            "steps": int(ro.actions.numel()),
            "episodes": ro.episodes,
        }

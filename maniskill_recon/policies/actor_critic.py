"""The advantage actor-critic step that A3C (``baselines/a3c.py``) and GAIL's policy update share.

Alg. 1's inner loop: n-step returns ``R`` (:func:`~maniskill_recon.policies.rollout.nstep_returns`),
then the gradient of ``-log pi(a|s) (R - V(s)) + c_v (R - V(s))^2 / 2 - c_e H(pi(s))``. Table I gives
the actor and the critic their own learning rates (:func:`param_groups`).
"""

from __future__ import annotations

from typing import Any

import torch

from maniskill_recon.policies.expert import ObsBatch
from maniskill_recon.policies.network import SequencePolicy


def param_groups(model: SequencePolicy, actor_lr: float, critic_lr: float) -> list[dict[str, Any]]:
    """Table I's two learning rates: the value head at ``critic_lr``, everything else at ``actor_lr``."""
    critic = {id(p) for p in model.value_head.parameters()}
    return [
        {"params": [p for p in model.parameters() if id(p) not in critic], "lr": actor_lr},
        {"params": list(model.value_head.parameters()), "lr": critic_lr},
    ]


def actor_critic_loss(
    model: SequencePolicy,
    obs: ObsBatch,
    actions: torch.Tensor,
    returns: torch.Tensor,
    value_coef: float,
    entropy_coef: float,
    norm_adv: bool = False,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one A3C/A2C update on flat (T*B) ``obs``, ``actions`` and ``returns``; and its parts.

    ``norm_adv`` standardises the advantages of the batch (GAIL's rewards change scale as the
    discriminator sharpens; a fixed step size then either crawls or blows up).
    """
    out = model(obs)
    logp = SequencePolicy.log_prob(out, actions)
    adv = returns - out.value.detach()
    if norm_adv and len(adv) > 1:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    loss_pi = -(logp * adv).mean()
    loss_v = 0.5 * (returns - out.value).pow(2).mean()
    entropy = SequencePolicy.entropy(out).mean()
    loss = loss_pi + value_coef * loss_v - entropy_coef * entropy
    return loss, {"loss_pi": loss_pi.item(), "loss_v": loss_v.item(), "entropy": entropy.item()}

"""Planners from learned policies: greedy masked roll-outs and policy-guided beam search.

``il``, ``il_a3c``, ``il_a3c_goal``, ``a3c``, ``ppo``, ``sac``, ``il_ppo``, ``il_sac``: the released
checkpoint (``assets/checkpoints/<name>.safetensors``, from ``recon bench learning`` or the README's
commands) acts greedily with the legal-action mask until the target is reached, a state repeats or
the step limit (4N) is hit. ``il_a3c`` is trained on default16's target only (the paper's task);
``il_a3c_goal`` is the paper's pipeline on random targets (8-24 modules, seed 1 of
``recon bench learning --targets random``, leaderboard/learning.md): it generalises to unseen targets,
and on default16 itself it is the weaker one (its bundled task loops; 17 of 20 depth-16 scrambles
against ``il_a3c``'s 19).
``il_a3c_beam``: beam search whose children are the policy's top moves of every beam state, ranked by
(LB after the move, summed policy log-probability), duplicate states dropped; the shorter of its plan
and the greedy roll-out's. It measures what search adds to a learned policy.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from maniskill_recon.envs.action_layout import decode
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.moves import Move
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners.base import Deadline, PlanResult, register

CHECKPOINT_DIR = Path(
    os.environ.get("RECON_CHECKPOINTS", Path(__file__).resolve().parents[2] / "assets" / "checkpoints")
)
_MODELS: dict[str, torch.nn.Module] = {}


def load_policy(name: str) -> torch.nn.Module:
    """The released policy ``name`` (cached); a clear error when it is not there."""
    if name not in _MODELS:
        from maniskill_recon.policies.checkpoint import load_checkpoint

        path = CHECKPOINT_DIR / f"{name}.safetensors"
        if not path.exists():
            raise ReconError(f"no released checkpoint {path} (train it with baselines/, see README)")
        _MODELS[name], _ = load_checkpoint(path)
    return _MODELS[name]


def _obs(task: Task, config: Configuration) -> dict[str, torch.Tensor]:
    from maniskill_recon.policies.expert import encode_observation
    from maniskill_recon.policies.network import as_batch

    return as_batch(encode_observation(task, config))


def _move(config: Configuration, action: int) -> Move:
    i, j, k, o = decode(len(config), action)
    return Move.make(config.ids[i], config.ids[j], k, o)


def policy_greedy(
    task: Task, model: torch.nn.Module, name: str, time_limit: float | None = None
) -> PlanResult:
    """``model``'s greedy roll-out; on failure ``info["partial_plan"]`` holds the moves it made."""
    deadline = Deadline(time_limit)
    config, moves, seen = task.initial, [], {task.initial}
    lb = task.lower_bound()

    def stopped(why: str) -> PlanResult:
        return PlanResult(
            name,
            None,
            lb,
            False,
            deadline.elapsed(),
            len(moves),
            {"stopped": why, "partial_plan": Plan(task.name, moves)},
        )

    with torch.no_grad():
        while not task.target.is_reached(config):
            if len(moves) >= 4 * len(config) or deadline.expired():
                return stopped("limit")
            move = _move(config, int(model.act(_obs(task, config), deterministic=True)[0]))
            config = config.apply(move)  # the mask makes every action legal; apply() re-checks it
            moves.append(move)
            if config in seen:
                return stopped("loop")
            seen.add(config)
    return PlanResult(name, Plan(task.name, moves), lb, len(moves) == lb, deadline.elapsed(), len(moves))


def policy_beam(
    task: Task,
    model: torch.nn.Module,
    name: str,
    time_limit: float | None = None,
    width: int = 16,
    top_k: int = 8,
) -> PlanResult:
    """Beam search over ``model``'s ``top_k`` moves of each of ``width`` states (see the module doc)."""
    deadline = Deadline(10.0 if time_limit is None else time_limit)
    lb = task.lower_bound()
    beam: list[tuple[float, Configuration, list[Move]]] = [(0.0, task.initial, [])]
    seen = {task.initial}
    expanded = 0
    with torch.no_grad():
        for _ in range(4 * task.num_modules):
            if deadline.expired():
                break
            from maniskill_recon.policies.expert import encode_observation
            from maniskill_recon.policies.network import as_batch

            obs = as_batch([encode_observation(task, c) for _, c, _ in beam])
            logp = model.policy_logits(obs).log_softmax(-1)
            top = logp.topk(min(top_k, logp.shape[1]), dim=-1)
            expanded += len(beam)
            children = []
            for b, (score, config, moves) in enumerate(beam):
                for lp, a in zip(top.values[b].tolist(), top.indices[b].tolist(), strict=True):
                    if not np.isfinite(lp):
                        continue
                    child = config.apply(_move(config, a))
                    if child in seen:
                        continue
                    seen.add(child)
                    plan = moves + [_move(config, a)]
                    if task.target.is_reached(child):
                        return PlanResult(
                            name,
                            Plan(task.name, plan),
                            lb,
                            len(plan) == lb,
                            deadline.elapsed(),
                            expanded,
                        )
                    children.append((task.target.lower_bound(child), score - lp, child, plan))
            if not children:
                break
            children.sort(key=lambda c: (c[0], c[1]))
            beam = [(s, c, p) for _, s, c, p in children[:width]]
    return PlanResult(name, None, lb, False, deadline.elapsed(), expanded, {"stopped": True})


def _greedy_planner(name: str, doc: str) -> None:
    def planner(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
        return policy_greedy(task, load_policy(name), name, time_limit)

    planner.__doc__ = f"``{name}``: {doc}, greedy with the mask."
    register(name)(planner)


for _name, _doc in [
    ("il", "the behaviour-cloned (IL) policy"),
    ("il_a3c", "the IL + A3C policy (the paper's method)"),
    ("il_a3c_goal", "the IL + GAIL + A3C policy trained on random targets (goal-conditioned)"),
    ("a3c", "A3C from scratch"),
    ("ppo", "PPO from scratch"),
    ("sac", "discrete SAC from scratch"),
    ("il_ppo", "PPO from the IL policy"),
    ("il_sac", "discrete SAC from the IL policy"),
]:
    _greedy_planner(_name, _doc)


@register("il_a3c_beam")
def il_a3c_beam_planner(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """``il_a3c_beam``: beam search over the IL + A3C policy's top moves (or its greedy plan if shorter)."""
    deadline = Deadline(10.0 if time_limit is None else time_limit)
    model = load_policy("il_a3c")
    greedy = policy_greedy(task, model, "il_a3c", deadline.remaining())
    beam = policy_beam(task, model, "il_a3c_beam", deadline.remaining())
    found = [r for r in (beam, greedy) if r.plan is not None]
    if not found:
        return PlanResult("il_a3c_beam", None, task.lower_bound(), False, deadline.elapsed(), beam.expanded)
    pick = min(found, key=lambda r: len(r.plan.moves))
    return PlanResult(
        "il_a3c_beam",
        pick.plan,
        pick.lower_bound,
        pick.optimal,
        deadline.elapsed(),
        beam.expanded + greedy.expanded,
    )

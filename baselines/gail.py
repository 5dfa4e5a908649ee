"""GAIL, the imitation stage of the paper's Algorithm 1 (Sec. IV.A, eq. 1), one readable script.

Alternates, on trajectories of the *current* policy: discriminator updates with the corrected eq. (1)
and an advantage actor-critic policy step on the discriminator's reward
(:mod:`maniskill_recon.policies.gail` explains the loop and the reward form). Expert data: reversed
random walks to the training targets (the paper's generator), refreshed with them.

``--init`` starts from a BC policy (``baselines/il.py``): the method ``bc+gail``; without it the policy
starts untrained (``gail``). ``a3c.py --init runs/gail/policy.safetensors`` then runs the RL stage
(the paper's ``bc+gail+a3c``; ``--gail --disc runs/gail/discriminator.safetensors`` adds this
discriminator's reward there). ``--targets random`` trains goal-conditioned on random targets
(:mod:`maniskill_recon.policies.curriculum`). Writes ``policy.safetensors`` and
``discriminator.safetensors`` (sidecars with the training record), ``summary.json``; ``--resume``
continues. Deterministic for a seed on CPU.

    python baselines/gail.py --task example-L4 --scramble-max 2 --total-steps 20000
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import torch
import tyro

from maniskill_recon.policies.checkpoint import load_checkpoint
from maniskill_recon.policies.curriculum import TrainingDistribution, evaluation_source
from maniskill_recon.policies.gail import GailSettings, GailTrainer
from maniskill_recon.policies.network import Discriminator, NetConfig, SequencePolicy
from maniskill_recon.policies.rollout import (
    evaluate_policy,
    load_init,
    load_training_state,
    save_training_state,
    seed_everything,
    set_torch_threads,
)
from maniskill_recon.policies.run_args import RLArgs, finish_run, tensorboard_writer
from maniskill_recon.policies.training_record import extend, read_record, stage


@dataclass
class Args(RLArgs):
    exp_name: str = "gail"
    total_steps: int = 200_000
    num_envs: int = 32
    """batched envs per module count"""
    t_max: int = 24
    """roll-out length per iteration (Table I, 'footsteps')"""
    gamma: float = 0.5
    """discount of the imitation returns: the discriminator pays every move, a short horizon suffices
    (0.99 made the returns of the near-random early policy mostly noise; see the tuning note)"""
    actor_lr: float = 1e-3
    """policy learning rate (non-value parameters)"""
    critic_lr: float = 1e-3
    """value head learning rate"""
    disc_lr: float = 1e-3
    """discriminator learning rate"""
    disc_steps: int = 4
    """discriminator minibatches per iteration"""
    disc_batch_size: int = 64
    """discriminator minibatch (Table I: 64)"""
    entropy_coef: float = 0.01
    """entropy bonus weight"""
    reward_form: str = "logit"
    """discriminator reward: 'logit' (log D - log(1 - D)) or 'softplus' (-log(1 - D))"""
    gail_coef: float = 1.0
    """weight of the discriminator reward"""
    env_reward_coef: float = 0.0
    """weight of the env reward beside it (0: pure imitation)"""
    expert_walks: int = 256
    """reversed walks of expert data per module count (drawn again with every new bank of targets)"""


def settings(args: Args) -> GailSettings:
    """The loop's settings: every :class:`GailSettings` field the arguments name, defaults otherwise."""
    return GailSettings(
        **{f.name: getattr(args, f.name) for f in fields(GailSettings) if hasattr(args, f.name)}
    )


def main(args: Args) -> dict[str, Any]:
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    if args.resume:
        policy = load_checkpoint(run_dir / "policy.safetensors")[0]
        disc = load_checkpoint(run_dir / "discriminator.safetensors")[0]
        base_record = read_record(run_dir / "policy.safetensors")[:-1]
    else:
        policy = load_init(args.init) if args.init else SequencePolicy(NetConfig(dim=args.dim))
        torch.manual_seed(args.seed + 1)
        disc = Discriminator(policy.config)  # type: ignore[arg-type]
        base_record = extend(args.init, {})[:-1]
    trainer = GailTrainer(policy, disc, settings(args), args.seed)  # type: ignore[arg-type]
    step = 0
    if args.resume:
        step = load_training_state(run_dir, trainer.policy, trainer.opt)
        load_training_state(run_dir, trainer.disc, trainer.disc_opt, name="discriminator")  # type: ignore[arg-type]
        trainer.gen.manual_seed(args.seed + step)
    start_step = step
    dist = TrainingDistribution(
        args, args.num_envs, args.seed + step, args.max_episode_steps, expert_walks=args.expert_walks
    )
    eval_source = evaluation_source(args)
    writer = tensorboard_writer(args, run_dir)
    from tqdm import tqdm

    pbar = tqdm(total=args.total_steps, initial=step, disable=not args.progress, desc="gail")
    history: list[dict[str, float]] = []
    rates = {"actor_lr": args.actor_lr, "critic_lr": args.critic_lr, "disc_lr": args.disc_lr}

    def evaluate_and_save() -> dict[str, float]:
        result = evaluate_policy(
            trainer.policy, eval_source, args.eval_episodes, max_steps=args.max_episode_steps
        )
        result["step"] = step
        history.append(result)
        if writer:
            for k, v in result.items():
                writer.add_scalar(f"eval/{k}", v, step)
        record = [
            *base_record,
            stage(
                "gail",
                args,
                step,
                rates,
                args.init,
                reward_form=args.reward_form,
                env_reward_coef=args.env_reward_coef,
                targets=args.targets,
            ),
        ]
        save_training_state(
            run_dir,
            trainer.disc,
            trainer.disc_opt,
            step,  # type: ignore[arg-type]
            {"algo": "gail", "training": record},
            name="discriminator",
        )
        save_training_state(
            run_dir,
            trainer.policy,
            trainer.opt,
            step,
            {"algo": "gail", "task": args.task, "eval": result, "training": record},
        )
        pbar.set_postfix(success=f"{result['success_rate']:.2f}")
        trainer.policy.train()
        return result

    if step == 0:
        evaluate_and_save()
    t0 = time.time()
    next_eval = (step // args.eval_interval + 1) * args.eval_interval
    while step < args.total_steps:
        stats = trainer.iteration(dist.next(step / args.total_steps))
        step += stats["steps"]
        pbar.update(stats["steps"])
        if writer:
            for k in ("loss_pi", "loss_v", "entropy", "disc_loss", "disc_accuracy", "imitation_reward"):
                writer.add_scalar(f"gail/{k}", stats[k], step)
            for ep in stats["episodes"]:
                writer.add_scalar("charts/success", ep["success"], step)
                writer.add_scalar("charts/episodic_length", ep["length"], step)
        if step >= next_eval:
            next_eval = (step // args.eval_interval + 1) * args.eval_interval
            evaluate_and_save()
    wall = time.time() - t0
    final = history[-1] if history and history[-1]["step"] == step else evaluate_and_save()
    return finish_run("gail", run_dir, start_step, step, final, history, wall, pbar, writer)


if __name__ == "__main__":
    summary = main(tyro.cli(Args))
    print({k: v for k, v in summary.items() if k != "history"}, file=sys.stderr)

"""The IL stage of the paper's Algorithm 1 (Sec. IV.A): behaviour cloning + GAIL discriminator training.

1. Expert data: reversed random walks from the target
   (:class:`~maniskill_recon.policies.expert.ExpertDataset`), walk lengths ("step size f") uniform
   in ``[walk_min, walk_max]``.
2. Behaviour cloning of the goal-conditioned masked policy on those pairs (its initialisation).
3. GAIL discriminator (Alg. 1's first loop): for ``gail_rounds`` rounds, sample trajectories of the
   current policy in the batched env and update D with the (corrected) eq. (1).

Writes ``{run_dir}/policy.safetensors`` (the ``--init`` of ``a3c.py``/``ppo.py``) and
``{run_dir}/discriminator.safetensors`` (their ``--gail`` reward), each with its JSON sidecar, plus
TensorBoard logs and ``summary.json``. Deterministic for a seed on CPU.

    python baselines/il.py --task example-L4 --scramble-max 2 --walk-max 2
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import tyro

from maniskill_recon.envs.task_sources import ScrambleSource
from maniskill_recon.policies.checkpoint import save_checkpoint
from maniskill_recon.policies.curriculum import TrainingDistribution, evaluation_source
from maniskill_recon.policies.expert import ExpertDataset
from maniskill_recon.policies.imitation import collect_pairs, train_bc, train_discriminator
from maniskill_recon.policies.network import Discriminator, NetConfig, SequencePolicy
from maniskill_recon.policies.rollout import (
    evaluate_policy,
    make_env,
    make_source,
    seed_everything,
    set_torch_threads,
    write_json,
)
from maniskill_recon.policies.run_args import RunArgs, tensorboard_writer
from maniskill_recon.policies.training_record import stage


@dataclass
class Args(RunArgs):
    exp_name: str = "il"
    num_walks: int = 2000
    """reversed random walks of expert data (per module count with ``--targets random``)"""
    walk_max: int = 8
    """longest expert walk (step size f)"""
    bc_steps: int = 2000
    """behaviour-cloning Adam steps"""
    bc_batch_size: int = 128
    """behaviour-cloning minibatch"""
    bc_lr: float = 3e-3
    """behaviour-cloning learning rate (cosine-annealed)"""
    gail_rounds: int = 10
    """GAIL rounds: sample policy trajectories, then update the discriminator"""
    gail_envs: int = 32
    """batched envs of the policy rollouts"""
    gail_rollout_steps: int = 24
    """steps per round and env"""
    disc_steps: int = 50
    """discriminator Adam steps per round"""
    disc_batch_size: int = 64
    """discriminator minibatch (Table I: 64)"""
    disc_lr: float = 1e-3
    """discriminator learning rate"""


def main(args: Args) -> dict[str, Any]:
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    writer = tensorboard_writer(args, run_dir)
    t0 = time.time()
    source = evaluation_source(args)
    if args.targets == "task":
        base = make_source(args.task, args.scramble_min, args.scramble_max)
        base = base.base if isinstance(base, ScrambleSource) else base.tasks[0]  # type: ignore[attr-defined]
        datasets = [
            ExpertDataset.reversed_walks(base, args.num_walks, args.walk_min, args.walk_max, seed=args.seed)
        ]
        disc_env = make_env(source, args.gail_envs, args.seed)
    else:  # one data set per module count, each over many random targets
        dist = TrainingDistribution(args, args.gail_envs, args.seed, expert_walks=args.num_walks)
        datasets = [s.expert for s in dist.streams]  # type: ignore[misc]
        disc_env = dist.streams[0].env
    data = datasets[0]
    torch.manual_seed(args.seed)
    policy = SequencePolicy(NetConfig(dim=args.dim))
    bc = train_bc(policy, datasets, args.bc_steps, args.bc_batch_size, args.bc_lr, seed=args.seed)
    if writer:
        for i, s in enumerate(bc):
            writer.add_scalar("bc/loss", s["loss"], i)
            writer.add_scalar("bc/agreement", s["agreement"], i)
    bc_eval = evaluate_policy(policy, source, args.eval_episodes, max_steps=None)

    torch.manual_seed(args.seed + 1)
    disc = Discriminator(NetConfig(dim=args.dim))
    gen = torch.Generator().manual_seed(args.seed)
    obs, disc_stats = None, []
    for r in range(args.gail_rounds):
        p_obs, p_act, obs = collect_pairs(policy, disc_env, args.gail_rollout_steps, generator=gen, obs=obs)
        hist = train_discriminator(
            disc, data, p_obs, p_act, args.disc_steps, args.disc_batch_size, args.disc_lr, seed=args.seed + r
        )
        disc_stats.append(hist[-1])
        if writer:
            writer.add_scalar("gail/disc_loss", hist[-1]["loss"], r)
            writer.add_scalar("gail/disc_accuracy", hist[-1]["accuracy"], r)
    record = [
        stage(
            "bc",
            args,
            args.bc_steps,
            {"bc_lr": args.bc_lr},
            expert_pairs=sum(len(d) for d in datasets),
            steps_unit="optimiser steps",
        )
    ]
    extra = {"task": args.task, "seed": args.seed, "bc_eval": bc_eval, "training": record}
    save_checkpoint(policy, run_dir / "policy.safetensors", extra={"algo": "bc", **extra})
    # the discriminator of the fixed BC policy (not adversarial: ``baselines/gail.py`` is the GAIL stage)
    disc_record = [stage("disc-vs-bc", args, args.gail_rounds * args.disc_steps, {"disc_lr": args.disc_lr})]
    save_checkpoint(
        disc, run_dir / "discriminator.safetensors", extra={**extra, "algo": "disc", "training": disc_record}
    )
    summary = {
        "algo": "il",
        "expert_pairs": sum(len(d) for d in datasets),
        "bc_final": bc[-1],
        "bc_eval": bc_eval,
        "disc_final": disc_stats[-1] if disc_stats else None,
        "wall_s": time.time() - t0,
        "run_dir": str(run_dir),
        "args": asdict(args),
    }
    write_json(run_dir / "summary.json", summary)
    if writer:
        writer.add_scalar("eval/success_rate", bc_eval["success_rate"], 0)
        writer.close()
    return summary


if __name__ == "__main__":
    print(main(tyro.cli(Args)), file=sys.stderr)

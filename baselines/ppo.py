"""Masked PPO for ``SpacecraftReconfig-v1`` on the natively batched torch env, one readable script.

CleanRL-style PPO (clipped surrogate, GAE, minibatch epochs, value and entropy terms, advantage
normalisation, linear learning-rate annealing) with the same goal-conditioned masked network as A3C
(:class:`~maniskill_recon.policies.network.SequencePolicy`): illegal moves get probability 0 from the
env's ``move_mask``; log-probabilities and entropies use the factorised policy p(i,j,k) p(o|i,j,k).

Why hand-written instead of sb3-contrib's ``MaskablePPO``: that needs numpy ``Dict`` observations
(a GPU/torch batched env would be copied to numpy and back every step) and a flat mask of N*N*144
booleans per step (36,864 per step for 16 modules, rebuilt into a distribution over all of them),
which is slow here; this script keeps everything in torch and never builds the flat logits.

Options: ``--init`` starts from an IL checkpoint (``baselines/il.py``), ``--gail`` adds the IL
discriminator's reward ``-log(1 - D)``; ``--resume`` continues a run from its checkpoint.
Deterministic for a seed on CPU.

    python baselines/ppo.py --task example-L4 --scramble-max 2 --init runs/il/policy.safetensors
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import tyro

from maniskill_recon.policies.checkpoint import load_checkpoint
from maniskill_recon.policies.curriculum import TrainingDistribution, evaluation_source
from maniskill_recon.policies.expert import take_obs
from maniskill_recon.policies.network import NetConfig, SequencePolicy
from maniskill_recon.policies.rollout import (
    EpisodeTracker,
    collect_rollout,
    evaluate_policy,
    gae,
    gail_reward_fn,
    load_discriminator,
    load_init,
    load_training_state,
    save_training_state,
    seed_everything,
    set_torch_threads,
)
from maniskill_recon.policies.run_args import GailRLArgs, finish_run, tensorboard_writer
from maniskill_recon.policies.training_record import read_record, stage


@dataclass
class Args(GailRLArgs):
    exp_name: str = "ppo"
    num_envs: int = 32
    """batched envs"""
    num_steps: int = 24
    """rollout length per env and update"""
    learning_rate: float = 3e-4
    """Adam learning rate"""
    anneal_lr: bool = True
    """anneal the learning rate linearly to 0 over ``total_steps``"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    num_minibatches: int = 4
    """minibatches per epoch"""
    update_epochs: int = 4
    """epochs over each rollout"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    clip_coef: float = 0.2
    """surrogate clipping"""
    ent_coef: float = 0.01
    """entropy bonus weight"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    target_kl: float | None = None
    """stop an update's epochs early above this approximate KL"""


def main(args: Args) -> dict[str, Any]:
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    source = evaluation_source(args)
    base_record = read_record(args.init)
    if args.resume:
        agent = load_checkpoint(run_dir / "policy.safetensors")[0].train()
        base_record = read_record(run_dir / "policy.safetensors")[:-1]
    else:
        agent = load_init(args.init) if args.init else SequencePolicy(NetConfig(dim=args.dim)).train()
    opt = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    step = load_training_state(run_dir, agent, opt) if args.resume else 0
    start_step = step
    reward_fn = None
    if args.gail:
        disc = args.disc or (
            str(Path(args.init).with_name("discriminator.safetensors")) if args.init else None
        )
        if disc is None:
            raise SystemExit(
                "--gail needs --disc, or an --init checkpoint with discriminator.safetensors beside it"
            )
        reward_fn = gail_reward_fn(load_discriminator(disc), args.gail_coef)
    # a resumed run draws fresh episodes and samples (seeded by the step), still deterministic
    run_seed = args.seed + step
    dist = TrainingDistribution(args, args.num_envs, run_seed, args.max_episode_steps)
    gen = torch.Generator().manual_seed(run_seed)
    trackers = [EpisodeTracker(args.num_envs) for _ in dist.streams]
    batch = args.num_envs * args.num_steps
    mb_size = batch // args.num_minibatches

    writer = tensorboard_writer(args, run_dir)
    from tqdm import tqdm

    pbar = tqdm(total=args.total_steps, initial=step, disable=not args.progress, desc="ppo")
    history: list[dict[str, float]] = []

    def evaluate_and_save() -> dict[str, float]:
        result = evaluate_policy(agent, source, args.eval_episodes, max_steps=args.max_episode_steps)
        result["step"] = step
        history.append(result)
        if writer:
            for k, v in result.items():
                writer.add_scalar(f"eval/{k}", v, step)
        record = [
            *base_record,
            stage("ppo", args, step, {"learning_rate": args.learning_rate}, args.init, gail_reward=args.gail),
        ]
        extra = {"algo": "ppo", "task": args.task, "eval": result, "training": record}
        save_training_state(run_dir, agent, opt, step, extra)
        pbar.set_postfix(success=f"{result['success_rate']:.2f}")
        return result

    if step == 0:  # the starting point of the learning curve (the IL policy's level with --init)
        evaluate_and_save()
    t0 = time.time()
    next_eval = (step // args.eval_interval + 1) * args.eval_interval
    while step < args.total_steps:
        if args.anneal_lr:
            opt.param_groups[0]["lr"] = args.learning_rate * max(1.0 - step / args.total_steps, 0.0)
        agent.eval()
        k = dist.turn % len(dist.streams)
        stream = dist.next(step / args.total_steps)
        ro = collect_rollout(
            agent,
            stream.env,
            stream.obs,
            args.num_steps,
            args.gamma,
            gen,
            reward_fn=reward_fn,
            tracker=trackers[k],
        )
        obs = stream.obs = ro.last_obs
        step += batch
        pbar.update(batch)
        with torch.no_grad():
            advantages, returns = gae(
                ro.rewards, ro.values, ro.dones, agent(obs).value, args.gamma, args.gae_lambda
            )
        b_actions, b_logp = ro.actions.flatten(), ro.log_probs.flatten()
        b_adv, b_ret, b_val = advantages.flatten(), returns.flatten(), ro.values.flatten()
        agent.train()
        clipfracs, approx_kl = [], torch.zeros(())
        for _ in range(args.update_epochs):
            order = torch.randperm(batch, generator=gen)
            for start in range(0, batch, mb_size):
                idx = order[start : start + mb_size]
                out = agent(take_obs(ro.obs, idx))
                logp = SequencePolicy.log_prob(out, b_actions[idx])
                logratio = logp - b_logp[idx]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > args.clip_coef).float().mean().item())
                mb_adv = b_adv[idx]
                if args.norm_adv and len(idx) > 1:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(
                    -mb_adv * ratio, -mb_adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                ).mean()
                v_loss = 0.5 * (out.value - b_ret[idx]).pow(2).mean()
                entropy = SequencePolicy.entropy(out).mean()
                loss = pg_loss - args.ent_coef * entropy + args.vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                opt.step()
            if args.target_kl is not None and approx_kl > args.target_kl:
                break
        if writer:
            var_y = b_ret.var()
            explained = float("nan") if var_y == 0 else float(1 - (b_ret - b_val).var() / var_y)
            for k, v in {
                "losses/policy_loss": pg_loss.item(),
                "losses/value_loss": v_loss.item(),
                "losses/entropy": entropy.item(),
                "losses/approx_kl": approx_kl.item(),
                "losses/clipfrac": sum(clipfracs) / len(clipfracs),
                "losses/explained_variance": explained,
                "charts/learning_rate": opt.param_groups[0]["lr"],
                "charts/SPS": (step - start_step) / max(time.time() - t0, 1e-9),
            }.items():
                writer.add_scalar(k, v, step)
            for ep in ro.episodes:
                writer.add_scalar("charts/episodic_return", ep["return"], step)
                writer.add_scalar("charts/episodic_length", ep["length"], step)
                writer.add_scalar("charts/success", ep["success"], step)
        if step >= next_eval:
            next_eval = (step // args.eval_interval + 1) * args.eval_interval
            evaluate_and_save()
    wall = time.time() - t0
    agent.eval()
    final = history[-1] if history and history[-1]["step"] == step else evaluate_and_save()
    return finish_run("ppo", run_dir, start_step, step, final, history, wall, pbar, writer)


if __name__ == "__main__":
    summary = main(tyro.cli(Args))
    print({k: v for k, v in summary.items() if k != "history"}, file=sys.stderr)

"""PPO for the low-level carry ``SpacecraftHandling-v1`` on state observations, continuous actions.

CleanRL / ManiSkill-style (``mani_skill/examples/baselines/ppo/ppo.py``): clipped surrogate, GAE,
minibatch epochs, value and (optional) entropy terms, advantage normalisation, linear learning-rate
annealing, truncated episodes bootstrapped (``r + gamma V(final_obs)``). Actions are
``pd_joint_delta_pos`` by default, the reward ``normalized_dense`` (staged reach / grasp / carry /
dock of :mod:`maniskill_recon.sim.reward`, divided by its maximum 5).

Two ways to run the envs:

- **CPU** (default, ``--sim-backend physx_cpu``): physx_cpu holds one env per process, so
  ``--num-envs`` worker processes run one env each through gymnasium's ``AsyncVectorEnv``
  (:func:`~maniskill_recon.policies.handling_policy.make_cpu_vector_env`)::

      python baselines/ppo_handling.py --num-envs 2 --total-timesteps 100000 --run-dir runs/ppo_handling

- **GPU** (``--sim-backend physx_cuda --num-envs 1024``): ManiSkill's own batched env (one process,
  all envs as sub-scenes of one GPU scene) behind ``ManiSkillVectorEnv``; tensors stay on the GPU::

      python baselines/ppo_handling.py --sim-backend physx_cuda --num-envs 1024 --num-steps 50 \\
          --num-minibatches 32 --total-timesteps 10000000

  This path follows ManiSkill's PPO but has not been run (written on a machine without a GPU); see
  ``scripts/device_check.py`` for the GPU checks of the env itself.

Checkpoints (``policy.safetensors`` + sidecar, ``policy.optim.safetensors``) every
``--checkpoint-interval`` updates and at the end; ``--resume`` continues from them (fresh episodes
seeded by the step: deterministic for a seed and a resume point). The final policy is evaluated
greedily (mean action) on held-out episode seeds (``--eval-seed``, ``--eval-episodes``) and the
result goes to ``summary.json``. Deterministic for a seed on CPU.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tyro

from maniskill_recon.policies.handling_eval import evaluate
from maniskill_recon.policies.handling_policy import (
    CONTROL_MODE,
    ENV_ID,
    REWARD_MODE,
    HandlingPolicy,
    HandlingRunArgs,
    PolicyConfig,
    load_training_state,
    make_cpu_vector_env,
    save_training_state,
)
from maniskill_recon.policies.rollout import seed_everything, set_torch_threads, write_json


@dataclass
class Args(HandlingRunArgs):
    exp_name: str = "ppo_handling"
    sim_backend: str = "physx_cpu"
    """physx_cpu (worker processes, one env each) or physx_cuda (ManiSkill's batched GPU env)"""
    num_envs: int = 2
    """parallel envs: worker processes on the CPU, sub-scenes on the GPU"""
    control_mode: str = CONTROL_MODE
    """the action space"""
    max_episode_steps: int = 500
    """training episode limit (the scripted carry takes about 500 steps)"""
    total_timesteps: int = 100_000
    """env-step budget (over all envs)"""
    num_steps: int = 128
    """rollout length per env and update"""
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    """anneal the learning rate linearly to 0 over ``total_timesteps``"""
    gamma: float = 0.8
    """discount (ManiSkill's PPO default for its dense-reward tasks)"""
    gae_lambda: float = 0.9
    num_minibatches: int = 4
    update_epochs: int = 4
    norm_adv: bool = True
    clip_coef: float = 0.2
    clip_vloss: bool = False
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.1
    """stop an update's epochs early above this approximate KL"""
    reward_scale: float = 1.0
    checkpoint_interval: int = 10
    """updates between two checkpoints"""
    track: bool = False
    """write TensorBoard logs"""


class TorchVecEnv:
    """The vector env as torch tensors on ``device``: the CPU ``AsyncVectorEnv`` of single envs
    or ManiSkill's GPU batch. ``step`` returns (obs, reward, terminated, truncated, final_obs,
    success), ``final_obs`` the true last observation of the envs that just ended (others: obs)."""

    def __init__(self, args: Args) -> None:
        self.gpu = args.sim_backend != "physx_cpu"
        if self.gpu:
            import gymnasium as gym
            from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

            import maniskill_recon  # noqa: F401  (registers the ids)

            env = gym.make(
                ENV_ID,
                num_envs=args.num_envs,
                sim_backend=args.sim_backend,
                obs_mode="state",
                control_mode=args.control_mode,
                reward_mode=REWARD_MODE,
                max_episode_steps=args.max_episode_steps,
            )
            self.env = ManiSkillVectorEnv(env, args.num_envs, ignore_terminations=False, record_metrics=True)
            self.device = torch.device("cuda")
        else:
            self.env = make_cpu_vector_env(args.num_envs, args.control_mode, args.max_episode_steps)
            self.device = torch.device("cpu")
        self.obs_dim = int(np.prod(self.env.single_observation_space.shape))
        self.act_dim = int(np.prod(self.env.single_action_space.shape))

    def _t(self, x: Any, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.as_tensor(
            np.asarray(x) if not torch.is_tensor(x) else x, dtype=dtype, device=self.device
        )

    def reset(self, seed: int) -> torch.Tensor:
        n = self.env.num_envs
        obs, _ = self.env.reset(seed=[seed * 1000 + i for i in range(n)] if not self.gpu else seed)
        return self._t(obs)

    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, ...]:
        act = action if self.gpu else action.cpu().numpy()
        obs, rew, term, trunc, info = self.env.step(act)
        obs, rew = self._t(obs), self._t(rew).reshape(-1)
        term, trunc = self._t(term, torch.bool).reshape(-1), self._t(trunc, torch.bool).reshape(-1)
        done = term | trunc
        final_obs, success = obs.clone(), torch.zeros_like(done)
        if self.gpu and "final_observation" in info:
            final_obs = torch.where(done[:, None], info["final_observation"], obs)
            success = done & info["final_info"]["success"].bool()
        elif not self.gpu and "final_obs" in info:
            for i in np.flatnonzero(info["_final_obs"]):
                final_obs[i] = self._t(info["final_obs"][i])
                success[i] = bool(info["final_info"]["success"][i])
        return obs, rew, term, trunc, final_obs, success

    def close(self) -> None:
        self.env.close()


def main(args: Args) -> dict[str, Any]:
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    run_dir.mkdir(parents=True, exist_ok=True)
    envs = TorchVecEnv(args)
    dev = envs.device
    if args.resume:
        agent, opt, saved = load_training_state(run_dir, args.learning_rate)
        step, history = int(saved["step"]), list(saved.get("history", []))
    else:
        agent = HandlingPolicy(PolicyConfig(envs.obs_dim, envs.act_dim, hidden=args.hidden))
        opt = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
        step, history = 0, []
    agent = agent.to(dev)
    start_step = step
    n, T = args.num_envs, args.num_steps
    batch = n * T
    mb_size = max(batch // args.num_minibatches, 1)
    gen = torch.Generator(device=dev).manual_seed(args.seed + step)  # a resumed run: fresh, seeded draws
    obs = envs.reset(args.seed + step)
    buf_obs = torch.zeros((T, n, envs.obs_dim), device=dev)
    buf_act = torch.zeros((T, n, envs.act_dim), device=dev)
    buf_logp, buf_rew, buf_done, buf_val = (torch.zeros((T, n), device=dev) for _ in range(4))
    writer = None
    if args.track:
        from torch.utils.tensorboard import SummaryWriter  # lazy: TensorBoard is slow to import

        writer = SummaryWriter(str(run_dir))
    from tqdm import tqdm

    pbar = tqdm(total=args.total_timesteps, initial=step, disable=not args.progress, desc="ppo handling")
    done_prev = torch.zeros(n, device=dev)
    ep_ret, ep_len = torch.zeros(n, device=dev), torch.zeros(n, device=dev)
    update, t0 = step // batch, time.time()

    def checkpoint() -> None:
        save_training_state(
            run_dir, agent, opt, step, {"algo": "ppo", "args": asdict(args), "history": history}
        )

    while step < args.total_timesteps:
        if args.anneal_lr:
            opt.param_groups[0]["lr"] = args.learning_rate * max(1.0 - step / args.total_timesteps, 0.0)
        agent.eval()
        finished: list[tuple[float, float, bool]] = []
        for t in range(T):
            buf_obs[t], buf_done[t] = obs, done_prev
            with torch.no_grad():
                d = agent.dist(obs)
                action = d.mean + d.stddev * torch.randn(d.mean.shape, generator=gen, device=dev)
                buf_val[t] = agent.value(obs)
                buf_logp[t] = d.log_prob(action).sum(-1)
            buf_act[t] = action
            obs, rew, term, trunc, final_obs, success = envs.step(action)
            ep_ret += rew
            ep_len += 1
            rew = rew * args.reward_scale
            cut = trunc & ~term
            if bool(cut.any()):  # a cut-off episode's value is not zero: bootstrap from its last obs
                with torch.no_grad():
                    rew = torch.where(cut, rew + args.gamma * agent.value(final_obs), rew)
            buf_rew[t] = rew
            done = term | trunc
            for i in torch.nonzero(done).flatten().tolist():
                finished.append((float(ep_ret[i]), float(ep_len[i]), bool(success[i])))
            ep_ret, ep_len = torch.where(done, 0.0, ep_ret), torch.where(done, 0.0, ep_len)
            done_prev = done.float()
        step += batch
        update += 1
        pbar.update(batch)
        with torch.no_grad():  # GAE
            next_val = agent.value(obs)
            adv = torch.zeros_like(buf_rew)
            last = torch.zeros(n, device=dev)
            for t in reversed(range(T)):
                nonterminal = 1.0 - (done_prev if t == T - 1 else buf_done[t + 1])
                nv = next_val if t == T - 1 else buf_val[t + 1]
                delta = buf_rew[t] + args.gamma * nv * nonterminal - buf_val[t]
                last = delta + args.gamma * args.gae_lambda * nonterminal * last
                adv[t] = last
            ret = adv + buf_val
        b_obs, b_act = buf_obs.reshape(batch, -1), buf_act.reshape(batch, -1)
        b_logp, b_adv, b_ret, b_val = (x.reshape(-1) for x in (buf_logp, adv, ret, buf_val))
        agent.train()
        clipfracs, approx_kl = [], torch.zeros(())
        for _ in range(args.update_epochs):
            order = torch.randperm(batch, generator=gen, device=dev)
            for start in range(0, batch, mb_size):
                idx = order[start : start + mb_size]
                d = agent.dist(b_obs[idx])
                logratio = d.log_prob(b_act[idx]).sum(-1) - b_logp[idx]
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
                v = agent.value(b_obs[idx])
                if args.clip_vloss:
                    v_clip = b_val[idx] + (v - b_val[idx]).clamp(-args.clip_coef, args.clip_coef)
                    v_loss = 0.5 * torch.max((v - b_ret[idx]) ** 2, (v_clip - b_ret[idx]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((v - b_ret[idx]) ** 2).mean()
                entropy = d.entropy().sum(-1).mean()
                loss = pg_loss - args.ent_coef * entropy + args.vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                opt.step()
            if args.target_kl is not None and approx_kl > args.target_kl:
                break
        record = dict(
            step=step,
            episodes=len(finished),
            mean_return=float(np.mean([f[0] for f in finished])) if finished else None,
            success_rate=float(np.mean([f[2] for f in finished])) if finished else None,
            value_loss=v_loss.item(),
            approx_kl=approx_kl.item(),
            clipfrac=float(np.mean(clipfracs)),
            sps=(step - start_step) / max(time.time() - t0, 1e-9),
        )
        history.append(record)
        if writer:
            for k, val in record.items():
                if val is not None and k != "step":
                    writer.add_scalar(f"train/{k}", val, step)
        if record["mean_return"] is not None:
            pbar.set_postfix(ret=f"{record['mean_return']:.2f}", succ=f"{record['success_rate']:.2f}")
        if update % args.checkpoint_interval == 0:
            checkpoint()
    wall = time.time() - t0
    envs.close()
    pbar.close()
    if writer:
        writer.close()
    checkpoint()
    summary: dict[str, Any] = dict(
        algo="ppo", env_id=ENV_ID, seed=args.seed, start_step=start_step, step=step, wall_s=wall,
        steps_per_s=(step - start_step) / max(wall, 1e-9), history=history, run_dir=str(run_dir),
    )  # fmt: skip
    if args.eval_episodes > 0:
        seeds = list(range(args.eval_seed, args.eval_seed + args.eval_episodes))
        summary["eval"] = evaluate(
            f"checkpoint:{run_dir / 'policy.safetensors'}", seeds, args.eval_max_steps,
            workers=args.eval_workers, progress=args.progress, label=f"ppo seed {args.seed}",
        )  # fmt: skip
    write_json(run_dir / "summary.json", summary)
    return summary


if __name__ == "__main__":
    out = main(tyro.cli(Args))
    print({k: v for k, v in out.items() if k not in ("history", "eval")}, file=sys.stderr)
    if "eval" in out:
        print({k: v for k, v in out["eval"].items() if k != "per_episode"}, file=sys.stderr)

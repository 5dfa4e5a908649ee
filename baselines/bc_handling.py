"""Behaviour cloning of the scripted carry on ``SpacecraftHandling-v1``, evaluated in the env.

The demos are ManiSkill trajectories of the scripted solution (``recon demos generate --env
SpacecraftHandling-v1``: ``.h5`` with ``pd_joint_pos`` actions and state observations). The policy
acts in ``pd_joint_delta_pos`` (the action space PPO learns in), so each recorded target becomes the
delta action from the joint positions of its step
(:func:`~maniskill_recon.policies.handling_policy.pos_to_delta`: the ``scripted-delta`` reference of
:mod:`maniskill_recon.policies.handling_eval` replays exactly these actions in closed loop). The
network is the PPO policy's actor (:class:`~maniskill_recon.policies.handling_policy.HandlingPolicy`),
trained by mean-squared error on the observation-scaled inputs, then evaluated greedily on held-out
episode seeds. Without ``--demos`` it first generates ``--demo-count`` demos into the run folder
(resumable: see :func:`maniskill_recon.sim.demos.generate_demos`). Deterministic for a seed on CPU.

    python baselines/bc_handling.py --demos runs/demos/handling --run-dir runs/bc_handling
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tyro

from maniskill_recon.policies.handling_eval import QPOS, evaluate
from maniskill_recon.policies.handling_policy import (
    ENV_ID,
    HandlingPolicy,
    HandlingRunArgs,
    PolicyConfig,
    load_training_state,
    pos_to_delta,
    save_training_state,
)
from maniskill_recon.policies.rollout import seed_everything, set_torch_threads, write_json
from maniskill_recon.sim.demos import MERGED_TRAJECTORY

#: The full step of a ``pd_joint_delta_pos`` action of walker5 (rad; its controller config's bound).
#: Read from the env in :func:`check_delta_scale`, so a change there is caught.
DELTA_SCALE = np.full(5, 0.025)


@dataclass
class Args(HandlingRunArgs):
    exp_name: str = "bc_handling"
    demos: str | None = None
    """a ManiSkill trajectory ``.h5`` (pd_joint_pos), or a folder holding one; none: generate them"""
    demo_count: int = 50
    """demos to generate without ``--demos`` (episode seeds ``demo_seed ..``)"""
    demo_seed: int = 0
    """first episode seed of the generated demos"""
    max_demos: int | None = None
    """use only the first this many trajectories"""
    steps: int = 3000
    """gradient steps"""
    batch_size: int = 256
    learning_rate: float = 1e-3
    checkpoint_interval: int = 1000
    """gradient steps between two checkpoints"""


def find_trajectory(path: str | Path) -> Path:
    """The ``.h5`` of ``path`` (the file itself, or the one merged file of a demo folder)."""
    p = Path(path)
    if p.is_file():
        return p
    if (p / MERGED_TRAJECTORY).is_file():  # a replay beside it adds trajectory.*.h5 files
        return p / MERGED_TRAJECTORY
    found = sorted(p.glob("trajectory.*.h5")) if p.is_dir() else []
    if len(found) != 1:
        raise SystemExit(f"--demos {path}: expected one trajectory.*.h5 file, found {len(found)}")
    return found[0]


def load_demos(
    path: str | Path, max_demos: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
    """(observations ``(n, obs_dim)``, delta actions ``(n, 5)``, facts) of the demos' steps: every
    step's observation with its ``pd_joint_pos`` target turned into the delta from that step's
    joint positions."""
    import h5py

    h5 = find_trajectory(path)
    meta = json.loads(h5.with_suffix(".json").read_text())
    mode = meta["env_info"]["env_kwargs"].get("control_mode")
    if mode != "pd_joint_pos":
        raise SystemExit(f"{h5}: actions in {mode!r}, expected pd_joint_pos demos")
    episodes = meta["episodes"][:max_demos]
    obs, act = [], []
    with h5py.File(h5, "r") as f:
        for ep in episodes:
            g = f[f"traj_{ep['episode_id']}"]
            o, a = np.asarray(g["obs"][:-1], dtype=np.float32), np.asarray(g["actions"], dtype=np.float32)
            obs.append(o)
            act.append(pos_to_delta(a, o[:, QPOS], DELTA_SCALE))
    if not obs:
        raise SystemExit(f"{h5}: no trajectories")
    o, a = np.concatenate(obs), np.concatenate(act)
    facts = dict(
        trajectory=str(h5),
        demos=len(episodes),
        demo_seeds=[int(ep["episode_seed"]) for ep in episodes],
        transitions=len(o),
        clipped_fraction=float((np.abs(a) >= 1.0).any(axis=1).mean()),
    )
    return torch.from_numpy(o), torch.from_numpy(a), facts


def check_delta_scale() -> None:
    """The conversion's step equals the env's controller bound (one env, built and closed)."""
    from maniskill_recon.policies.handling_policy import delta_scale, make_cpu_env

    env = make_cpu_env()
    try:
        scale = delta_scale(env)
    finally:
        env.close()
    if not np.allclose(scale, DELTA_SCALE):
        raise SystemExit(
            f"pd_joint_delta_pos step is {scale.tolist()}, the BC conversion assumes {DELTA_SCALE.tolist()}"
        )


def train(
    args: Args, obs: torch.Tensor, act: torch.Tensor, run_dir: Path, facts: dict[str, Any]
) -> HandlingPolicy:
    """``args.steps`` Adam steps of MSE on random minibatches (resumed from ``run_dir``)."""
    from tqdm import tqdm

    if args.resume:
        model, opt, saved = load_training_state(run_dir, args.learning_rate)
        first = int(saved["step"])
    else:
        model = HandlingPolicy(PolicyConfig(obs.shape[1], act.shape[1], hidden=args.hidden))
        model.set_obs_scaling(obs)
        opt = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
        first = 0
    gen = torch.Generator().manual_seed(args.seed + first)
    model.train()
    loss = torch.zeros(())
    extra = dict(algo="bc", args=asdict(args), demos=facts)
    bar = tqdm(desc="bc handling", disable=not args.progress, initial=first, total=args.steps)
    for step in range(first, args.steps):
        idx = torch.randint(len(obs), (args.batch_size,), generator=gen)
        loss = ((model.mean_action(obs[idx]) - act[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % args.checkpoint_interval == 0:
            save_training_state(run_dir, model, opt, step + 1, {**extra, "loss": loss.item()})
        bar.update(1)
    bar.close()
    save_training_state(run_dir, model, opt, args.steps, {**extra, "loss": loss.item()})
    return model.eval()


def main(args: Args) -> dict[str, Any]:
    set_torch_threads(args.torch_threads)
    seed_everything(args.seed)
    run_dir = Path(args.run_dir or Path("runs") / args.exp_name)
    run_dir.mkdir(parents=True, exist_ok=True)
    demos = args.demos
    if demos is None:
        from maniskill_recon.sim.demos import generate_demos

        demos = generate_demos(
            ENV_ID, args.demo_count, run_dir / "demos", seed=args.demo_seed, progress=args.progress
        )["trajectory"]
    check_delta_scale()
    obs, act, facts = load_demos(demos, args.max_demos)
    t0 = time.time()
    model = train(args, obs, act, run_dir, facts)
    with torch.no_grad():
        train_mse = float(((model.mean_action(obs) - act) ** 2).mean())
    summary: dict[str, Any] = dict(
        algo="bc", env_id=ENV_ID, seed=args.seed, steps=args.steps, train_mse=train_mse, demos=facts,
        wall_s=time.time() - t0, run_dir=str(run_dir),
    )  # fmt: skip
    if args.eval_episodes > 0:
        seeds = list(range(args.eval_seed, args.eval_seed + args.eval_episodes))
        overlap = set(seeds) & set(facts["demo_seeds"])
        if overlap:
            raise SystemExit(
                f"evaluation seeds overlap the demos' ({len(overlap)} seeds): pick another --eval-seed"
            )
        summary["eval"] = evaluate(
            f"checkpoint:{run_dir / 'policy.safetensors'}", seeds, args.eval_max_steps,
            workers=args.eval_workers, progress=args.progress, label=f"bc seed {args.seed}",
        )  # fmt: skip
    write_json(run_dir / "summary.json", summary)
    return summary


if __name__ == "__main__":
    out = main(tyro.cli(Args))
    print({k: v for k, v in out.items() if k not in ("eval", "demos")}, file=sys.stderr)
    if "eval" in out:
        print({k: v for k, v in out["eval"].items() if k != "per_episode"}, file=sys.stderr)

"""``recon bench learning``: the learning protocol of the sequence policies -> ``leaderboard/learning.*``.

Protocol (every number of the table comes from it; ``--total-steps`` and ``--seeds`` scale it):

- Training distribution: the default spacecraft's target, starts scrambled by 1..16 random legal moves.
- ``il``: per seed, ``baselines/il.py`` (reversed random walks -> behaviour cloning -> GAIL discriminator).
- RL: ``baselines/{a3c,ppo,sac}.py`` per seed, from scratch and from that seed's IL policy (``--init``),
  all with the same env-step budget; each evaluates greedily on the training distribution every
  budget / 10 steps, which gives the learning curves (``summary.json``'s history).
- Held-out evaluation of every final policy, greedy with the mask, each task once: scrambles of the
  default spacecraft at depths 2..16, the second 16-module structure ``station16`` (its own start and
  scrambles of its target: the paper's generalisation test) and random 16-module targets. These task
  lists are drawn from their own seeds, never by a training run; a low-depth scramble can still
  coincide with a training start by chance, deep ones and the other suites practically cannot.
- Policy-guided search: beam search over each seed's IL + A3C policy on the same suites.

Training runs are separate processes (``sys.executable baselines/<algo>.py``), one after the other, or
Ray tasks on a cluster with ``--ray-address``. A finished run (its ``summary.json`` reached the
budget) is reused; an interrupted one resumes from its checkpoint. Per run the command, commit and
budget are kept in ``bench.json``; a run folder made with other settings is refused, not overwritten.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from maniskill_recon.assets import default_task, generalisation_task
from maniskill_recon.bench.learning_stats import COLUMNS, NOTES, aggregate, first_step_reaching
from maniskill_recon.bench.provenance import git_commit, provenance, write_tables
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.model.generators import random_task, scramble
from maniskill_recon.model.task import Task
from maniskill_recon.policies.rollout import evaluate_tasks, set_torch_threads

ALGORITHMS = ("a3c", "ppo", "sac")
INITS = ("scratch", "il")
DEPTHS = (2, 4, 6, 8, 10, 12, 14, 16)
BASELINES = Path(__file__).resolve().parents[2] / "baselines"
TRAIN = ["--task", "default16", "--scramble-min", "1", "--scramble-max", "16", "--torch-threads", "1"]
# per-algorithm settings beside each script's defaults (Table I's where they apply; README: tuning notes)
ALGO_ARGS = {
    "a3c": ["--num-workers", "2"],
    "ppo": [],
    # one update per 32 env steps: at 16 modules an update (6 forward passes) costs ~0.17 s here
    "sac": ["--num-envs", "32", "--actor-lr", "3e-4", "--critic-lr", "1e-3"],
}
IL_ARGS = ["--walk-max", "16", "--num-walks", "3000"]
# ``--quick`` (the smoke test): tiny IL and evaluation, so the whole grid runs in a minute
QUICK_IL_ARGS = ["--walk-max", "4", "--num-walks", "64", "--bc-steps", "50", "--gail-rounds", "1"]
QUICK_ARGS = ["--eval-episodes", "8"]


# -- the held-out suites ---------------------------------------------------------------------------
def _scrambles(base: Task, depth: int, count: int, rng: np.random.Generator, name: str) -> list[Task]:
    out: list[Task] = []
    while len(out) < count:
        t = scramble(base, base.initial.types, depth, rng, name=f"{name}-d{depth}-{len(out)}")
        if t.lower_bound() > 0:  # a walk can come back to the target: such a start tests nothing
            out.append(t)
    return out


def heldout_suites(per_depth: int = 8, unseen: int = 32, seed: int = 2026) -> dict[str, list[Task]]:
    """The evaluation tasks: ``scramble16-dD`` (D = 2..16), ``station16`` and ``unseen16``."""
    base, station = default_task(), generalisation_task()
    suites: dict[str, list[Task]] = {}
    for d in DEPTHS:
        suites[f"scramble16-d{d}"] = _scrambles(
            base, d, per_depth, np.random.default_rng([seed, 1, d]), "scramble16"
        )
    st = [station]
    for d in DEPTHS:
        st += _scrambles(station, d, max(1, per_depth // 2), np.random.default_rng([seed, 2, d]), "station16")
    suites["station16"] = st
    rng = np.random.default_rng([seed, 3])
    suites["unseen16"] = [
        random_task(16, rng, null_orientation_p=0.3, name=f"unseen16-{k}") for k in range(unseen)
    ]
    return suites


# -- training runs -----------------------------------------------------------------------------------
def run_name(algo: str, init: str, seed: int) -> str:
    return f"il-s{seed}" if algo == "il" else f"{algo}-{init}-s{seed}"


def train_command(
    algo: str, init: str, seed: int, runs: Path, total_steps: int, quick: bool = False
) -> list[str]:
    """The exact training command of one run of the grid."""
    run_dir = runs / run_name(algo, init, seed)
    cmd = [
        sys.executable,
        str(BASELINES / f"{algo}.py"),
        "--run-dir",
        str(run_dir),
        "--seed",
        str(seed),
        *TRAIN,
    ]
    if quick:
        cmd += QUICK_ARGS
    if algo == "il":
        return cmd + (QUICK_IL_ARGS if quick else IL_ARGS)
    cmd += [
        "--no-progress",
        "--total-steps",
        str(total_steps),
        "--eval-interval",
        str(max(1, total_steps // 10)),
        *ALGO_ARGS[algo],
    ]
    if init == "il":
        cmd += ["--init", str(runs / run_name("il", "", seed) / "policy.safetensors")]
    return cmd


def _finished(run_dir: Path, cmd: list[str], algo: str, total_steps: int) -> bool:
    marker = run_dir / "bench.json"
    if marker.exists():
        saved = json.loads(marker.read_text())["command"]
        if saved[1:] != cmd[1:]:  # the interpreter may differ between machines; the settings may not
            raise ReconError(
                f"{run_dir} was trained with other settings ({shlex.join(saved[1:])}); use another --runs-dir"
            )
    summary = run_dir / "summary.json"
    if not summary.exists():
        return False
    return algo == "il" or json.loads(summary.read_text()).get("step", 0) >= total_steps


def _run(cmd: list[str], log: Path) -> float:
    t0 = time.time()
    with open(log, "a", encoding="utf-8") as f:
        res = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False)
    if res.returncode != 0:
        raise ReconError(f"training failed (exit {res.returncode}): {shlex.join(cmd)}; see {log}")
    return time.time() - t0


def train_all(
    jobs: list[tuple[str, str, int]],
    runs: Path,
    total_steps: int,
    ray_address: str | None = None,
    quick: bool = False,
) -> None:
    """Run every job of the grid not finished yet; IL runs first (the IL-initialised runs need them)."""
    todo = []
    for algo, init, seed in jobs:
        run_dir = runs / run_name(algo, init, seed)
        cmd = train_command(algo, init, seed, runs, total_steps, quick)
        if _finished(run_dir, cmd, algo, total_steps):
            continue
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(run_dir / "bench.json", {"command": cmd, "commit": git_commit()})
        resume = algo != "il" and (run_dir / "policy.safetensors").exists()
        todo.append((algo, cmd + (["--resume"] if resume else []), run_dir / "train.log"))
    stages = [[t for t in todo if t[0] == "il"], [t for t in todo if t[0] != "il"]]
    if ray_address:
        _train_ray(stages, ray_address)
        return
    for stage in stages:
        for _, cmd, log in tqdm(stage, desc="training runs", unit="run"):
            _run(cmd, log)


def _train_ray(stages: list[list[tuple[str, list[str], Path]]], address: str) -> None:
    try:
        import ray
    except ImportError as e:
        raise ReconError("--ray-address needs Ray: pip install 'maniskill-recon[distributed]'") from e
    ray.init(address=None if address == "local" else address)
    remote = ray.remote(num_cpus=2)(_run)  # an A3C run uses two worker processes
    for stage in stages:
        ray.get([remote.remote(cmd, log) for _, cmd, log in stage])


# -- evaluation ---------------------------------------------------------------------------------
def evaluate_run(
    run_dir: Path, suites: dict[str, list[Task]], beam: bool, beam_time: float
) -> dict[str, Any]:
    """Held-out results of a run's final policy (cached in ``heldout.json`` beside it)."""
    from maniskill_recon.planners.policy import policy_beam
    from maniskill_recon.policies.checkpoint import load_checkpoint

    policy_path = run_dir / "policy.safetensors"
    key = {
        "policy_sha256": json.loads(policy_path.with_suffix(".json").read_text())["sha256"],
        "tasks": {s: [t.name for t in ts] for s, ts in suites.items()},
        "beam": beam,
        "beam_time": beam_time,
    }
    cache = run_dir / "heldout.json"
    if cache.exists():
        saved = json.loads(cache.read_text())
        if saved.get("key") == key:
            return saved["result"]
    model, _ = load_checkpoint(policy_path)
    result: dict[str, Any] = {}
    for name, tasks in suites.items():
        ep = evaluate_tasks(model, tasks)
        result[name] = {"greedy": {k: v.tolist() for k, v in ep.items()}}
        if beam:
            res = [policy_beam(t, model, "beam", time_limit=beam_time) for t in tasks]
            result[name]["beam"] = {
                "success": [r.plan is not None for r in res],
                "moves": [len(r.plan.moves) if r.plan else 0 for r in res],
                "lb": [t.lower_bound() for t in tasks],
                "wall_s": [r.wall_s for r in res],
            }
    write_json_atomic(cache, {"key": key, "result": result})
    return result


def per_step_rewards(model: torch.nn.Module, task: Task) -> list[float]:
    """Reward -LB/N after every move of one greedy episode from the task's own start (Fig. 9)."""
    from maniskill_recon.planners.policy import policy_greedy

    res = policy_greedy(task, model, "greedy")
    config, n, out = task.initial, task.num_modules, []
    for m in (res.plan or res.info["partial_plan"]).moves:
        config = config.apply(m)
        out.append(-task.target.lower_bound(config) / n)
    return out


# -- the command -----------------------------------------------------------------------------------
def run_learning_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    set_torch_threads(1)
    algos = [a for a in args.algos.split(",") if a]
    if unknown := sorted(set(algos) - set(ALGORITHMS)):
        raise ReconError(f"unknown algorithm(s) {', '.join(unknown)} (choose from {', '.join(ALGORITHMS)})")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    runs = Path(args.runs_dir)
    jobs = [("il", "", s) for s in seeds] + [(a, i, s) for a in algos for i in INITS for s in seeds]
    train_all(jobs, runs, args.total_steps, args.ray_address, args.quick)
    suites = heldout_suites(per_depth=2 if args.quick else 8, unseen=4 if args.quick else 32)
    records = []
    for algo, init, seed in tqdm(jobs, desc="held-out evaluation", unit="run"):
        run_dir = runs / run_name(algo, init, seed)
        summary = json.loads((run_dir / "summary.json").read_text())
        beam = algo == "a3c" and init == "il"
        heldout = evaluate_run(run_dir, suites, beam, args.beam_time)
        method = "il" if algo == "il" else (f"il+{algo}" if init == "il" else algo)
        if algo == "il":  # IL's env steps: the GAIL discriminator's policy roll-outs
            a = summary["args"]
            history = [dict(summary["bc_eval"], step=0)]
            env_steps = a["gail_rounds"] * a["gail_envs"] * a["gail_rollout_steps"]
        else:
            history, env_steps = summary.get("history", []), summary["step"] - summary.get("start_step", 0)
        rec = {
            "method": method,
            "algo": algo,
            "init": init or "-",
            "seed": seed,
            "commit": json.loads((run_dir / "bench.json").read_text())["commit"],
            "train_env_steps": env_steps,
            "train_wall_s": summary.get("wall_s"),
            "history": history,
            "steps_to_90": first_step_reaching(history, 0.9),
            "heldout": heldout,
        }
        if algo == "il":
            rec["expert_pairs"] = summary.get("expert_pairs")
        if beam or algo == "il":
            from maniskill_recon.policies.checkpoint import load_checkpoint

            model, _ = load_checkpoint(run_dir / "policy.safetensors")
            rec["per_step_reward"] = {
                t.name: per_step_rewards(model, t) for t in (default_task(), generalisation_task())
            }
        records.append(rec)
    rows = aggregate(records, list(suites))
    for r in rows:
        print(
            "  ".join(
                f"{k}={r[k]}"
                for k in (
                    "method",
                    "seeds",
                    "scr16_d2_8_success",
                    "station16_success",
                    "unseen16_success",
                    "steps_to_90",
                )
            )
        )
    if args.quick:
        return 0
    from maniskill_recon.bench.learning_plots import plot_all

    prov = provenance(argv)
    commits = sorted({r["commit"] for r in records})
    notes = NOTES.format(
        total_steps=args.total_steps, seeds=len(seeds), commits=", ".join(commits), beam_time=args.beam_time
    )
    out = Path(args.out_dir)
    write_tables(
        out,
        "learning",
        "Learning benchmark",
        prov,
        COLUMNS,
        rows,
        notes,
        {"runs": records, "suites": {s: [t.name for t in ts] for s, ts in suites.items()}},
    )
    figs = plot_all(out / "learning.json", out)
    print(f"wrote {out}/learning.md, .csv, .json and {', '.join(str(f) for f in figs)}")
    return 0

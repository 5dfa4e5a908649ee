"""``recon bench lowlevel``: learned low-level control of the carry (``SpacecraftHandling-v1``).

Trains behaviour cloning (``baselines/bc_handling.py``, on ``--ll-demos`` scripted demos) and PPO
(``baselines/ppo_handling.py``, ``--ll-ppo-steps`` env steps on ``--ll-workers`` CPU env
processes) for every seed of ``--seeds``, each run a separate process, and evaluates each final
policy greedily on the same held-out episode seeds (``--ll-eval-episodes`` from 1,000,000; the demos
use seeds from 0, PPO's training episodes are drawn from its own seed). Reference rows on the same
episodes: the scripted solution in ``pd_joint_pos``, the same targets as ``pd_joint_delta_pos``
actions (the learned policies' action space: what BC imitates), and uniform random actions.

Writes ``lowlevel.md``, ``.csv`` and ``.json`` (provenance, one row per method: the mean over seeds
and each seed's success rate; the JSON also holds every episode). Runs and their summaries are kept
in ``--ll-runs-dir``: an interrupted bench resumes there (finished runs are reused, PPO resumes
from its last checkpoint; a run whose settings differ is started again).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maniskill_recon.arg_types import positive_int
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_json_atomic

STEM = "lowlevel"
BASELINES = Path(__file__).resolve().parents[2] / "baselines"
EVAL_SEED = 1_000_000
REFERENCES = (
    ("scripted", "scripted solution (reference)", "pd_joint_pos"),
    ("scripted-delta", "scripted targets as delta actions (reference)", "pd_joint_delta_pos"),
    ("random", "uniform random actions", "pd_joint_delta_pos"),
)
COLUMNS = [
    "method",
    "action_space",
    "training",
    "seeds",
    "episodes",
    "success_rate",
    "success_rate_per_seed",
    "fail_rate",
    "grasp_rate",
    "mean_return",
    "mean_steps",
    "median_final_module_to_goal_m",
    "median_final_foot_to_grasp_m",
    "median_dock_pos_error_mm",
    "train_wall_s",
]
RATES = ("success_rate", "fail_rate", "grasp_rate", "mean_return", "mean_steps")
MEDIANS = ("median_final_module_to_goal_m", "median_final_foot_to_grasp_m", "median_dock_pos_error_mm")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``recon bench lowlevel`` (a group of the bench parser; seeds: ``--seeds``)."""
    g = parser.add_argument_group("lowlevel")
    g.add_argument("--ll-demos", type=positive_int, default=50, help="lowlevel: scripted demos for BC")
    g.add_argument("--ll-bc-steps", type=positive_int, default=3000, help="lowlevel: BC gradient steps")
    g.add_argument(
        "--ll-ppo-steps", type=positive_int, default=40_000, help="lowlevel: PPO env steps per seed"
    )
    g.add_argument("--ll-eval-episodes", type=positive_int, default=50, help="lowlevel: held-out episodes")
    g.add_argument(
        "--ll-eval-max-steps", type=positive_int, default=1000, help="lowlevel: evaluation episode limit"
    )
    g.add_argument(
        "--ll-workers", type=positive_int, default=2, help="lowlevel: env processes (PPO and evaluation)"
    )
    g.add_argument("--ll-runs-dir", default="runs/lowlevel", help="lowlevel: training runs (reused, resumed)")


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ReconError(f"--seeds: comma-separated integers, not {text!r}") from None
    if not seeds:
        raise ReconError("--seeds: at least one seed")
    return seeds


def _run(script: str, run_dir: Path, options: list[str]) -> dict[str, Any]:
    """``baselines/<script>`` with ``options`` into ``run_dir`` (reused when its recorded options
    are the same; a PPO run with a checkpoint and the same options resumes); its summary."""
    done, marker = run_dir / "summary.json", run_dir / "bench_options.json"
    same = marker.exists() and json.loads(marker.read_text()) == options
    if same and done.exists():
        return json.loads(done.read_text())
    if not same and run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(marker, options)
    cmd = [sys.executable, str(BASELINES / script), "--run-dir", str(run_dir), *options]
    if script.startswith("ppo") and (run_dir / "policy.safetensors").exists():
        cmd.append("--resume")
    print("+", " ".join(cmd), flush=True)
    proc = subprocess.run(cmd)
    if proc.returncode != 0 or not done.exists():
        raise ReconError(f"{script} failed (exit {proc.returncode}); its run folder: {run_dir}")
    return json.loads(done.read_text())


def _reference(name: str, path: Path, seeds: list[int], max_steps: int, workers: int) -> dict[str, Any]:
    key = dict(seeds=seeds, max_steps=max_steps)
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("key") == key:
            return saved["eval"]
    from maniskill_recon.policies.handling_eval import evaluate

    result = evaluate(name, seeds, max_steps, workers=workers, label=name)
    write_json_atomic(path, dict(key=key, eval=result))
    return result


def method_row(
    method: str,
    action_space: str,
    training: str,
    evals: list[dict[str, Any]],
    wall: list[float] | None = None,
) -> dict[str, Any]:
    """One table row from the evaluations of a method's seeds (one dict each, as
    :func:`~maniskill_recon.policies.handling_eval.evaluate` returns): the mean over seeds of the
    rates, the median over seeds of the medians, every seed's success rate."""
    if not evals:
        raise ValueError(f"{method}: no evaluations")
    row: dict[str, Any] = dict(
        method=method,
        action_space=action_space,
        training=training,
        seeds=len(evals),
        episodes=sum(e["episodes"] for e in evals),
        success_rate_per_seed=" / ".join(f"{e['success_rate']:.2f}" for e in evals),
        train_wall_s=float(np.mean(wall)) if wall else None,
    )
    for k in RATES:
        row[k] = float(np.mean([e[k] for e in evals]))
    for k in MEDIANS:
        vals = [e[k] for e in evals if e[k] is not None]
        row[k] = float(np.median(vals)) if vals else None
    return row


def run_lowlevel_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    seeds = _seeds(args.seeds)
    quick = args.quick
    demos_n, bc_steps, ppo_steps = (
        (2, 50, 256) if quick else (args.ll_demos, args.ll_bc_steps, args.ll_ppo_steps)
    )
    episodes = 2 if quick else args.ll_eval_episodes
    max_steps = 100 if quick else args.ll_eval_max_steps
    workers = args.ll_workers
    runs = Path(args.ll_runs_dir) / ("quick" if quick else "full")
    eval_seeds = list(range(EVAL_SEED, EVAL_SEED + episodes))
    from maniskill_recon.registration import HANDLING_ENV_ID
    from maniskill_recon.sim.demos import generate_demos

    # one chunk per worker, so that the workers record in parallel
    chunk = -(-demos_n // workers)
    demos = generate_demos(HANDLING_ENV_ID, demos_n, runs / "demos", seed=0, workers=workers, chunk=chunk)
    common = [
        "--eval-episodes", str(episodes), "--eval-seed", str(EVAL_SEED),
        "--eval-max-steps", str(max_steps), "--eval-workers", str(workers), "--no-progress",
    ]  # fmt: skip
    ppo_opts = ["--total-timesteps", str(ppo_steps), "--num-envs", str(workers)]
    if quick:
        ppo_opts += ["--num-steps", "64"]
    bc, ppo = [], []
    for s in seeds:
        bc.append(
            _run("bc_handling.py", runs / f"bc-s{s}", ["--seed", str(s), "--demos", demos["trajectory"],
                 "--steps", str(bc_steps), *common])
        )  # fmt: skip
        ppo.append(_run("ppo_handling.py", runs / f"ppo-s{s}", ["--seed", str(s), *ppo_opts, *common]))
    rows = [
        method_row(
            "BC", "pd_joint_delta_pos", f"{demos['kept']} demos, {bc_steps} steps", [r["eval"] for r in bc],
            [r["wall_s"] for r in bc],
        ),
        method_row(
            "PPO", "pd_joint_delta_pos", f"{ppo_steps:,} env steps", [r["eval"] for r in ppo],
            [r["wall_s"] for r in ppo],
        ),
    ]  # fmt: skip
    refs = {}
    for name, label, space in REFERENCES:
        refs[name] = _reference(name, runs / f"ref-{name}.json", eval_seeds, max_steps, workers)
        rows.append(method_row(label, space, "none", [refs[name]]))
    for r in rows:
        print(f"{r['method']}: success {r['success_rate']:.3f} ({r['success_rate_per_seed']})", flush=True)
    if quick:
        return 0
    scripted = refs["scripted"]["per_episode"]
    script_steps = float(np.mean([e["steps"] for e in scripted if e["success"]] or [float("nan")]))
    script_cut = sum(e["steps"] >= max_steps and not e["success"] for e in scripted)
    notes = (
        f"SpacecraftHandling-v1 (physx_cpu, state observations, normalized dense reward), episodes "
        f"seeded {EVAL_SEED}..{EVAL_SEED + episodes - 1} for every row, at most {max_steps} control steps "
        f"(the scripted solution's successes take {script_steps:.0f} on average; {script_cut} of its "
        f"{episodes} episodes reach the limit). Learned rows: mean over seeds {args.seeds} (each seed: "
        f"its own training run and {episodes} greedy episodes); success_rate_per_seed lists each seed. "
        f"BC: {demos['kept']} scripted demos (seeds 0..{demos_n - 1}), their pd_joint_pos targets "
        f"converted to delta actions, {bc_steps} Adam steps. PPO: {ppo_steps:,} env steps on {workers} "
        "CPU env processes. The scripted-delta row replays BC's training targets in closed loop "
        "(the action space can solve the task). Definitions: maniskill_recon/policies/handling_eval.py."
    )
    extra = dict(
        config=dict(seeds=seeds, demos=demos_n, bc_steps=bc_steps, ppo_steps=ppo_steps, eval_seeds=eval_seeds,
                    max_steps=max_steps, workers=workers),
        runs=dict(bc=bc, ppo=[{k: v for k, v in r.items() if k != "history"} for r in ppo], references=refs),
    )  # fmt: skip
    out = Path(args.out_dir)
    write_tables(out, STEM, "Low-level control: SpacecraftHandling-v1", provenance(argv), COLUMNS, rows,
                 notes, extra=extra)  # fmt: skip
    print(f"wrote {out}/{STEM}.md, .csv, .json")
    return 0

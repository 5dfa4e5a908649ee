"""``recon bench planning``: planners on fixed, seeded suites; writes ``leaderboard/planning.*``.

Suites (all seeded, so every planner sees the same tasks):
- ``scramble16-dD``: the default spacecraft's target scrambled by D random legal moves, D = 2, 4, ..., 16
- ``reshape16`` / ``reshape32`` / ``reshape64``: random connected initial and target structures

Per task and planner: solved, moves, LB, proven optimum (when any planner proves one), wall time.
Results go to a resumable log (``<out>/.planning-runs.jsonl``, keyed by commit, task, planner and time
limit), so an interrupted run of the same code continues where it stopped. With ``--ray-address`` the
runs are Ray tasks (:mod:`~maniskill_recon.bench.distributed`); ``--scale`` runs the 128-4,096 module
suites instead (:mod:`~maniskill_recon.bench.planning_scale`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maniskill_recon.assets import default_task
from maniskill_recon.bench.distributed import run_jobs
from maniskill_recon.bench.provenance import git_commit, provenance, write_tables
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.files import dumps, task_to_dict
from maniskill_recon.model.generators import random_task, scramble
from maniskill_recon.model.task import Task
from maniskill_recon.planners import plan

SCRAMBLE_DEPTHS = (2, 4, 6, 8, 10, 12, 14, 16)
RESHAPE_SIZES = (16, 32, 64)
DEFAULT_PLANNERS = "greedy,astar,beam,best"


def suites(per_suite: int, seed: int) -> dict[str, list[Task]]:
    base = default_task()
    out: dict[str, list[Task]] = {}
    per_depth = max(1, per_suite // 2)
    for d in SCRAMBLE_DEPTHS:
        rng = np.random.default_rng([seed, 1, d])
        out[f"scramble16-d{d}"] = [
            scramble(base, base.initial.types, d, rng, name=f"scramble16-d{d}-{k}") for k in range(per_depth)
        ]
    for n in RESHAPE_SIZES:
        rng = np.random.default_rng([seed, 2, n])
        out[f"reshape{n}"] = [
            random_task(n, rng, null_orientation_p=0.3, name=f"reshape{n}-{k}") for k in range(per_suite)
        ]
    return out


def _task_hash(task: Task) -> str:
    return hashlib.sha1(dumps(task_to_dict(task)).encode()).hexdigest()[:16]


def plan_record(suite: str, task: Task, name: str, time_limit: float, seed: int, commit: str) -> dict:
    """One planner on one task, re-checked by the reference model (a job: runs here or as a Ray task)."""
    res = plan(task, name, time_limit=time_limit, seed=seed)
    ok = res.plan is not None and check_plan(task, res.plan).ok
    return {
        "commit": commit,
        "task_hash": _task_hash(task),
        "planner": name,
        "time_limit": float(time_limit),
        "suite": suite,
        "task": task.name,
        "modules": task.num_modules,
        "lb": task.lower_bound(),
        "solved": ok,
        "moves": res.num_moves if ok else None,
        "optimal": bool(res.optimal and ok),
        "proven_lb": res.lower_bound,
        "wall_s": res.wall_s,
    }


def run_planning_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    if getattr(args, "scale", False):
        from maniskill_recon.bench.planning_scale import SCALE_PLANNERS, run_scale_bench

        if args.planners == DEFAULT_PLANNERS:
            args.planners = SCALE_PLANNERS
        return run_scale_bench(args, argv)
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    per_suite = 2 if args.quick else args.tasks_per_suite
    all_suites = suites(per_suite, args.seed)
    if args.quick:
        all_suites = {k: v[:1] for k, v in all_suites.items() if k in ("scramble16-d4", "reshape16")}
    out_dir = Path(args.out_dir)
    log_path = out_dir / ".planning-runs.jsonl"
    commit = git_commit()
    done: dict[tuple[str, str, float], dict] = {}
    if log_path.exists() and not args.quick:
        for line in log_path.read_text().splitlines():
            r = json.loads(line)
            if r.get("commit") == commit:  # results of other code are never reused
                done[(r["task_hash"], r["planner"], r["time_limit"])] = r
    jobs = [
        (s, t, p, (_task_hash(t), p, float(args.time_limit)))
        for s, ts in all_suites.items()
        for t in ts
        for p in planners
    ]
    pending = [(s, t, p, args.time_limit, args.seed, commit) for s, t, p, key in jobs if key not in done]
    if not args.quick:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)  # a new --out-dir
    log = None if args.quick else open(log_path, "a", encoding="utf-8")  # noqa: SIM115
    try:
        results = run_jobs(plan_record, pending, getattr(args, "ray_address", None))
        for rec in tqdm(results, total=len(pending), desc="planning bench", unit="run"):
            done[(rec["task_hash"], rec["planner"], rec["time_limit"])] = rec
            if log is not None:
                log.write(json.dumps(rec) + "\n")
                log.flush()
    finally:
        if log is not None:
            log.close()
    records = [dict(done[key], suite=s) for s, _t, _p, key in jobs]
    rows = summarise(records, planners)
    for r in rows:
        print(
            f"{r['suite']:16s} {r['planner']:7s} solved {r['solved_pct']:5.1f}%  moves/LB {r['moves_per_lb']}"
            f"  gap {r['gap_to_opt_pct']}  median {r['wall_median_s']:.3f}s  p95 {r['wall_p95_s']:.3f}s"
        )
    if args.quick:
        return 0
    prov = provenance(argv)
    columns = [
        "suite",
        "planner",
        "tasks",
        "solved_pct",
        "mean_moves",
        "mean_lb",
        "moves_per_lb",
        "opt_known",
        "gap_to_opt_pct",
        "proven_optimal_pct",
        "wall_median_s",
        "wall_p95_s",
    ]
    notes = (
        "moves/LB: mean over solved tasks of moves / lower bound (LB = unsatisfied target entries). "
        "gap_to_opt_pct: mean (moves - optimum) / optimum over tasks whose optimum some planner proved "
        "(opt_known of them). proven_optimal_pct: tasks where this planner itself proved its plan optimal. "
        f"Time limit {args.time_limit} s per task and planner; one process, sequential runs."
    )
    write_tables(out_dir, "planning", "Planning benchmark", prov, columns, rows, notes, {"runs": records})
    print(f"wrote {out_dir}/planning.md, .csv, .json")
    return 0


def summarise(records: list[dict], planners: list[str]) -> list[dict]:
    optimum: dict[str, int] = {}
    for r in records:
        if r["optimal"]:
            optimum[r["task_hash"]] = r["moves"]
    rows = []
    for suite in dict.fromkeys(r["suite"] for r in records):
        for name in planners:
            rs = [r for r in records if r["suite"] == suite and r["planner"] == name]
            if not rs:
                continue
            solved = [r for r in rs if r["solved"]]
            ratios = [r["moves"] / r["lb"] for r in solved if r["lb"] > 0]
            gaps = [
                (r["moves"] - optimum[r["task_hash"]]) / optimum[r["task_hash"]] * 100
                for r in solved
                if r["task_hash"] in optimum and optimum[r["task_hash"]] > 0
            ]
            walls = sorted(r["wall_s"] for r in rs)
            rows.append(
                {
                    "suite": suite,
                    "planner": name,
                    "tasks": len(rs),
                    "solved_pct": 100.0 * len(solved) / len(rs),
                    "mean_moves": statistics.fmean(r["moves"] for r in solved) if solved else None,
                    "mean_lb": statistics.fmean(r["lb"] for r in rs),
                    "moves_per_lb": round(statistics.fmean(ratios), 4) if ratios else None,
                    "opt_known": sum(r["task_hash"] in optimum for r in rs),
                    "gap_to_opt_pct": round(statistics.fmean(gaps), 2) if gaps else None,
                    "proven_optimal_pct": 100.0 * sum(r["optimal"] for r in rs) / len(rs),
                    "wall_median_s": statistics.median(walls),
                    "wall_p95_s": walls[min(len(walls) - 1, int(0.95 * len(walls)))],
                }
            )
    return rows

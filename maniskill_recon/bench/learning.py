"""``recon bench learning``: the learning protocol of the sequence policies -> ``leaderboard/learning.*``.

Protocol (:mod:`.learning_methods` defines the methods, rate grids and budgets):

1. Every method (``bc``, ``gail``, ``bc+gail``, ``a3c``, ``ppo``, ``sac``, ``bc+a3c``, ``bc+ppo``,
   ``bc+sac`` and the paper's pipeline ``bc+gail+a3c``) on every training distribution (``--targets``:
   ``default16``, the paper's set-up, and ``random``, goal-conditioned on random targets).
2. Learning-rate sweep: each method's last stage at three rates (Table I's, 10x, 100x), the first seed,
   the sweep budget, started from the parent method's full run; the rate with the best greedy success
   on ``validation16`` wins (its suite shares no target with the held-out ones).
3. Full runs at the chosen rate for every seed (and, for the paper's pipeline, at Table I's rates too:
   the row ``bc+gail+a3c [Table I]``), each evaluated greedily on the training distribution every
   budget / 10 env steps (the learning curves).
4. Held-out evaluation of every full run's final policy, each task once, greedy with the mask
   (:mod:`.learning_suites`), and policy-guided beam search with the paper's pipeline.

Runs are separate processes (``sys.executable baselines/<script>.py``), scheduled as their inputs
become ready: one after the other, or as Ray tasks with ``--ray-address``. A finished run (its
``summary.json`` reached the budget) is reused; an interrupted one resumes from its checkpoint; a run
folder made with other settings is refused (``bench.json`` keeps each run's command and commit).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from maniskill_recon.assets import default_task, generalisation_task
from maniskill_recon.bench import learning_methods as lm
from maniskill_recon.bench.learning_stats import COLUMNS, NOTES, aggregate, first_step_reaching
from maniskill_recon.bench.learning_suites import heldout_suites, validation_suite
from maniskill_recon.bench.provenance import git_commit, provenance, write_tables
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.model.task import Task
from maniskill_recon.policies.rollout import evaluate_tasks, set_torch_threads

BEAM_METHOD = lm.PAPER


# -- the job graph -----------------------------------------------------------------------------------
@dataclass
class Job:
    """One training run: ``method``'s last stage on ``targets`` for ``seed``; ``kind`` is ``sweep``
    (grid point ``grid``), ``full`` (the chosen rate) or ``tableI`` (the paper's pipeline at Table I)."""

    method: str
    targets: str
    seed: int
    kind: str
    grid: int = 0
    deps: list[Job] = field(default_factory=list, repr=False)
    done: bool = False
    skipped: bool = False

    @property
    def name(self) -> str:
        tag = {"sweep": f"lr{self.grid}", "full": "", "tableI": "tableI"}[self.kind]
        return lm.run_name(self.method, self.targets, self.seed, tag)


def build_jobs(methods: Sequence[str], targets: Sequence[str], seeds: Sequence[int]) -> list[Job]:
    """Every run of the protocol with its dependencies (parents' full runs, the sweep of its rate)."""
    full: dict[tuple[str, str, int], Job] = {}
    sweeps: dict[tuple[str, str], list[Job]] = {}
    jobs: list[Job] = []

    def full_job(method: str, t: str, seed: int) -> Job:
        key = (method, t, seed)
        if key in full:
            return full[key]
        par = lm.parent(method)
        deps = [full_job(par, t, seed)] if par else []
        job = Job(method, t, seed, "full", deps=deps + sweep_jobs(method, t, seeds[0]))
        full[key] = job
        jobs.append(job)
        return job

    def sweep_jobs(method: str, t: str, seed: int) -> list[Job]:
        if lm.stages(method)[-1] == "bc":
            return []
        if (method, t) not in sweeps:
            par = lm.parent(method)
            deps = [full_job(par, t, seed)] if par else []
            sweeps[(method, t)] = [Job(method, t, seed, "sweep", g, deps) for g in range(len(lm.GRID))]
            jobs.extend(sweeps[(method, t)])
        return sweeps[(method, t)]

    for t in targets:
        for method in methods:
            for seed in seeds:
                job = full_job(method, t, seed)
                if method == lm.PAPER:  # skipped if the sweep chose Table I's rates anyway
                    jobs.append(Job(method, t, seed, "tableI", 0, list(job.deps)))
    return jobs


# -- rate choice on the validation suite -------------------------------------------------------------
def validation_score(run_dir: Path, tasks: list[Task]) -> tuple[float, float | None]:
    """(greedy success %, moves/LB of the solved or None) of a run's final policy on ``validation16``
    (cached)."""
    from maniskill_recon.policies.checkpoint import load_checkpoint

    path = run_dir / "policy.safetensors"
    key = {
        "sha": json.loads(path.with_suffix(".json").read_text())["sha256"],
        "tasks": [t.name for t in tasks],
    }
    cache = run_dir / "validation.json"
    if cache.exists() and (saved := json.loads(cache.read_text())).get("key") == key:
        return tuple(saved["score"])  # type: ignore[return-value]
    ep = evaluate_tasks(load_checkpoint(path)[0], tasks)
    solved = ep["success"] & (ep["lb"] > 0)
    ratio = float((ep["moves"][solved] / ep["lb"][solved]).mean()) if solved.any() else None
    score = (100.0 * float(ep["success"].float().mean()), ratio)
    write_json_atomic(cache, {"key": key, "score": list(score)})
    return score


def choose_rate(sweep: list[Job], runs: Path, tasks: list[Task]) -> tuple[int, list[dict[str, Any]]]:
    """The grid index with the best validation success (then lower moves/LB, then lower index)."""
    table = []
    for job in sweep:
        success, ratio = validation_score(runs / job.name, tasks)
        table.append({"grid": job.grid, "validation_success": success, "validation_moves_per_lb": ratio})

    def order(r: dict[str, Any]) -> tuple[float, float, int]:
        ratio = r["validation_moves_per_lb"]
        return -r["validation_success"], float("inf") if ratio is None else ratio, r["grid"]

    best = min(table, key=order)
    return int(best["grid"]), table


# -- running ------------------------------------------------------------------------------------------
def command(
    job: Job, runs: Path, steps: dict[str, int], budget: lm.Budget, rate: int, gail_reward: bool
) -> list[str]:
    par = lm.parent(job.method)
    init = runs / lm.run_name(par, job.targets, job.seed) / "policy.safetensors" if par else None
    n = steps["sweep" if job.kind == "sweep" else "full"]
    cmd = lm.train_command(job.method, job.targets, job.seed, runs / job.name, n, rate, init, budget)
    if gail_reward and job.method == lm.PAPER and init is not None:
        cmd += ["--gail", "--disc", str(init.with_name("discriminator.safetensors"))]
    return cmd


def _finished(run_dir: Path, cmd: list[str], steps: int, bc: bool) -> bool:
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
    return bc or json.loads(summary.read_text()).get("step", 0) >= steps


def _run(cmd: list[str], log: Path) -> float:
    t0 = time.time()
    with open(log, "a", encoding="utf-8") as f:
        res = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=False)
    if res.returncode != 0:
        raise ReconError(f"training failed (exit {res.returncode}): {shlex.join(cmd)}; see {log}")
    return time.time() - t0


def train_all(
    jobs: list[Job],
    runs: Path,
    steps: dict[str, int],
    budget: lm.Budget,
    ray_address: str | None = None,
    gail_reward: bool = False,
) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Run every job whose inputs are ready, wave after wave, until all are done; returns the sweep
    tables by (method, targets)."""
    val = validation_suite(per_depth=1 if budget is lm.BUDGETS["quick"] else 4)
    chosen: dict[tuple[str, str], int] = {}
    tables: dict[tuple[str, str], list[dict[str, Any]]] = {}
    remote = _ray_runner(ray_address) if ray_address else None
    pbar = tqdm(total=len(jobs), desc="training runs", unit="run")
    while pending := [j for j in jobs if not j.done]:
        wave = [j for j in pending if all(d.done for d in j.deps)]
        todo = []
        for job in wave:
            key = (job.method, job.targets)
            sweep = [d for d in job.deps if d.kind == "sweep"]
            if sweep and key not in chosen:
                chosen[key], tables[key] = choose_rate(sweep, runs, val)
            rate = chosen.get(key, 0) if job.kind == "full" else job.grid
            if job.kind == "tableI" and chosen.get(key, 0) == 0:
                job.skipped = True  # the full runs are at Table I's rates already
                continue
            cmd = command(job, runs, steps, budget, rate, gail_reward)
            run_dir = runs / job.name
            n = steps["sweep" if job.kind == "sweep" else "full"]
            if not _finished(run_dir, cmd, n, lm.stages(job.method)[-1] == "bc"):
                run_dir.mkdir(parents=True, exist_ok=True)
                write_json_atomic(
                    run_dir / "bench.json", {"command": cmd, "commit": git_commit(), "rate": rate}
                )
                resume = (run_dir / "policy.safetensors").exists() and lm.stages(job.method)[-1] != "bc"
                todo.append((cmd + (["--resume"] if resume else []), run_dir / "train.log"))
        if remote is not None:
            import ray

            ray.get([remote.remote(cmd, log) for cmd, log in todo])
        else:
            for cmd, log in todo:
                _run(cmd, log)
        for job in wave:
            job.done = True
        pbar.update(len(wave))
    pbar.close()
    return tables


def _ray_runner(address: str) -> Any:
    try:
        import ray
    except ImportError as e:
        raise ReconError("--ray-address needs Ray: pip install 'maniskill-recon[distributed]'") from e
    ray.init(address=None if address == "local" else address)
    return ray.remote(num_cpus=2)(_run)  # an A3C run uses two worker processes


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


def run_record(job: Job, runs: Path, suites: dict[str, list[Task]], beam_time: float) -> dict[str, Any]:
    """A full run's entry of ``learning.json``: its curve, training record and held-out results."""
    from maniskill_recon.policies.checkpoint import load_checkpoint

    run_dir = runs / job.name
    summary = json.loads((run_dir / "summary.json").read_text())
    bench = json.loads((run_dir / "bench.json").read_text())
    model, meta = load_checkpoint(run_dir / "policy.safetensors")
    beam = job.method == BEAM_METHOD and job.kind == "full"
    if lm.stages(job.method)[-1] == "bc":
        history, env_steps = [dict(summary["bc_eval"], step=0)], 0
    else:
        history, env_steps = summary.get("history", []), summary["step"] - summary.get("start_step", 0)
    label = job.method + (" [Table I]" if job.kind == "tableI" else "")
    rec = {
        "method": label,
        "targets": job.targets,
        "paper": job.method == lm.PAPER,
        "seed": job.seed,
        "rate": bench.get("rate", 0),
        "rates": lm.rates(lm.stages(job.method)[-1], bench.get("rate", 0)) if env_steps else {},
        "commit": bench["commit"],
        "training": meta["extra"].get("training", []),
        "train_env_steps": env_steps,
        "train_wall_s": summary.get("wall_s"),
        "history": history,
        "steps_to_90": first_step_reaching(history, 0.9),
        "heldout": evaluate_run(run_dir, suites, beam, beam_time),
    }
    if beam or lm.stages(job.method)[-1] == "bc":
        rec["per_step_reward"] = {
            t.name: per_step_rewards(model, t) for t in (default_task(), generalisation_task())
        }
    return rec


# -- the command -----------------------------------------------------------------------------------
def run_learning_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    set_torch_threads(1)
    methods = [m for m in args.methods.split(",") if m]
    if unknown := sorted(set(methods) - set(lm.METHODS)):
        raise ReconError(f"unknown method(s) {', '.join(unknown)} (choose from {', '.join(lm.METHODS)})")
    targets = [t for t in args.targets.split(",") if t]
    if unknown := sorted(set(targets) - set(lm.TARGETS)):
        raise ReconError(f"unknown targets {', '.join(unknown)} (choose from {', '.join(lm.TARGETS)})")
    seeds = [int(s) for s in args.seeds.split(",") if s]
    budget = lm.BUDGETS["quick" if args.quick else "full"]
    steps = {"full": args.total_steps or budget.full_steps, "sweep": args.sweep_steps or budget.sweep_steps}
    runs = Path(args.runs_dir)
    jobs = build_jobs(methods, targets, seeds)
    tables = train_all(jobs, runs, steps, budget, args.ray_address, args.a3c_gail_reward)
    suites = heldout_suites(per_depth=budget.per_depth, unseen=budget.reshapes)
    finals = [j for j in jobs if j.kind != "sweep" and not j.skipped]
    records = [run_record(j, runs, suites, args.beam_time) for j in tqdm(finals, desc="held-out evaluation")]
    rows, per_suite = aggregate(records, list(suites))
    for r in rows:
        print(
            "  ".join(
                f"{k}={r[k]}"
                for k in (
                    "method",
                    "targets",
                    "seeds",
                    "unseen16_d2_8_success",
                    "reshape16_success",
                    "random32_success",
                    "train_success",
                )
            )
        )
    if args.quick:
        return 0
    from maniskill_recon.bench.learning_plots import plot_all

    sweep = [
        {
            "method": m,
            "targets": t,
            **row,
            **lm.rates(lm.stages(m)[-1], row["grid"]),
            "table_i": row["grid"] == 0,
        }
        for (m, t), tab in tables.items()
        for row in tab
    ]
    commits = sorted({r["commit"] for r in records})
    notes = NOTES.format(
        full=steps["full"],
        sweep=steps["sweep"],
        seeds=len(seeds),
        commits=", ".join(commits),
        beam_time=args.beam_time,
    )
    out = Path(args.out_dir)
    extra = {
        "runs": records,
        "sweep": sweep,
        "per_suite": per_suite,
        "suites": {s: [t.name for t in ts] for s, ts in suites.items()},
    }
    write_tables(out, "learning", "Learning benchmark", provenance(argv), COLUMNS, rows, notes, extra)
    figs = plot_all(out / "learning.json", out)
    print(f"wrote {out}/learning.md, .csv, .json and {', '.join(str(f) for f in figs)}")
    return 0

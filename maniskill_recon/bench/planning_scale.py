"""``recon bench planning --scale``: planning at 128 to 4,096 modules; writes ``planning_scale.*``.

Suites per size N (seeded, so every planner sees the same tasks):

- ``reshapeN``: random connected initial and target structures, 30% of the target's orientations free
  (as the 16-64 module reshape suites);
- ``scrambleN``: a random target scrambled by N/4 random legal moves
  (:func:`~maniskill_recon.model.large_tasks.scramble_large`).

Per size, suite and planner: solved % (every plan re-checked by the reference model), moves/LB, wall
time, and peak memory: the planner's Python heap peak (``tracemalloc``, in a second, traced run, since
tracing slows Python down) and the process's peak RSS. The growth exponent of time against N is the
least-squares slope of log(median wall time) against log N. ``--compare-small`` also runs ``best`` on
the 16-64 module suites of the planning benchmark (8 tasks each, 10 s) beside the committed
``planning.json``'s ``best`` rows. The figure ``planning_scale.png`` shows time and moves/LB against N.
"""

from __future__ import annotations

import argparse
import io
import json
import resource
import statistics
import time
import tracemalloc
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from maniskill_recon.bench.distributed import run_jobs
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.model.generators import random_task
from maniskill_recon.model.large_tasks import scramble_large
from maniskill_recon.model.task import Task
from maniskill_recon.planners import plan

DEFAULT_SIZES = "128,256,512,1024,2048,4096"
SCALE_PLANNERS = "best,constructive"
#: the committed planning leaderboard's settings, for the side-by-side table of the small suites
SMALL_PER_SUITE, SMALL_TIME_LIMIT = 8, 10.0


def scale_suites(sizes: Sequence[int], per_size: int, seed: int) -> dict[str, list[Task]]:
    """The seeded reshape and scramble tasks of every size."""
    out: dict[str, list[Task]] = {}
    for n in sizes:
        rng = np.random.default_rng([seed, 3, n])
        out[f"reshape{n}"] = [
            random_task(n, rng, null_orientation_p=0.3, name=f"reshape{n}-{k}") for k in range(per_size)
        ]
        rng = np.random.default_rng([seed, 4, n])
        scrambles = []
        for k in range(per_size):
            base = random_task(n, rng, null_orientation_p=0.3)
            scrambles.append(scramble_large(base.target, base.initial.types, n // 4, rng, f"scramble{n}-{k}"))
        out[f"scramble{n}"] = scrambles
    return out


def run_task(suite: str, task: Task, planners: list[str], time_limit: float, seed: int) -> list[dict]:
    """Plan one task with every planner; each distinct plan is checked once by the reference model."""
    verdicts: dict[tuple, bool] = {}
    records = []
    for name in planners:
        res = plan(task, name, time_limit=time_limit, seed=seed)
        key = None if res.plan is None else tuple(res.plan.moves)
        if key is not None and key not in verdicts:
            verdicts[key] = check_plan(task, res.plan).ok
        ok = key is not None and verdicts[key]
        tracemalloc.start()
        plan(task, name, time_limit=time_limit, seed=seed)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        records.append(
            {
                "suite": suite,
                "kind": suite.rstrip("0123456789"),
                "task": task.name,
                "modules": task.num_modules,
                "planner": name,
                "lb": task.lower_bound(),
                "solved": ok,
                "moves": res.num_moves if ok else None,
                "wall_s": res.wall_s,
                "peak_mb": peak / 2**20,
                "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "repairs": res.info.get("repairs"),
            }
        )
    return records


def exponent(points: dict[int, float]) -> float | None:
    """Least-squares slope of log(time) against log(N)."""
    pts = sorted((n, t) for n, t in points.items() if t > 0)
    if len(pts) < 2:
        return None
    slope = np.polyfit(np.log([n for n, _ in pts]), np.log([t for _, t in pts]), 1)[0]
    return round(float(slope), 3)


def summarise_scale(records: list[dict]) -> tuple[list[dict], dict[str, float | None]]:
    rows = []
    keys = dict.fromkeys((r["modules"], r["kind"], r["planner"]) for r in records)
    for n, kind, name in keys:
        rs = [r for r in records if (r["modules"], r["kind"], r["planner"]) == (n, kind, name)]
        solved = [r for r in rs if r["solved"]]
        ratios = [r["moves"] / r["lb"] for r in solved if r["lb"] > 0]
        walls = [r["wall_s"] for r in rs]
        rows.append(
            {
                "modules": n,
                "suite": kind,
                "planner": name,
                "tasks": len(rs),
                "solved_pct": 100.0 * len(solved) / len(rs),
                "mean_lb": statistics.fmean(r["lb"] for r in rs),
                "moves_per_lb": round(statistics.fmean(ratios), 4) if ratios else None,
                "max_moves_per_lb": round(max(ratios), 4) if ratios else None,
                "excess_pct": round(100 * (statistics.fmean(ratios) - 1), 3) if ratios else None,
                "wall_median_s": statistics.median(walls),
                "wall_max_s": max(walls),
                "peak_heap_mb": round(max(r["peak_mb"] for r in rs), 1),
                "rss_mb": round(max(r["rss_mb"] for r in rs), 1),
            }
        )
    exps = {}
    for name in dict.fromkeys(r["planner"] for r in records):
        by_n: dict[int, list[float]] = {}
        for r in records:
            if r["planner"] == name:
                by_n.setdefault(r["modules"], []).append(r["wall_s"])
        exps[name] = exponent({n: statistics.median(ts) for n, ts in by_n.items()})
    return rows, exps


def run_scale_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise ReconError(f"--sizes must be comma-separated module counts, not {args.sizes!r}") from None
    if not sizes or min(sizes) < 2:
        raise ReconError("--sizes needs module counts of at least 2")
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    per_size = 1 if args.quick else args.tasks_per_suite
    suites = scale_suites(sizes[:2] if args.quick else sizes, per_size, args.seed)
    jobs = [(s, t, planners, args.time_limit, args.seed) for s, ts in suites.items() for t in ts]
    records: list[dict] = []
    t0 = time.perf_counter()
    for recs in run_jobs(run_task, jobs, getattr(args, "ray_address", None)):
        records.extend(recs)
        r = recs[0]
        print(f"{r['task']:16s} LB {r['lb']:5d}  " + "  ".join(_brief(x) for x in recs), flush=True)
    rows, exps = summarise_scale(records)
    for r in rows:
        print(
            f"{r['modules']:5d} {r['suite']:9s} {r['planner']:12s} solved {r['solved_pct']:5.1f}%  "
            f"moves/LB {r['moves_per_lb']}  median {r['wall_median_s']:.3f}s  max {r['wall_max_s']:.3f}s  "
            f"heap {r['peak_heap_mb']} MB  rss {r['rss_mb']} MB"
        )
    print(
        "time exponent (log-log slope of median wall time vs N): "
        + ", ".join(f"{k} {v}" for k, v in exps.items())
    )
    small = _compare_small(args) if args.compare_small and not args.quick else None
    if args.quick:
        return 0
    out_dir = Path(args.out_dir)
    prov = provenance(argv)
    columns = list(rows[0])
    notes = _notes(args, exps, time.perf_counter() - t0, small)
    write_tables(
        out_dir,
        "planning_scale",
        "Planning at scale",
        prov,
        columns,
        rows,
        notes,
        {"time_exponent": exps, "runs": records, "small_suites": small},
    )
    _plot(records, exps, out_dir / "planning_scale.png")
    print(f"wrote {out_dir}/planning_scale.md, .csv, .json, .png")
    return 0


def _brief(r: dict) -> str:
    moves = r["moves"] if r["solved"] else "FAIL"
    return f"{r['planner']} {moves} ({r['wall_s']:.2f}s)"


def _compare_small(args: argparse.Namespace) -> dict:
    """``best`` on the planning benchmark's 16-64 module suites beside the committed leaderboard's rows."""
    from maniskill_recon.bench.planning import suites, summarise

    before_path = Path(args.out_dir) / "planning.json"
    before = json.loads(before_path.read_text()) if before_path.exists() else {"rows": [], "provenance": {}}
    old = {r["suite"]: r for r in before["rows"] if r["planner"] == "best"}
    records = []
    for suite, tasks in suites(SMALL_PER_SUITE, args.seed).items():
        for task in tasks:
            res = plan(task, "best", time_limit=SMALL_TIME_LIMIT, seed=args.seed)
            ok = res.plan is not None and check_plan(task, res.plan).ok
            records.append(
                {
                    "suite": suite,
                    "planner": "best",
                    "task_hash": task.name,
                    "lb": task.lower_bound(),
                    "solved": ok,
                    "moves": res.num_moves if ok else None,
                    "optimal": bool(res.optimal and ok),
                    "wall_s": res.wall_s,
                }
            )
    rows = []
    for r in summarise(records, ["best"]):
        o = old.get(r["suite"], {})
        rows.append(
            {
                "suite": r["suite"],
                "tasks": r["tasks"],
                "solved_pct_before": o.get("solved_pct"),
                "solved_pct_now": r["solved_pct"],
                "moves_per_lb_before": o.get("moves_per_lb"),
                "moves_per_lb_now": r["moves_per_lb"],
                "mean_moves_before": o.get("mean_moves"),
                "mean_moves_now": r["mean_moves"],
                "proven_optimal_pct_before": o.get("proven_optimal_pct"),
                "proven_optimal_pct_now": r["proven_optimal_pct"],
                "wall_median_s_before": o.get("wall_median_s"),
                "wall_median_s_now": r["wall_median_s"],
            }
        )
    return {"before_commit": before.get("provenance", {}).get("commit"), "rows": rows, "runs": records}


def _md_table(rows: list[dict]) -> str:
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [
            "-" if r[c] is None else (f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c])) for c in cols
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _notes(args: argparse.Namespace, exps: dict, elapsed: float, small: dict | None) -> str:
    text = (
        "moves/LB: mean (and max) over solved tasks of moves / lower bound (LB = unsatisfied target "
        "entries); excess_pct: the mean of moves/LB - 1, in percent. solved: the plan passes the "
        "reference checker. wall: the planner's own time, "
        f"limit {args.time_limit} s per task and planner, one process, sequential runs. peak_heap_mb: "
        "the planner's Python heap peak (tracemalloc, a separate traced run); rss_mb: the whole "
        "process's peak resident memory so far (interpreter, numpy and torch included). reshapeN: random "
        "initial and target structures; scrambleN: a random target scrambled by N/4 random legal moves. "
        f"Whole run {elapsed:.0f} s.\n\nGrowth exponent of the median wall time against N (least-squares "
        "log-log slope over all sizes): "
        + ", ".join(f"`{k}` {v}" for k, v in exps.items())
        + ". `best` up to 256 modules spends up to 5 s on exact end-game repair, which flattens its curve "
        "there; above, it is `constructive`.\n\n![time and moves/LB against N](planning_scale.png)"
    )
    if small:
        text += (
            f"\n\n## `best` on the 16-64 module suites, side by side\n\nBefore: the committed "
            f"`planning.json` (commit `{small['before_commit']}`); now: this run, same tasks "
            f"({SMALL_PER_SUITE} per suite, {SMALL_TIME_LIMIT} s).\n\n" + _md_table(small["rows"])
        )
    return text


def _plot(records: list[dict], exps: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_r) = plt.subplots(1, 2, figsize=(11, 4.2))
    groups = dict.fromkeys((r["planner"], r["kind"]) for r in records)
    for name, kind in groups:
        rs = [r for r in records if (r["planner"], r["kind"]) == (name, kind)]
        ns = sorted({r["modules"] for r in rs})
        med = [statistics.median(r["wall_s"] for r in rs if r["modules"] == n) for n in ns]
        ratio = [
            statistics.fmean(
                r["moves"] / r["lb"] for r in rs if r["modules"] == n and r["solved"] and r["lb"]
            )
            for n in ns
        ]
        style = "-o" if kind == "reshape" else "--s"
        ax_t.plot(ns, med, style, label=f"{name} {kind} (exp. {exps.get(name)})")
        ax_r.plot(ns, ratio, style, label=f"{name} {kind}")
    ns = sorted({r["modules"] for r in records})
    t0 = statistics.median(r["wall_s"] for r in records if r["modules"] == ns[0])
    for p, ls in ((1, ":"), (2, "-.")):
        ax_t.plot(ns, [t0 * (n / ns[0]) ** p for n in ns], ls, color="grey", label=f"N^{p}")
    ax_t.set_yscale("log")
    ax_t.set(xlabel="modules N", ylabel="median wall time (s)", title="time against N")
    ax_r.set(xlabel="modules N", ylabel="mean moves / LB", title="plan length against the lower bound")
    ax_r.axhline(1.0, color="grey", lw=0.8)
    for ax in (ax_t, ax_r):
        ax.set_xscale("log", base=2)
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())

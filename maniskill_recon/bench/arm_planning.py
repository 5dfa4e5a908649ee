"""``recon bench arm``: executable planning over suites, every plan then executed in physics.

Suites (``--tasks-per-suite`` tasks each, seeded by ``--seed``):

* ``bundled``: the bundled tasks named in ``--exec-tasks`` (all of them);
* ``scramble16``: default16's target scrambled by ``2 .. 16`` random legal moves (depths spread);
* ``unseen16``: random 16-module targets (not default16's), each scrambled by 8 moves;
* ``reshape16``: random 16-module reshapes (random start, random target);
* ``small``: random reshapes of 4 to 6 modules.

Each task is planned with each of ``--planners`` (default ``arm_aware``; see :data:`PLANNERS`) under
``--time-limit``; a plan is replayed with the arm's base
tracked (every move must be executable) and then executed by
:func:`~maniskill_recon.sim.execute.execute_plan` (carries simulated; walks planned and simulated for
the bundled suite unless ``--bundled-walking kinematic``, planned only elsewhere). Per suite: solved %, proven
impossible % (the search exhausted its move model), carries / LB (mean over solved), walking
steps (mean), plan time median / p95, executed % (of the solved) and unexpected contact steps.
A JSON per task is kept next to the tables (``arm_planning_tasks.json``), with the task and plan
files of every solved task (``files``) for ``recon execute``. ``--workers N`` runs N tasks at once,
each in its own process (the same rows; each task's plan time is then measured beside another task).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from itertools import islice
from typing import Any

import numpy as np
from tqdm import tqdm

from maniskill_recon.assets import bundled_task, default_task
from maniskill_recon.bench.distributed import run_jobs
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import plan_to_dict, task_to_dict, write_json_atomic
from maniskill_recon.model.generators import random_task, random_types, scramble
from maniskill_recon.model.task import Task
from maniskill_recon.motion.feasibility import count_executable
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.planners import plan

SUITES = ("bundled", "scramble16", "unseen16", "reshape16", "small")
#: Planners whose plans are meant for the arm: the search and the released policies restricted to
#: executable moves (``recon bench arm --planners``; the lattice planners' plans mostly are not).
PLANNERS = ("arm_aware", "arm_greedy", "il_arm", "il_a3c_arm", "il_a3c_goal_arm", "il_a3c_goal_arm_beam")


def suite_tasks(suite: str, count: int, seed: int, bundled: Sequence[str]) -> list[Task]:
    """The tasks of one suite (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    if suite == "bundled":
        return [bundled_task(name) for name in bundled]
    if suite == "scramble16":
        base = default_task()
        depths = np.linspace(2, 16, count).round().astype(int) if count > 1 else [8]
        return [
            scramble(base, base.initial.types, int(d), rng, name=f"default16-d{d}-s{seed}-{k}")
            for k, d in enumerate(depths)
        ]
    if suite == "unseen16":
        out = []
        for k in range(count):
            shape = random_task(16, rng, name="shape")
            types = shape.initial.types
            out.append(scramble(shape.target, types, 8, rng, name=f"unseen16-d8-s{seed}-{k}"))
        return out
    if suite == "reshape16":
        return [random_task(16, rng, name=f"reshape16-s{seed}-{k}") for k in range(count)]
    if suite == "small":
        return [
            random_task(int(n), rng, random_types(int(n), rng), name=f"small{n}-s{seed}-{k}")
            for k, n in enumerate(rng.integers(4, 7, count))
        ]
    raise ValueError(f"unknown suite {suite!r} (known: {', '.join(SUITES)})")


def run_task(
    task: Task,
    time_limit: float,
    walking: str,
    execute: bool = True,
    exec_time_limit: float | None = None,
    planner: str = "arm_aware",
) -> dict[str, Any]:
    """Plan one task with ``planner`` (one of :data:`PLANNERS`) from a cold oracle (as ``recon plan``
    in a fresh process: no task's plan time profits from another's checks), replay it with base
    tracking, execute it (stopped after ``exec_time_limit`` wall seconds)."""
    ORACLE.clear()
    res = plan(task, planner, time_limit=time_limit)
    row: dict[str, Any] = dict(
        planner=planner,
        task=task.name,
        modules=task.num_modules,
        lb=task.lower_bound(),
        solved=res.plan is not None,
        impossible=bool(res.info.get("exhausted")),
        optimal=res.optimal,
        method=res.info.get("method"),
        carries=None if res.plan is None else len(res.plan.moves),
        walking_steps=res.info.get("walking_steps"),
        plan_s=res.wall_s,
        reason=res.info.get("reason"),
        # arm_aware's first answer (the released policies') and who gave it
        incumbent=res.info.get("incumbent"),
        incumbent_policy=res.info.get("incumbent_policy"),
    )
    if res.plan is None:
        return row
    # the files `recon execute` takes, to replay or inspect this task's plan on its own
    row["files"] = dict(task=task_to_dict(task), plan=plan_to_dict(res.plan))
    counted = count_executable(task, res.plan)
    row["replay_executable"] = counted["executable"] == len(res.plan.moves)
    if row["walking_steps"] is None:
        # planners that do not count their walks (the policies): the replay's walks, which track
        # the base the same way the search does
        row["walking_steps"] = counted["walking_steps"]
    if execute and res.plan.moves:
        from maniskill_recon.sim.execute import execute_plan  # SAPIEN only when executing

        rep = execute_plan(task, res.plan, walking=walking, time_limit=exec_time_limit)
        row.update(
            executed=bool(rep["success"]),
            moves_done=rep["moves_done"],
            failed_reason=rep["reason"],
            unexpected_contact_steps=rep["totals"]["carry_contact_steps"]
            + rep["totals"]["walking_contact_steps"],
            dock_pos_error_mm_max=rep["totals"]["dock_pos_error_mm"].get("max")
            if rep["totals"]["dock_pos_error_mm"]
            else None,
            sim_to_wall=rep["totals"]["sim_to_wall"],
            fine_aligned_moves=rep["totals"]["fine_aligned_moves"],
        )
    return row


def summarise(suite: str, rows: list[dict[str, Any]], planner: str = "arm_aware") -> dict[str, Any]:
    """One table row per suite and planner."""
    n = len(rows)
    solved = [r for r in rows if r["solved"]]
    times = [r["plan_s"] for r in rows]
    executed = [r for r in solved if r.get("executed")]
    ratio = [r["carries"] / r["lb"] for r in solved if r["lb"]]
    return dict(
        suite=suite,
        planner=planner,
        tasks=n,
        solved_pct=100.0 * len(solved) / n if n else None,
        impossible_pct=100.0 * sum(r["impossible"] for r in rows) / n if n else None,
        optimal=sum(r["optimal"] for r in solved),
        carries_per_lb=float(np.mean(ratio)) if ratio else None,
        walking_steps=_mean_known([r["walking_steps"] for r in solved]),
        plan_s_median=float(np.median(times)) if times else None,
        plan_s_p95=float(np.percentile(times, 95)) if times else None,
        executed_pct=100.0 * len(executed) / len(solved) if solved else None,
        unexpected_contact_steps=sum(r.get("unexpected_contact_steps") or 0 for r in solved),
        fine_aligned_moves=sum(r.get("fine_aligned_moves") or 0 for r in solved),
    )


def _mean_known(values: list[float | None]) -> float | None:
    """The mean of the known values; None when none is known (a missing count is not a zero)."""
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


def arm_planners(text: str) -> list[str]:
    """``--planners`` for this bench: the CLI's default (the lattice planners) means ``arm_aware``;
    a planner whose plans are not meant for the arm is a one-line error."""
    from maniskill_recon.bench.planning import DEFAULT_PLANNERS

    names = ["arm_aware"] if text == DEFAULT_PLANNERS else [p.strip() for p in text.split(",") if p.strip()]
    if bad := [p for p in names if p not in PLANNERS]:
        raise ReconError(
            f"recon bench arm: unknown planner(s) {', '.join(bad)} (choose from {', '.join(PLANNERS)})"
        )
    return names


def run_arm_planning_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    bundled = [t for t in args.exec_tasks.split(",") if t]
    if args.quick:
        row = run_task(bundled_task("example-L4"), 30.0, "kinematic")
        print(row)
        return 0 if row["solved"] and row.get("executed") else 1
    suites = [s for s in args.suites.split(",") if s]
    planners = arm_planners(args.planners)
    per_task: dict[str, list[dict[str, Any]]] = {}
    table = []
    jobs, groups = [], []  # one job per (suite, planner, task); the groups in table order
    for suite in suites:
        tasks = suite_tasks(suite, args.tasks_per_suite, args.seed, bundled)
        walking = args.bundled_walking if suite == "bundled" else "kinematic"
        for planner in planners:
            groups.append((suite, planner, len(tasks)))
            jobs += [(t, args.time_limit, walking, True, args.exec_time_limit, planner) for t in tasks]
    done = run_jobs(run_task, jobs, workers=getattr(args, "workers", 1))
    with tqdm(total=len(jobs), desc="arm planning") as bar:
        for suite, planner, count in groups:
            rows = []
            for row in islice(done, count):
                rows.append(row)
                bar.update(1)
                tqdm.write(
                    json.dumps({k: v for k, v in row.items() if k not in ("reason", "files")}, default=str)
                )
            per_task.setdefault(suite, []).extend(rows)
            table.append(summarise(suite, rows, planner))
            tqdm.write(str(table[-1]))
    bundled_walks = "simulated" if args.bundled_walking == "physical" else "planned only"
    notes = (
        f"{', '.join(planners)} per task under the time limit (the *_arm planners: the released policy, "
        "greedy over the moves the arm can carry out); solved = an executable plan reaching the target "
        "(replayed with the arm's base tracked); impossible = the A* exhausted its move model; "
        "carries_per_lb = mean over solved tasks; executed = the plan executed in SAPIEN (carries "
        f"simulated with the dynamic payload; walks {bundled_walks} for the bundled suite, planned only "
        "for the others; each execution stopped after "
        f"{args.exec_time_limit:g} s of wall time); unexpected_contact_steps summed over executed plans; "
        "fine_aligned_moves: carries that ended their script outside the docking tolerance and were "
        "fine-aligned on the arm's own estimate (summed over executed plans); optimal = solved with "
        "the fewest carries of the search's move model proven (A* exhausted below the plan)."
    )
    write_tables(
        args.out_dir, "arm_planning", "Executable planning", provenance(argv), list(table[0]), table, notes
    )
    write_json_atomic(f"{args.out_dir}/arm_planning_tasks.json", per_task)
    print(f"wrote {args.out_dir}/arm_planning.md, .csv, .json and arm_planning_tasks.json")
    return 0

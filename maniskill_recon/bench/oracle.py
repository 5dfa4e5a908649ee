"""``recon bench oracle``: the memoised executability oracle side by side with ``plan_handling``.

Triples (configuration, move, base) are drawn along a random walk of legal canonical moves from a
bundled task's start (half of them with a fixed base face, half with the base free). Each triple
is answered three times in one process, one after the other: by today's direct check
(:func:`~maniskill_recon.motion.handling.plan_handling`), by the oracle the first time (cold: its
blocked-cell sets are computed) and by the oracle again (warm: set tests). Every answer of the
oracle is compared with the direct one (executable or not, and the same base, grasp face, roll and
joint path). ``ratio`` = direct / warm, on medians.
"""

from __future__ import annotations

import argparse
import random
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.motion.handling import HandlingSetup, plan_handling
from maniskill_recon.motion.oracle import CarryOracle
from maniskill_recon.planners.problem import SearchProblem


def _answer(fn, *args) -> HandlingSetup | str:
    try:
        return fn(*args)
    except ValueError as err:
        return str(err)


def same_answer(a: HandlingSetup | str, b: HandlingSetup | str) -> bool:
    """Whether two answers agree: the same refusal, or the same base, grasp, roll and path."""
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return (
        a.base == b.base
        and a.grasp_face == b.grasp_face
        and a.roll == b.roll
        and np.allclose(a.path.q_key, b.path.q_key, atol=1e-9)
    )


def compare(task_name: str, triples: int, seed: int) -> dict[str, Any]:
    """Time and compare ``triples`` random triples of one bundled task (see the module docstring)."""
    rng = random.Random(seed)
    problem = SearchProblem(bundled_task(task_name))
    oracle = CarryOracle()
    s = problem.initial
    direct, cold, warm, agree, feasible = [], [], [], 0, 0
    for _ in range(triples):
        step = rng.choice(list(problem.all_steps(s)))
        config, move = problem.configuration(s), problem.to_move(s, step)
        base = None
        if rng.random() < 0.5:
            p = rng.randrange(len(config))
            base = (config.ids[p], rng.randrange(6))
        times = []
        answers = []
        for fn in (plan_handling, oracle.plan, oracle.plan):
            t0 = time.perf_counter()
            answers.append(_answer(fn, config, move, base))
            times.append(time.perf_counter() - t0)
        direct.append(times[0])
        cold.append(times[1])
        warm.append(times[2])
        agree += same_answer(answers[0], answers[1]) and same_answer(answers[0], answers[2])
        feasible += not isinstance(answers[0], str)
        s = problem.apply(s, step)
    ms = lambda xs, q: float(np.percentile(xs, q) * 1e3)  # noqa: E731
    return {
        "task": task_name,
        "triples": triples,
        "executable": feasible,
        "agree": agree,
        "direct_ms_median": ms(direct, 50),
        "cold_ms_median": ms(cold, 50),
        "warm_ms_median": ms(warm, 50),
        "warm_ms_p95": ms(warm, 95),
        "ratio": float(np.median(direct) / np.median(warm)),
        "situations": len(oracle),
    }


def run_oracle_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    tasks = ["line6"] if args.quick else [t for t in args.exec_tasks.split(",") if t]
    triples = 4 if args.quick else args.tasks_per_suite
    rows = []
    for name in tasks:
        row = compare(name, triples, args.seed)
        rows.append(row)
        print(
            f"{name}: {row['agree']}/{row['triples']} agree ({row['executable']} executable); direct "
            f"{row['direct_ms_median']:.1f} ms, oracle cold {row['cold_ms_median']:.1f} ms, warm "
            f"{row['warm_ms_median']:.2f} ms (p95 {row['warm_ms_p95']:.2f}); {row['ratio']:.0f}x",
            flush=True,
        )
    if args.quick:
        return 0 if all(r["agree"] == r["triples"] for r in rows) else 1
    notes = (
        "Per triple (configuration, move, base face or free base) along a random walk of legal moves: "
        "direct = plan_handling, cold = the oracle's first answer (computes its blocked-cell sets), "
        "warm = its second answer (set tests). Times are medians per check on this machine, all in one "
        "process. agree = the oracle gave the direct check's answer (refusal, or the same base, grasp, "
        "roll and joint path). ratio = direct / warm medians."
    )
    cols = list(rows[0])
    write_tables(args.out_dir, "oracle", "Executability oracle", provenance(argv), cols, rows, notes)
    print(f"wrote {args.out_dir}/oracle.md, .csv, .json")
    return 0 if all(r["agree"] == r["triples"] for r in rows) else 1

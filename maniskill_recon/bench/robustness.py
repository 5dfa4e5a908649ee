"""``recon bench robustness``: one executable plan per task, executed once per seed with noise.

Each task of ``--exec-tasks`` is planned once with ``arm_aware``; the plan is then executed by
:func:`~maniskill_recon.sim.execute.execute_plan` (walks simulated) once per seed of ``--seeds``,
every episode starting with Gaussian joint noise of std ``--init-noise`` rad (default 0.01). Per
(task, noise): runs, successes, moves executed (min), docking error before the latch (median and
max over every docked move of every run, mm and deg), worst path deviation, unexpected contact
steps, and the failures' reasons.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.planners import plan


def run_robustness_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from maniskill_recon.sim.execute import execute_plan  # loads SAPIEN

    tasks = ["example-L4"] if args.quick else [t for t in args.exec_tasks.split(",") if t]
    seeds = [1, 2] if args.quick else [int(s) for s in args.seeds.split(",") if s]
    rows: list[dict[str, Any]] = []
    for name in tasks:
        task = bundled_task(name)
        res = plan(task, "arm_aware", time_limit=args.time_limit)
        if res.plan is None:
            print(f"{name}: no executable plan ({res.info.get('reason')})")
            continue
        reports = [
            execute_plan(task, res.plan, seed=s, init_noise=args.init_noise)
            for s in tqdm(seeds, desc=f"{name} @ {args.init_noise} rad")
        ]
        docked = [m for r in reports for m in r["moves"] if m.get("success")]
        pos = [m["dock_pos_error_mm"] for m in docked]
        ang = [m["dock_angle_error_deg"] for m in docked]
        rows.append(
            dict(
                task=name,
                carries=len(res.plan.moves),
                init_noise_rad=args.init_noise,
                runs=len(reports),
                successes=sum(r["success"] for r in reports),
                min_moves_done=min(r["moves_done"] for r in reports),
                dock_pos_error_mm_median=float(np.median(pos)) if pos else None,
                dock_pos_error_mm_max=float(np.max(pos)) if pos else None,
                dock_angle_error_deg_median=float(np.median(ang)) if ang else None,
                dock_angle_error_deg_max=float(np.max(ang)) if ang else None,
                max_path_deviation_mm=max(r["totals"]["max_path_deviation_mm"] for r in reports),
                unexpected_contact_steps=sum(
                    r["totals"]["carry_contact_steps"] + r["totals"]["walking_contact_steps"] for r in reports
                ),
                failures="; ".join(
                    f"seed {s}: move {r['failed_move']}: {r['reason']}"
                    for s, r in zip(seeds, reports, strict=True)
                    if not r["success"]
                )
                or "-",
            )
        )
        print(rows[-1], flush=True)
    if not rows:
        print("recon bench robustness: no task got an executable plan (raise --time-limit?)", file=sys.stderr)
        return 1
    if args.quick:
        return 0 if rows[0]["successes"] == rows[0]["runs"] else 1
    notes = (
        "Every episode (carry and walking swing) starts with Gaussian joint noise of the stated std, "
        "one seed per run; dock errors are measured before the latch to the structure, over every "
        "docked move of every run."
    )
    write_tables(
        args.out_dir, "robustness", "Execution robustness", provenance(argv), list(rows[0]), rows, notes
    )
    print(f"wrote {args.out_dir}/robustness.md, .csv, .json")
    return 0

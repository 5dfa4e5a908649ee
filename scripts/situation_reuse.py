"""How often do the oracle's relative situations of one arm_aware plan recur in other tasks?

    python scripts/situation_reuse.py --out-dir /tmp/reuse            # 6 training tasks
    python scripts/situation_reuse.py --out-dir /tmp/reuse --train 20 # more (resumes: done tasks are kept)

Each task is planned (``arm_aware``, ``--time-limit``) in a process of its own, as ``recon plan``
does, and the keys of the situations its shared oracle computed are written to
``OUT/<task>.keys.json`` (``nonempty``: situations with at least one IK branch, the ones whose
paths and tests cost time; ``empty``: out of reach or without IK). Training tasks are unseen16-style
(a random 16-module target scrambled by 8 moves) drawn with ``numpy.random.default_rng(SEED0 + k)``;
``recon bench arm`` seeds its suites with ``default_rng(--seed)`` (0 by default), and a training
target that equals a benchmark target is refused. The benchmark tasks are the unseen16 tasks of
``leaderboard/arm_planning_tasks.json`` and the bundled default16 and station16. The report: per
benchmark task, the share of its non-empty situations already computed by some training task,
after 1, 2, ... training tasks; ``OUT/reuse.json`` has the numbers.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.arm_planning import suite_tasks
from maniskill_recon.model.files import load_task, task_from_dict, task_to_dict, write_json_atomic
from maniskill_recon.model.generators import random_task, scramble
from maniskill_recon.model.task import Task

ROOT = Path(__file__).resolve().parent.parent
BENCH_FILE = ROOT / "leaderboard" / "arm_planning_tasks.json"


def _target_cells(task: Task) -> tuple:
    return tuple(sorted((e.type, e.cell, e.orientation) for e in task.target.entries))


def benchmark_tasks() -> list[Task]:
    """The unseen16 tasks of the arm-planning leaderboard, then default16 and station16."""
    rows = json.loads(BENCH_FILE.read_text())["unseen16"]
    seen, out = set(), []
    for row in rows:
        if row["task"] not in seen and "files" in row:
            seen.add(row["task"])
            out.append(task_from_dict(row["files"]["task"]))
    return out + [bundled_task("default16"), bundled_task("station16")]


def training_tasks(count: int, seed0: int, bench: list[Task]) -> list[Task]:
    """``count`` unseen16-style tasks from seeds ``seed0 ..``, none with a benchmark's target."""
    taken = {_target_cells(t) for t in bench}
    taken |= {_target_cells(t) for s in range(3) for t in suite_tasks("unseen16", 10, s, [])}
    out = []
    for k in range(count):
        rng = np.random.default_rng(seed0 + k)
        shape = random_task(16, rng, name="shape")
        task = scramble(shape.target, shape.initial.types, 8, rng, name=f"train16-d8-s{seed0 + k}")
        if _target_cells(task) in taken:
            raise SystemExit(f"situation_reuse: training seed {seed0 + k} draws a benchmark target")
        out.append(task)
    return out


def plan_one(task_file: str, out: str, time_limit: float) -> None:
    """Plan one task with the shared oracle and write its situation keys (the child process)."""
    from maniskill_recon.motion.oracle import ORACLE
    from maniskill_recon.planners import plan

    task = load_task(task_file)
    t0 = time.perf_counter()
    result = plan(task, "arm_aware", time_limit=time_limit, seed=0)
    items = ORACLE.situation_keys().items()
    write_json_atomic(
        out,
        {
            "task": task.name,
            "plan_s": time.perf_counter() - t0,
            "carries": None if result.plan is None else len(result.plan.moves),
            "nonempty": sorted(k.hex() for k, v in items if v),
            "empty": sorted(k.hex() for k, v in items if not v),
        },
    )


def _keys(out_dir: Path, tasks: list[Task], time_limit: float) -> list[dict]:
    """Each task's key file, planned in a child process unless it exists (resume)."""
    rows = []
    for task in tqdm(tasks, desc="plans", unit="task"):
        path = out_dir / f"{task.name}.keys.json"
        if not path.exists():
            task_file = out_dir / f"{task.name}.task.json"
            write_json_atomic(task_file, task_to_dict(task))
            one = ["--one", str(task_file), str(path), "--time-limit", str(time_limit)]
            subprocess.run([sys.executable, __file__, *one], check=True)
        rows.append(json.loads(path.read_text()))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", required=False, help="key files and reuse.json go here")
    ap.add_argument("--train", type=int, default=6, help="training tasks (default 6)")
    ap.add_argument("--seed0", type=int, default=1000, help="first training seed (default 1000)")
    ap.add_argument("--time-limit", type=float, default=120.0, help="per plan, seconds (default 120)")
    ap.add_argument("--one", nargs=2, metavar=("TASK", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        plan_one(*args.one, args.time_limit)
        return 0
    if not args.out_dir:
        ap.error("--out-dir is required")
    if args.train < 1:
        ap.error("--train must be at least 1")
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bench = benchmark_tasks()
    train = _keys(out_dir, training_tasks(args.train, args.seed0, bench), args.time_limit)
    tested = _keys(out_dir, bench, args.time_limit)
    report: dict = {"train": [r["task"] for r in train], "tasks": {}}
    for row in tested:
        want = set(row["nonempty"])
        seen: set[str] = set()
        curve = []
        for t in train:
            seen |= set(t["nonempty"])
            curve.append(len(want & seen) / max(1, len(want)))
        report["tasks"][row["task"]] = {"nonempty": len(want), "empty": len(row["empty"]), "hit_after": curve}
        hits = " ".join(f"{h:.0%}" for h in curve)
        print(f"{row['task']}: {len(want)} non-empty situations; seen after 1..{len(train)} training: {hits}")
    union = set().union(*(set(t["nonempty"]) for t in train))
    report["train_union_nonempty"] = len(union)
    print(f"training: {len(train)} tasks, {len(union)} distinct non-empty situations")
    write_json_atomic(out_dir / "reuse.json", report)
    return 0


if __name__ == "__main__":
    sys.exit(main())

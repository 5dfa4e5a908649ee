"""``recon demo``: the whole pipeline on one task, with progress throughout and a summary.

1. The lattice plan (``best`` by default) with its proof of optimality
   (:func:`~maniskill_recon.report.proof`).
2. The executable plan for the arm (``arm_aware``). For the default task the committed plan
   ``leaderboard/videos/default16.arm_aware.plan.json`` is reused when it is present, is for this
   task and passes the checker (legal, reaches the target); the summary says so, and ``--replan``
   plans it live instead (about 45 s on 2 cores).
3. Its execution in physics (:func:`~maniskill_recon.sim.execute.execute_plan`), the execution
   report and, unless ``no_video``, the video (:mod:`maniskill_recon.render.video`).
4. A one-page summary with the paths of everything written into ``out``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from maniskill_recon.assets import ASSETS_DIR, bundled_task
from maniskill_recon.model import Plan, Task
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import load_plan, load_task, plan_to_dict, write_json_atomic

DEFAULT_TASK = "default16"
#: Committed executable plans the demo may reuse (checked first), by task name.
CACHED_PLANS = {"default16": ASSETS_DIR.parent / "leaderboard" / "videos" / "default16.arm_aware.plan.json"}


@dataclass
class DemoResult:
    """What the demo did and wrote."""

    task: str
    lattice: dict[str, Any] = field(default_factory=dict)
    arm: dict[str, Any] = field(default_factory=dict)
    execution: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0
    ok: bool = False


def resolve(task: str) -> Task:
    """A bundled task name (``default16``) or a recon-task/1 file."""
    if os.sep in task or task.endswith(".json"):
        return load_task(task)
    try:
        return bundled_task(task)
    except ReconError:
        raise ReconError(f"no bundled task {task!r} (give a recon-task/1 file or a bundled name)") from None


def cached_plan(task: Task) -> tuple[Plan, Path] | None:
    """The committed arm-aware plan of ``task`` if there is one, for this task, and valid."""
    path = CACHED_PLANS.get(task.name)
    if path is None or not path.is_file():
        return None
    plan = load_plan(path)
    if plan.task != task.name or not check_plan(task, plan).ok:
        return None
    return plan, path


def run_demo(
    task: Task,
    out: str | os.PathLike[str],
    video: bool = True,
    replan: bool = False,
    planner: str = "best",
    time_limit: float | None = None,
    walking: str = "physical",
    console: Console | None = None,
) -> DemoResult:
    """Run the pipeline on ``task`` into the folder ``out`` (see the module docstring)."""
    from maniskill_recon.planners import plan as run_planner
    from maniskill_recon.report import print_result, proof

    console = console or Console(stderr=True)
    t0 = time.perf_counter()
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    res = DemoResult(task.name)
    console.rule(f"1/3 lattice plan: {task.name}, {task.num_modules} modules, planner {planner}")
    with console.status(f"planning with {planner} ..."):
        lattice = run_planner(task, planner, time_limit=time_limit)
    print_result(task, lattice, console)
    if lattice.plan is None or not check_plan(task, lattice.plan).ok:
        raise ReconError(f"{planner} found no valid lattice plan for {task.name}")
    path = out_dir / f"{task.name}.{planner}.plan.json"
    write_json_atomic(path, plan_to_dict(lattice.plan))
    res.files["lattice plan"] = str(path)
    res.lattice = dict(
        planner=planner, moves=len(lattice.plan.moves), optimal=lattice.optimal, proof=proof(task, lattice),
        wall_s=lattice.wall_s,
    )  # fmt: skip

    console.rule("2/3 executable plan for the arm: arm_aware")
    cached = None if replan else cached_plan(task)
    if cached is not None:
        arm_plan, source = cached
        how = f"reused {source} (checked: for {task.name}, legal, reaches the target; --replan plans it live)"
        arm_wall = 0.0
    else:
        with console.status("planning with arm_aware (every move executable by walker5) ..."):
            arm = run_planner(task, "arm_aware")
        if arm.plan is None:
            raise ReconError(
                f"arm_aware found no executable plan for {task.name}: {arm.info.get('reason', '')}"
            )
        arm_plan, arm_wall, how = arm.plan, arm.wall_s, f"planned live in {arm.wall_s:.1f} s"
    console.print(f"arm_aware: {len(arm_plan.moves)} carries, {how}")
    path = out_dir / f"{task.name}.arm_aware.plan.json"
    write_json_atomic(path, plan_to_dict(arm_plan))
    res.files["executable plan"] = str(path)
    res.arm = dict(moves=len(arm_plan.moves), source=how, wall_s=arm_wall)

    console.rule(f"3/3 execution in physics (SAPIEN, walks {walking})" + (", video" if video else ""))
    from maniskill_recon.sim.execute import execute_plan  # loads SAPIEN

    video_path = out_dir / f"{task.name}.mp4" if video else None
    report_path = out_dir / f"{task.name}.execution.json"
    rep = execute_plan(task, arm_plan, video=video_path, report=report_path, walking=walking, progress=True)
    res.files["execution report"] = str(report_path)
    if "video" in rep:
        res.files["video"] = rep["video"]["path"]
    res.execution = rep
    res.ok = bool(rep["success"])
    res.wall_s = time.perf_counter() - t0
    return res


def summary_table(res: DemoResult) -> Table:
    """The one-page summary."""
    rep = res.execution
    tot, final = rep["totals"], rep["final"]
    table = Table(title=f"recon demo: {res.task}", show_header=False, title_justify="left")
    table.add_column("what", style="bold")
    table.add_column("result")
    table.add_row(
        "lattice plan", f"{res.lattice['moves']} moves by {res.lattice['planner']}; {res.lattice['proof']}"
    )
    table.add_row("executable plan", f"{res.arm['moves']} carries (arm_aware), {res.arm['source']}")
    table.add_row(
        "execution",
        f"{'success' if rep['success'] else 'FAILED'}: {rep['moves_done']}/{rep['moves_total']} moves, "
        f"{tot['walking_steps']} walking steps ({rep['walking']}); "
        + ("" if rep["reason"] is None else f"stopped: {rep['reason']}; ")
        + f"{tot['sim_time_s']:.0f} s simulated in {tot['wall_time_s']:.0f} s",
    )
    table.add_row(
        "accuracy",
        f"largest target-module error {final['max_pos_error_m'] * 1e3:.2f} mm, "
        f"{final['max_angle_error_deg']:.3f} deg; unexpected contact steps: "
        f"{tot['carry_contact_steps']} carrying, {tot['walking_contact_steps']} walking",
    )
    if "video" in rep:
        v = rep["video"]
        size = Path(v["path"]).stat().st_size / 1e6
        table.add_row(
            "video",
            f"{v['seconds']:.1f} s at {v['fps']} fps, {v['speedup']:.1f}x real time, {size:.1f} MB, "
            f"one fixed camera" + ("" if v["complete"] else " (stopped while rendering: partial)"),
        )
    for name, path in res.files.items():
        table.add_row(name, path)
    table.add_row("wall time", f"{res.wall_s:.0f} s in all")
    return table

"""``recon bench execution``: lattice plan vs arm-aware plan, and the arm-aware plan played in SAPIEN.

Per task of ``--exec-tasks`` (bundled task names; default ``default16``):

1. The task is planned with ``best`` (lattice moves only) and with ``arm_aware`` (only moves
   walker5 can carry out from a base face it can walk to). For both: moves, LB, the plan's
   executable moves (:func:`~maniskill_recon.motion.feasibility.count_executable`, base tracked),
   walking steps and planning time.
2. The arm-aware plan (or, when it stopped early, its executable partial plan) is executed with
   :func:`~maniskill_recon.sim.execute.execute_plan` (no video): per move success, walking steps,
   arm path length (foot_b's path in the carry, metres), sim time, wall time, max joint tracking
   error, contacts with the structure, module pose errors; overall success, final pose errors and
   the sim-time / wall-time ratio.

Writes ``<out>/execution.{md,csv,json}`` (one table, a ``task`` column). ``--quick``: the 3-move
example-L4 task, writes nothing.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Sequence
from typing import Any

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.contacts import CLASSES, merge
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.files import plan_to_dict
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.motion.feasibility import count_executable
from maniskill_recon.planners import arm_plan as _arm_plan  # noqa: F401  (registers "arm_aware")
from maniskill_recon.planners import plan

PLANNERS = ("best", "arm_aware")
COLUMNS = [
    "task",
    "row",
    "planner",
    "moves",
    "lb",
    "reaches_target",
    "executable",
    "walking_steps",
    "plan_wall_s",
    "success",
    "arm_path_m",
    "joint_travel_rad",
    "sim_time_s",
    "wall_time_s",
    "sim_to_wall",
    "max_tracking_error_rad",
    "max_path_deviation_mm",
    "contact_steps",
    *[f"contacts.{c}" for c in CLASSES],
    "expected_contact_steps",
    "walk_contact_steps",
    "walk_max_tracking_error_rad",
    "walk_max_path_deviation_mm",
    "max_impulse",
    "dock_pos_error_mm",
    "dock_angle_error_deg",
    "pos_error_mm",
    "angle_error_deg",
    "bus_drift_mm",
    "bus_rotation_deg",
    "momentum_ratio",
    "body_momentum_ratio",
    "reason",
]
#: The runs of the arm-aware plan: (walking, bus); per-move rows for the simulated walks.
RUNS = (("physical", "fixed"), ("kinematic", "fixed"), ("physical", "free"))


def _plan_row(
    task: Task, name: str, time_limit: float, seed: int
) -> tuple[dict[str, Any], Plan | None, dict[str, Any]]:
    """The 'plan' row of one planner, its plan (partial if it stopped early) and the planner's info."""
    res = plan(task, name, time_limit=time_limit, seed=seed)
    p = res.plan if res.plan is not None else res.info.get("partial_plan")
    counts = count_executable(task, p) if p is not None else None
    row = dict(
        row=f"plan {name}",
        planner=name,
        moves=None if p is None else len(p.moves),
        lb=task.lower_bound(),
        reaches_target=res.plan is not None and check_plan(task, res.plan).ok,
        executable=None if counts is None else counts["executable"],
        walking_steps=None if counts is None else counts["walking_steps"],
        plan_wall_s=res.wall_s,
    )
    info = {k: v for k, v in res.info.items() if k != "partial_plan"}
    return row, p, info


def _contact_columns(tally: dict[str, dict[str, float]]) -> dict[str, Any]:
    """Unexpected contact steps per class, and all expected ones."""
    cols: dict[str, Any] = {f"contacts.{c}": tally[c]["steps"] for c in CLASSES}
    cols["expected_contact_steps"] = sum(t["expected_steps"] for t in tally.values())
    return cols


def _exec_rows(report: dict[str, Any], per_move: bool = True) -> list[dict[str, Any]]:
    rows = []
    free = report["bus"]["mode"] == "free"
    for m in report["moves"]:
        walk = m.get("walk", {})
        tally = merge([t for t in (m.get("contacts"), walk.get("contacts")) if t])
        rows.append(
            dict(
                row=f"move {m['index']}" + (" (free bus)" if free else ""),
                bus_drift_mm=m.get("bus_drift_mm"),
                bus_rotation_deg=m.get("bus_rotation_deg"),
                momentum_ratio=m.get("momentum_ratio"),
                body_momentum_ratio=m.get("body_momentum_ratio"),
                planner="arm_aware",
                moves=1,
                success=m["success"],
                walking_steps=walk.get("steps"),
                walk_contact_steps=walk.get("unexpected_contact_steps"),
                walk_max_tracking_error_rad=walk.get("max_tracking_error_rad"),
                walk_max_path_deviation_mm=walk.get("max_path_deviation_mm"),
                max_path_deviation_mm=m.get("max_path_deviation_mm"),
                **_contact_columns(tally),
                dock_pos_error_mm=m.get("dock_pos_error_mm"),
                dock_angle_error_deg=m.get("dock_angle_error_deg"),
                arm_path_m=m.get("foot_b_path_m"),
                joint_travel_rad=m.get("joint_travel_rad"),
                sim_time_s=m.get("sim_time_s"),
                wall_time_s=m.get("wall_time_s"),
                max_tracking_error_rad=m.get("max_tracking_error_rad"),
                contact_steps=m.get("unexpected_contact_steps"),
                max_impulse=max((t["max_impulse"] for t in tally.values()), default=None),
                pos_error_mm=None if "module_pos_error_m" not in m else m["module_pos_error_m"] * 1e3,
                angle_error_deg=m.get("module_angle_error_deg"),
                reason=m.get("reason"),
            )
        )
    tot, fin = report["totals"], report["final"]
    done = [r for r in rows if r["sim_time_s"] is not None]

    def mx(key: str) -> float | None:
        vals = [r[key] for r in done if r[key] is not None]
        return max(vals) if vals else None

    if not per_move:
        rows = []
    rows.append(
        dict(
            row=f"execution total ({report['walking']} walking, {report['bus']['mode']} bus)",
            bus_drift_mm=report["bus"].get("drift_mm"),
            bus_rotation_deg=report["bus"].get("rotation_deg"),
            momentum_ratio=report["bus"].get("momentum_ratio"),
            body_momentum_ratio=report["bus"].get("body_momentum_ratio"),
            planner="arm_aware",
            moves=report["moves_done"],
            success=report["success"],
            walking_steps=tot["walking_steps"],
            arm_path_m=sum(r["arm_path_m"] or 0.0 for r in done),
            joint_travel_rad=sum(r["joint_travel_rad"] or 0.0 for r in done),
            sim_time_s=tot["sim_time_s"],
            wall_time_s=tot["wall_time_s"],
            sim_to_wall=tot["sim_to_wall"],
            max_tracking_error_rad=mx("max_tracking_error_rad"),
            contact_steps=tot["carry_contact_steps"],
            **_contact_columns(tot["contacts"]),
            walk_contact_steps=tot["walking_contact_steps"],
            walk_max_tracking_error_rad=tot["walking_max_tracking_error_rad"],
            max_path_deviation_mm=tot["max_path_deviation_mm"],
            dock_pos_error_mm=tot["dock_pos_error_mm"]["max"],
            dock_angle_error_deg=tot["dock_angle_error_deg"]["max"],
            max_impulse=mx("max_impulse"),
            pos_error_mm=fin["max_pos_error_m"] * 1e3,
            angle_error_deg=fin["max_angle_error_deg"],
            reaches_target=fin["target_reached"],
            reason=report["reason"],
        )
    )
    return rows


def _bench_task(args: argparse.Namespace, task: Task) -> tuple[list[dict[str, Any]], dict, dict, dict]:
    """The rows, execution reports, plans and planners' infos of one task."""
    from maniskill_recon.sim.execute import execute_plan  # lazy: loads SAPIEN

    rows, plans, infos = [], {}, {}
    for name in PLANNERS:
        row, p, infos[name] = _plan_row(task, name, args.time_limit, args.seed)
        rows.append(row)
        plans[name] = p
        print(
            f"{task.name} {name:9s} moves {row['moves']} (LB {row['lb']})  reaches target "
            f"{row['reaches_target']}  executable {row['executable']}  walking {row['walking_steps']}  "
            f"{row['plan_wall_s']:.1f} s"
        )
    reports: dict[str, dict[str, Any]] = {}
    buses = [b for b in args.buses.split(",") if b]
    if plans["arm_aware"] is not None and plans["arm_aware"].moves:
        for walking, bus in RUNS:
            if bus not in buses:
                continue
            key = walking if bus == "fixed" else f"{walking}-{bus}-bus"
            report = reports[key] = execute_plan(task, plans["arm_aware"], walking=walking, bus=bus)
            rows += _exec_rows(report, per_move=walking == "physical")
            t = report["totals"]
            print(
                f"{task.name} {walking} walking, {bus} bus: executed "
                f"{report['moves_done']}/{report['moves_total']} "
                f"moves: success {report['success']}  walking {t['walking_steps']}  sim "
                f"{t['sim_time_s']:.1f} s  wall {t['wall_time_s']:.1f} s  sim/wall {t['sim_to_wall']:.3f}"
                + (f"  ({report['reason']})" if report["reason"] else "")
            )
    for row in rows:
        row["task"] = task.name
    return rows, reports, plans, infos


def run_execution_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))  # SAPIEN wants one
    names = ["example-L4"] if args.quick else [n for n in args.exec_tasks.split(",") if n]
    bad = sorted({b for b in args.buses.split(",") if b} - {"fixed", "free"})
    if bad:
        raise ValueError(f"--buses takes fixed and/or free, not {','.join(bad)}")
    tasks = [bundled_task(n) for n in names]  # an unknown name fails here, before any work
    rows: list[dict[str, Any]] = []
    reports: dict[str, dict] = {}
    plans: dict[str, dict] = {}
    infos: dict[str, dict] = {}
    for task in tasks:
        task_rows, reports[task.name], plans[task.name], infos[task.name] = _bench_task(args, task)
        rows += task_rows
    if args.quick:
        return 0
    notes = (
        f"Tasks {', '.join(names)}. 'plan' rows: the lattice plan of each planner "
        f"(time limit {args.time_limit} s); "
        "executable / walking_steps: count_executable replay with the arm's base tracked (a partial "
        "arm_aware plan is counted when it stopped early; reaches_target is then false). 'move' rows: "
        "the arm_aware plan executed in SAPIEN with every carry and walking swing simulated "
        "(pd_joint_pos_vel; walk_* columns: the walk before the carry); a task's last row runs the same "
        "plan with the walks planned but not simulated. arm_path_m is foot_b's path length in the carry; "
        "the carried module is a dynamic body of its type's mass (assets/modules/module_masses.json) held "
        "by a spring latch; contact_steps / walk_contact_steps count control steps with an unexpected "
        "contact (any class) in the carry / the walk before it; contacts.<class>: unexpected contact "
        "steps of that class (carry and walk); expected_contact_steps: feet on their faces and the "
        "carried module on its retreat/dock line; dock_*: the docking error measured before the latch "
        "to the structure (total row: the maximum over the moves); max_path_deviation_mm: foot_b's "
        "largest distance from its planned path (a move fails above 10 mm, the planner's clearance); "
        "sim_to_wall = simulated / wall-clock time (one process, CPU physx). 'free bus' rows: the same "
        "plan on a free-floating structure (one rigid body of the welded modules, the root of the arm's "
        "articulation; errors in its frame): bus_drift_mm / bus_rotation_deg, how far the move moved "
        "the structure's centroid and turned it; momentum_ratio, the largest drift of the total linear "
        "momentum within one episode over the arm's peak link momentum in it (the target is 1e-4); "
        "body_momentum_ratio, the same drift over the largest momentum of any one body but the bus "
        "(in a carry, the held module)."
    )
    extra = {
        "execution": reports,
        "planner_info": infos,
        "plans": {
            t: {k: None if v is None else plan_to_dict(v) for k, v in per.items()} for t, per in plans.items()
        },
    }
    write_tables(
        args.out_dir, "execution", "Execution benchmark", provenance(argv), COLUMNS, rows, notes, extra
    )
    print(f"wrote {args.out_dir}/execution.md, .csv, .json")
    return 0

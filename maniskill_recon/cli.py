"""The ``recon`` command line.

Exit codes: 0 success; 1 a plan that is illegal or does not reach the target (``check`` prints the
first bad move); 2 bad input (one line on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from maniskill_recon.cli_parser import EXIT_BAD_INPUT, EXIT_BAD_PLAN, EXIT_OK, build_parser
from maniskill_recon.model.errors import ReconError

#: ``recon plan`` refuses larger tasks: ``best`` plans 4,096 modules in about a second, but the
#: reference re-check of every plan costs O(N) a move (about 25 s at 4,096, hours at 100,000) and the
#: search planners keep O(N) per search state
MAX_PLAN_MODULES = 16_384


def _cmd_plan(args: argparse.Namespace) -> int:
    from rich.console import Console

    from maniskill_recon.model.checker import check_plan
    from maniskill_recon.model.files import dumps, load_task, plan_to_dict, write_json_atomic
    from maniskill_recon.planners import plan
    from maniskill_recon.report import print_result

    task = load_task(args.task)
    if task.num_modules > MAX_PLAN_MODULES:
        raise ReconError(
            f"{args.task}: {task.num_modules} modules is more than recon plan takes ({MAX_PLAN_MODULES}); "
            "split the reconfiguration into parts"
        )
    result = plan(task, args.planner, time_limit=args.time_limit, seed=args.seed)
    if result.plan is None:
        why = result.info.get("reason") or "no plan found within the limits"
        print(f"recon: {why} (planner {args.planner})", file=sys.stderr)
        return EXIT_BAD_PLAN
    verdict = check_plan(task, result.plan)
    if not verdict.ok:  # never hand out an illegal plan
        raise AssertionError(f"planner {args.planner} produced an invalid plan: {verdict.message}")
    if args.table:
        print_result(task, result, Console(stderr=True))
    if args.out:
        write_json_atomic(args.out, plan_to_dict(result.plan))
        opt = "optimal" if result.optimal else f"lower bound {result.lower_bound}"
        print(f"{len(result.plan.moves)} moves ({opt}) -> {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(dumps(plan_to_dict(result.plan)))
    return EXIT_OK


def _load_task_and_plan(args: argparse.Namespace):
    """The task and plan files of ``check``/``execute``; a plan for another task is bad input."""
    from maniskill_recon.model.files import load_plan, load_task

    task = load_task(args.task)
    plan = load_plan(args.plan)
    if plan.task != task.name:
        raise ReconError(f"{args.plan}: the plan is for task {plan.task!r}, not {task.name!r}")
    return task, plan


def _cmd_check(args: argparse.Namespace) -> int:
    from maniskill_recon.model.checker import check_plan

    task, plan = _load_task_and_plan(args)
    verdict = check_plan(task, plan)
    print(verdict.message, file=sys.stdout if verdict.ok else sys.stderr)
    return EXIT_OK if verdict.ok else EXIT_BAD_PLAN


def _cmd_demo(args: argparse.Namespace) -> int:
    from rich.console import Console

    from maniskill_recon.demo import resolve, run_demo, summary_table

    task = resolve(args.task)
    console = Console(stderr=True)
    res = run_demo(
        task, args.out, video=not args.no_video, replan=args.replan, planner=args.planner,
        time_limit=args.time_limit, walking=args.walking, console=console,
    )  # fmt: skip
    Console().print(summary_table(res))
    if res.execution.get("interrupted"):
        return 130
    return EXIT_OK if res.ok else EXIT_BAD_PLAN


def _cmd_figures(args: argparse.Namespace) -> int:
    from maniskill_recon.demo import resolve
    from maniskill_recon.render.figures import FIGURES, make_figures

    only = FIGURES if args.only is None else [f.strip() for f in args.only.split(",") if f.strip()]
    unknown = sorted(set(only) - set(FIGURES))
    if unknown or not only:
        names = ", ".join(unknown) or "(none given)"
        raise ReconError(f"--only: unknown figure(s) {names}; known: {', '.join(FIGURES)}")
    task = resolve(args.task)
    for path in make_figures(
        task, args.out, only, plan_file=args.plan, progress=True, argv=sys.argv, states=args.states
    ):
        print(path)
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.suite == "depth-docking":
        from maniskill_recon.bench.depth_docking import run_depth_docking_bench

        return run_depth_docking_bench(args, sys.argv)
    if args.suite == "lowlevel":
        from maniskill_recon.bench.lowlevel import run_lowlevel_bench

        return run_lowlevel_bench(args, sys.argv)
    if args.suite == "all":  # --quick: shorter suites into leaderboard-quick, never into leaderboard
        from maniskill_recon.bench.all import QUICK_DIR, run_all

        quick_dir = QUICK_DIR if args.out_dir.rstrip("/") == "leaderboard" else args.out_dir
        return run_all(quick_dir if args.quick else args.out_dir, args.quick, args.dry_run)
    if args.suite == "planning":
        from maniskill_recon.bench.planning import run_planning_bench

        return run_planning_bench(args, sys.argv)
    if args.suite == "learning":
        from maniskill_recon.bench.learning import run_learning_bench

        return run_learning_bench(args, sys.argv)
    if args.suite == "robustness":
        from maniskill_recon.bench.robustness import run_robustness_bench

        return run_robustness_bench(args, sys.argv)
    if args.suite == "arm":
        from maniskill_recon.bench.arm_planning import run_arm_planning_bench

        return run_arm_planning_bench(args, sys.argv)
    if args.suite == "oracle":
        from maniskill_recon.bench.oracle import run_oracle_bench

        return run_oracle_bench(args, sys.argv)
    if args.suite == "kinematics":
        from maniskill_recon.kinematics.bench_ik import run_kinematics_bench

        return run_kinematics_bench(args, sys.argv)
    if args.suite == "execution":
        from maniskill_recon.bench.execution import run_execution_bench

        return run_execution_bench(args, sys.argv)
    from maniskill_recon.bench.throughput import run_throughput_bench

    return run_throughput_bench(args, sys.argv)


def _cmd_generate(args: argparse.Namespace) -> int:
    import numpy as np

    from maniskill_recon.assets import default_task
    from maniskill_recon.model.files import load_task, task_to_dict, write_json_atomic
    from maniskill_recon.model.generators import random_task, scramble

    rng = np.random.default_rng(args.seed)
    if args.kind == "random":
        if args.modules < 2:
            raise ReconError("--modules must be at least 2")
        task = random_task(args.modules, rng, name=f"random{args.modules}-s{args.seed}")
    else:
        if args.depth < 0:
            raise ReconError("--depth must be >= 0")
        base = load_task(args.base) if args.base else default_task()
        task = scramble(
            base, base.initial.types, args.depth, rng, name=f"{base.name}-d{args.depth}-s{args.seed}"
        )
    write_json_atomic(args.out, task_to_dict(task))
    print(
        f"{task.name}: {task.num_modules} modules, lower bound {task.lower_bound()} -> {args.out}",
        file=sys.stderr,
    )
    return EXIT_OK


def _cmd_execute(args: argparse.Namespace) -> int:
    task, plan = _load_task_and_plan(args)
    from maniskill_recon.sim.execute import execute_plan  # loads SAPIEN: only after the input is good

    result = execute_plan(
        task,
        plan,
        video=args.video,
        report=args.report,
        walking=args.walking,
        seed=args.seed,
        init_noise=args.init_noise,
        time_limit=args.time_limit,
        progress=True,
        bus=args.bus,
        video_seconds=args.video_seconds,
    )
    if result["interrupted"]:
        print(
            f"interrupted: {result['moves_done']} moves executed, report and video written", file=sys.stderr
        )
        return 130
    if result["failed_move"] is not None:
        print(f"move {result['failed_move']}: {result['reason']}", file=sys.stderr)
        return EXIT_BAD_PLAN
    final = result["final"]
    print(
        f"{result['moves_done']} moves executed, walking {result['walking']} "
        f"({result['totals']['walking_steps']} steps); max module error "
        f"{final['max_pos_error_m'] * 1e3:.3f} mm, {final['max_angle_error_deg']:.3f} deg"
        + (
            f"; bus drift {result['bus']['drift_mm']:.1f} mm, {result['bus']['rotation_deg']:.2f} deg"
            if result["bus"]["mode"] == "free"
            else ""
        )
    )
    return EXIT_OK if result["success"] else EXIT_BAD_PLAN


def _cmd_demos(args: argparse.Namespace) -> int:
    import json

    if args.count < 1 or args.chunk < 1 or args.workers < 1:
        got = f"{args.count}, {args.chunk}, {args.workers}"
        raise ReconError(f"--count, --chunk and --workers must be at least 1 (got {got})")
    if args.action in ("generate", "clip") and not args.out:
        raise ReconError(
            f"demos {args.action} needs --out {'DIR' if args.action == 'generate' else 'FILE.mp4'}"
        )
    if args.action == "clip":
        from maniskill_recon.render.task_clip import task_clip
        from maniskill_recon.sim.demos import parse_task_spec

        task = parse_task_spec(args.task)
        info = task_clip(args.env, args.seed, args.out, env_kwargs=None if task is None else {"task": task})
        print(
            f"{info.env_id} episode {info.seed}: {info.steps} control steps, success {info.success}; "
            f"{info.video.frames} frames ({info.video.seconds:.1f} s at {info.video.speedup:.1f}x) "
            f"-> {info.video.path}"
        )
        return EXIT_OK if info.success else EXIT_BAD_PLAN
    from maniskill_recon.sim.demos import benchmark_demos, generate_demos, parse_task_spec  # loads SAPIEN

    task = parse_task_spec(args.task)
    if args.action == "bench":
        summary = benchmark_demos(
            args.env, args.count, task=task, seed=args.seed, workers=args.workers, chunk=args.chunk
        )
    else:
        summary = generate_demos(
            args.env, args.count, args.out, task=task, seed=args.seed, chunk=args.chunk, workers=args.workers
        )
    print(json.dumps(summary, indent=2))
    return EXIT_OK


def _cmd_page(args: argparse.Namespace) -> int:
    from pathlib import Path

    from maniskill_recon.bench.results_page import find_figures, write_results_page

    path, tables = write_results_page(args.leaderboard_dir, args.out)
    rows = sum(len(t.rows) for t in tables)
    figures = len(find_figures(Path(args.leaderboard_dir)))
    print(f"{len(tables)} tables ({rows} rows), {figures} figures -> {path}", file=sys.stderr)
    return EXIT_OK


COMMANDS = {
    "plan": _cmd_plan,
    "check": _cmd_check,
    "demo": _cmd_demo,
    "figures": _cmd_figures,
    "bench": _cmd_bench,
    "generate": _cmd_generate,
    "execute": _cmd_execute,
    "page": _cmd_page,
    "demos": _cmd_demos,
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except ReconError as err:
        print(f"recon: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("recon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The ``recon`` command line.

Exit codes: 0 success; 1 a plan that is illegal or does not reach the target (``check`` prints the
first bad move); 2 bad input (one line on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from maniskill_recon.arg_types import non_negative, positive, positive_int
from maniskill_recon.model.errors import ReconError

EXIT_OK, EXIT_BAD_PLAN, EXIT_BAD_INPUT = 0, 1, 2
#: ``recon plan`` refuses larger tasks: ``best`` plans 4,096 modules in about a second, but the
#: reference re-check of every plan costs O(N) a move (about 25 s at 4,096, hours at 100,000) and the
#: search planners keep O(N) per search state
MAX_PLAN_MODULES = 16_384


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.exit(EXIT_BAD_INPUT, f"recon: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from maniskill_recon.planners import PLANNERS

    p = _Parser(
        prog="recon", description="Self-reconfiguration of modular spacecraft: plan, check, benchmark."
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sp = sub.add_parser("plan", help="plan a task (the plan JSON goes to stdout unless --out)")
    sp.add_argument("task", help="recon-task/1 file")
    sp.add_argument("--planner", default="best", choices=sorted(PLANNERS), help="planner (default: best)")
    sp.add_argument("--out", help="write the recon-plan/1 file here (atomically)")
    sp.add_argument("--time-limit", type=positive, default=None, help="wall-clock limit in seconds")
    sp.add_argument("--seed", type=int, default=0, help="seed for tie-breaking (default 0)")
    sp.add_argument("--table", action="store_true", help="print the move table to stderr")

    sc = sub.add_parser("check", help="check a plan against a task")
    sc.add_argument("task")
    sc.add_argument("plan")

    sd = sub.add_parser(
        "demo",
        help="the whole pipeline on default16: lattice plan, executable plan, physics, video, summary",
    )
    sd.add_argument("--task", default="default16", help="bundled task name or recon-task/1 file")
    sd.add_argument("--out", default="recon-demo", help="folder of everything it writes (default recon-demo)")
    sd.add_argument("--no-video", action="store_true", help="skip the video (a faster look)")
    sd.add_argument(
        "--replan", action="store_true", help="plan the arm's plan live instead of reusing the committed one"
    )
    sd.add_argument("--planner", default="best", choices=sorted(PLANNERS), help="lattice planner")
    sd.add_argument("--time-limit", type=positive, default=None, help="lattice planner's limit in seconds")
    sd.add_argument(
        "--walking", choices=["physical", "kinematic"], default="physical", help="simulate the walks or not"
    )

    sfg = sub.add_parser("figures", help="reproduce the paper's Fig. 10-12 as PNG files")
    sfg.add_argument("--out", default="leaderboard/figures", help="folder of the PNGs")
    sfg.add_argument("--only", help="comma-separated subset of fig10,fig11,fig12")
    sfg.add_argument("--task", default="default16", help="bundled task name or recon-task/1 file")
    sfg.add_argument(
        "--plan", help="recon-plan/1 file executed for Fig. 11-12 (default: the task's arm_aware plan)"
    )
    sfg.add_argument(
        "--states", help="Fig. 12 from these recorded states (the .states.npz beside a recon execute video)"
    )

    sb = sub.add_parser("bench", help="run benchmark suites and write leaderboard files")
    sb.add_argument(
        "suite",
        choices=[
            "planning",
            "throughput",
            "execution",
            "learning",
            "oracle",
            "arm",
            "robustness",
            "kinematics",
            "depth-docking",
            "lowlevel",
            "all",
        ],
        help="which benchmark ('all': every suite not yet done at this commit, then the page)",
    )
    sb.add_argument("--out-dir", default="leaderboard", help="where the leaderboard files go")
    sb.add_argument(
        "--planners",
        default="greedy,astar,beam,best",
        help="comma-separated planners (recon bench planning --scale: best,constructive unless given)",
    )
    sb.add_argument("--time-limit", type=positive, default=10.0, help="per-task limit in seconds")
    sb.add_argument("--tasks-per-suite", type=int, default=10, help="tasks in each suite")
    sb.add_argument("--quick", action="store_true", help="tiny run (for smoke tests); writes nothing")
    sb.add_argument(
        "--dry-run",
        action="store_true",
        help="recon bench all: print the commands (and what is done already), run nothing",
    )
    sb.add_argument("--seed", type=int, default=0)
    sp_ = sb.add_argument_group("planning")
    sp_.add_argument(
        "--scale", action="store_true", help="recon bench planning: the 128-4,096 module suites instead"
    )
    sp_.add_argument(
        "--sizes", default="128,256,512,1024,2048,4096", help="recon bench planning --scale: module counts"
    )
    sp_.add_argument(
        "--compare-small",
        action="store_true",
        help="recon bench planning --scale: also run best on the 16-64 module suites beside planning.json",
    )
    sx = sb.add_argument_group("execution")
    sx.add_argument(
        "--exec-tasks", default="default16", help="bundled tasks to plan and execute (comma-separated)"
    )
    sx.add_argument(
        "--suites",
        default="bundled,scramble16,unseen16,reshape16,small",
        help="recon bench arm: suites to run (comma-separated)",
    )
    sx.add_argument(
        "--bundled-walking",
        choices=["physical", "kinematic"],
        default="physical",
        help="recon bench arm: simulate the walks of the bundled suite's plans too (default) or not",
    )
    sx.add_argument(
        "--exec-time-limit",
        type=positive,
        default=600.0,
        help="recon bench arm: wall seconds for executing one plan (the run stops there; default 600)",
    )
    sx.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="recon bench arm: tasks planned and executed at once, each in its own process (default 1)",
    )
    sx.add_argument(
        "--buses",
        default="fixed,free",
        help="recon bench execution: structures to execute on, world-fixed and/or free-floating "
        "(the free one with simulated walks only)",
    )
    sx.add_argument(
        "--init-noise",
        type=non_negative,
        default=0.01,
        help="recon bench robustness: joint noise (rad) at every episode's start (seeds: --seeds)",
    )
    from maniskill_recon.bench.depth_docking import add_arguments as add_depth_docking_arguments

    add_depth_docking_arguments(sb)
    from maniskill_recon.bench.lowlevel import add_arguments as add_lowlevel_arguments

    add_lowlevel_arguments(sb)
    sl = sb.add_argument_group("learning")
    sl.add_argument(
        "--methods",
        default="bc,gail,bc+gail,a3c,ppo,sac,bc+a3c,bc+ppo,bc+sac,bc+gail+a3c",
        help="learning methods (stages joined by '+'; bc+gail+a3c is the paper's pipeline)",
    )
    sl.add_argument(
        "--targets",
        default="default16,random",
        help="training targets: default16 and/or random (goal-conditioned)",
    )
    sl.add_argument("--seeds", default="1,2,3", help="training seeds (comma-separated)")
    sl.add_argument(
        "--total-steps", type=int, default=0, help="env steps of every full RL/GAIL run (0: the budget's)"
    )
    sl.add_argument(
        "--sweep-steps",
        type=int,
        default=0,
        help="env steps of every learning-rate sweep run (0: the budget's)",
    )
    sl.add_argument(
        "--a3c-gail-reward",
        action="store_true",
        help="the paper's pipeline's A3C stage adds its GAIL discriminator's reward to the env reward",
    )
    sl.add_argument("--runs-dir", default="runs/learning", help="training runs (reused and resumed)")
    sl.add_argument("--beam-time", type=positive, default=2.0, help="policy-guided beam: s per task")
    sl.add_argument(
        "--ray-address",
        help="run the training jobs (learning) or the planning runs (planning) as Ray tasks "
        "('local' starts Ray here)",
    )

    sg = sub.add_parser("generate", help="write a random task (reshape or scramble)")
    sg.add_argument("kind", choices=["random", "scramble"])
    sg.add_argument("--modules", type=int, default=16, help="module count (random)")
    sg.add_argument(
        "--base", help="task whose target is scrambled (scramble; default: the bundled default16)"
    )
    sg.add_argument("--depth", type=int, default=8, help="scramble depth")
    sg.add_argument("--seed", type=int, default=0)
    sg.add_argument("--out", required=True)

    se = sub.add_parser("execute", help="play a plan in SAPIEN (walk, grasp, carry, dock each move)")
    se.add_argument("task", help="recon-task/1 file")
    se.add_argument("plan", help="recon-plan/1 file")
    se.add_argument("--video", help="write an mp4 of what is simulated (carries and walks) here")
    se.add_argument("--report", help="write the execution report JSON here (atomically)")
    se.add_argument(
        "--video-seconds",
        type=positive,
        default=110.0,
        help="longest playback of the video (it speeds up to fit, at least 4x real time; default 110)",
    )
    se.add_argument("--seed", type=int, default=0, help="seed of the start perturbations (default 0)")
    se.add_argument(
        "--init-noise",
        type=non_negative,
        default=0.0,
        help="std (rad) of Gaussian noise on the joints at the start of every episode (default 0)",
    )
    se.add_argument(
        "--walking",
        choices=["physical", "kinematic"],
        default="physical",
        help="simulate the walks too (default) or only plan them; the carries are always simulated",
    )
    se.add_argument(
        "--time-limit",
        type=non_negative,
        default=None,
        help="wall seconds after which no further move is started (the report is written up to there)",
    )
    se.add_argument(
        "--bus",
        choices=["fixed", "free"],
        default="fixed",
        help="the structure world-fixed (default) or one free-floating rigid body that the arm's "
        "motion pushes and turns (needs --walking physical)",
    )
    sdm = sub.add_parser(
        "demos", help="demonstrations of the ManiSkill tasks (ManiSkill .h5 + .json trajectories)"
    )
    sdm.add_argument(
        "action",
        choices=["generate", "bench", "clip"],
        help="write a dataset, time the generator, or film one episode (--out FILE.mp4)",
    )
    sdm.add_argument(
        "--env", default="SpacecraftHandling-v1", choices=["SpacecraftHandling-v1", "SpacecraftWalkStep-v1"]
    )
    sdm.add_argument("--count", type=int, default=100, help="episodes (seeds SEED .. SEED+COUNT-1)")
    sdm.add_argument("--out", help="dataset folder (generate; resumes where it stopped), or the clip's mp4")
    sdm.add_argument(
        "--task", help="task spec: a name, file, folder, or JSON ({'scramble': ...}, {'random': n})"
    )
    sdm.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    sdm.add_argument("--chunk", type=int, default=50, help="episodes per resumable chunk (default 50)")
    sdm.add_argument("--workers", type=int, default=1, help="processes recording chunks at once (default 1)")
    spg = sub.add_parser(
        "page", help="write the results page (every leaderboard table, figure and video) as one HTML file"
    )
    spg.add_argument("--leaderboard-dir", default="leaderboard", help="where the leaderboard JSON files are")
    spg.add_argument("--out", help="the page (default: LEADERBOARD_DIR/index.html; written atomically)")
    return p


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

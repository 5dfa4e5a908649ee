"""The ``recon`` command line's arguments: every subcommand, its options and their checks.

A bad option is one line on stderr and exit code 2, like every other bad input (:class:`_Parser`).
"""

from __future__ import annotations

import argparse

from maniskill_recon.arg_types import non_negative, positive, positive_int

EXIT_OK, EXIT_BAD_PLAN, EXIT_BAD_INPUT = 0, 1, 2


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

"""The methods of the learning benchmark, their learning-rate grids and budgets, and the exact commands.

A method is a chain of training stages, each a script of ``baselines/`` started from the previous
stage's policy: ``bc`` (``il.py``, behaviour cloning of reversed random walks), ``gail``
(``gail.py``: discriminator updates on the current policy's trajectories alternating with policy steps
on the discriminator's reward), ``a3c``, ``ppo``, ``sac`` (env reward). ``bc+gail+a3c`` is the paper's
pipeline (Alg. 1). Every stage after ``bc`` has a learning-rate grid of three points -- Table I's
rates, 10x and 100x them (critic / actor = 2 as in Table I) -- swept with one seed on the sweep budget;
the point with the best greedy success on ``validation16`` (then the lower moves/LB, then the lower
grid index) is used for the full runs. ``bc`` is supervised (no Table I rate; its 3e-3 is fixed).

Training distributions (``--targets``): ``default16`` (the paper's set-up: scrambles of the default
spacecraft's target, depths 1..16) and ``random`` (goal-conditioned: random targets of 8..24 modules
with fresh type names, a depth curriculum over the first half of the budget). On random targets SAC
keeps one replay buffer per module count and samples each update from one of them.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

BASELINES = Path(__file__).resolve().parents[2] / "baselines"
METHODS = ("bc", "gail", "bc+gail", "a3c", "ppo", "sac", "bc+a3c", "bc+ppo", "bc+sac", "bc+gail+a3c")
PAPER = "bc+gail+a3c"
TARGETS = ("default16", "random")
TABLE_I = (1e-5, 2e-5)  # actor and critic learning rates
GRID = (1, 10, 100)  # multiples of Table I's rates; index 0 is Table I
RL_STAGES = ("gail", "a3c", "ppo", "sac")


@dataclass(frozen=True)
class Budget:
    """Env steps per RL/GAIL stage of a full run and of a sweep run; BC's optimiser steps; evaluations."""

    full_steps: int
    sweep_steps: int
    bc_args: tuple[str, ...]
    eval_episodes: int
    per_depth: int
    reshapes: int
    a3c_workers: int = 2
    """A3C worker processes (0: one worker in the main process, no start-up of two more interpreters)"""


# Budget of the full bench (estimated, not run: CPU seconds per env step measured here at 16 modules,
# one process: GAIL ~1/680, A3C ~1/700 per worker, PPO ~1/450, SAC at its new settings ~1/1400):
# 48 sweep runs x 30k + 54 full runs x 150k = 9.5M env steps ~ 4.4 h, BC ~0.3 h, greedy held-out
# evaluation ~0.3 h, beam (6 runs x ~300 tasks x 2 s) ~1 h: about 6 h. 500k env steps per full run
# would be ~15 h, hence 150k. ``--total-steps`` / ``--sweep-steps`` override the budget.
BUDGETS = {
    "full": Budget(150_000, 30_000, ("--num-walks", "3000", "--bc-steps", "2000"), 64, 8, 32),
    "quick": Budget(
        200,
        100,
        ("--num-walks", "32", "--bc-steps", "20", "--gail-rounds", "1", "--walk-max", "4"),
        8,
        1,
        2,
        0,
    ),
}
TRAIN = {
    "default16": ["--task", "default16", "--scramble-min", "1", "--scramble-max", "16"],
    "random": ["--targets", "random", "--scramble-min", "1", "--scramble-max", "16", "--curriculum", "0.5"],
}
# per-script settings beside each script's defaults (rates come from the grid)
STAGE_ARGS = {
    "bc": ["--walk-max", "16"],
    "gail": [],
    "a3c": [],  # --num-workers from the budget
    "ppo": [],
    # SAC: 128 envs, one update per 512 transitions (see baselines/sac.py: an update costs ~0.2 s here)
    "sac": ["--num-envs", "128", "--utd", "0.001953125"],
}


def stages(method: str) -> list[str]:
    """``"bc+gail+a3c"`` -> ["bc", "gail", "a3c"], checked against :data:`METHODS`."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    return method.split("+")


def parent(method: str) -> str | None:
    """The method whose policy this one starts from (``bc+gail`` for ``bc+gail+a3c``; None: scratch)."""
    parts = method.split("+")
    return "+".join(parts[:-1]) or None


def rates(stage: str, index: int) -> dict[str, float]:
    """The learning rates of grid point ``index`` for a stage (PPO has one rate: the actor's)."""
    actor, critic = (r * GRID[index] for r in TABLE_I)
    return {"learning_rate": actor} if stage == "ppo" else {"actor_lr": actor, "critic_lr": critic}


def rate_args(stage: str, index: int) -> list[str]:
    return [a for k, v in rates(stage, index).items() for a in (f"--{k.replace('_', '-')}", f"{v:g}")]


def run_name(method: str, targets: str, seed: int, tag: str = "") -> str:
    """Run folder name; ``tag``: ``lr0``..``lr2`` for sweep runs (``lr0`` = Table I), ``tableI`` for the
    full-budget runs of the paper's pipeline at Table I's rates."""
    return f"{method.replace('+', '_')}-{targets}-s{seed}" + (f"-{tag}" if tag else "")


def train_command(
    method: str,
    targets: str,
    seed: int,
    run_dir: Path,
    steps: int,
    rate_index: int,
    init: Path | None,
    budget: Budget,
) -> list[str]:
    """The exact command of one run: the last stage of ``method`` at grid point ``rate_index``, from
    ``init`` (the parent method's policy)."""
    stage = stages(method)[-1]
    script = "il" if stage == "bc" else stage
    cmd = [sys.executable, str(BASELINES / f"{script}.py"), "--run-dir", str(run_dir), "--seed", str(seed)]
    cmd += ["--torch-threads", "1", *TRAIN[targets], *STAGE_ARGS[stage]]
    if stage == "a3c":
        cmd += ["--num-workers", str(budget.a3c_workers)]
    cmd += ["--eval-episodes", str(budget.eval_episodes)]
    if stage == "bc":
        return cmd + list(budget.bc_args)
    cmd += ["--no-progress", "--total-steps", str(steps), "--eval-interval", str(max(1, steps // 10))]
    cmd += rate_args(stage, rate_index)
    if init is not None:
        cmd += ["--init", str(init)]
    return cmd

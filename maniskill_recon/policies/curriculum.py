"""The training distribution of a run: one target (the paper's set-up) or random targets (goal-conditioned).

``--targets task`` trains on scrambles of ``--task``'s target (depths ``scramble_min..scramble_max``).
``--targets random`` trains on random targets of every size in ``--sizes`` (one batched env per size,
visited in turn: a batched env holds one module count), with fresh type names and realisations
(:class:`~maniskill_recon.envs.task_sources.RandomTargetSource`), new targets every
``refresh_interval`` updates of a size, and never a target of the benchmark's held-out suites.

Both have a curriculum on the scramble depth: the deepest scramble grows linearly from
``scramble_min`` to ``scramble_max`` over the first ``curriculum`` fraction of the budget (0: none).
Expert data (reversed random walks, the paper's ``f``) follows the same targets and depths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from maniskill_recon.envs.batched import BatchedSpacecraftReconfigEnv
from maniskill_recon.envs.task_sources import RandomTargetSource, ScrambleSource, TaskList, TaskSource
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.generators import reversed_random_walk
from maniskill_recon.model.task import Task
from maniskill_recon.policies.expert import ExpertDataset, ObsBatch
from maniskill_recon.policies.rollout import make_env, make_source
from maniskill_recon.policies.run_args import RunArgs


def parse_sizes(sizes: str) -> list[int]:
    """``"8,16,24"`` -> [8, 16, 24]; a one-line error on anything else."""
    try:
        out = sorted({int(s) for s in sizes.split(",") if s.strip()})
    except ValueError:
        raise ReconError(f"--sizes must be comma-separated module counts (got {sizes!r})") from None
    if not out or out[0] < 2:
        raise ReconError(f"--sizes needs module counts >= 2 (got {sizes!r})")
    return out


def depth_at(args: RunArgs, progress: float) -> int:
    """The deepest scramble at ``progress`` (0..1) of the budget, under the depth curriculum."""
    lo, hi = args.scramble_min, args.scramble_max
    if args.curriculum <= 0 or progress >= args.curriculum:
        return hi
    return int(round(lo + (hi - lo) * progress / args.curriculum))


def heldout_exclusions() -> frozenset[str]:
    """Target hashes of every held-out and validation suite of ``recon bench learning``."""
    from maniskill_recon.bench.learning_suites import suite_target_hashes

    return suite_target_hashes()


@dataclass
class Stream:
    """One module count's batched env, its expert data (for GAIL/BC) and the observation to go on from."""

    env: BatchedSpacecraftReconfigEnv
    obs: ObsBatch
    depth: int
    expert: ExpertDataset | None = None
    updates: int = 0


@dataclass
class TrainingDistribution:
    """Builds and refreshes the run's :class:`Stream` objects (see the module docstring)."""

    args: RunArgs
    num_envs: int
    seed: int
    max_steps: int | None = None
    expert_walks: int = 0
    """reversed walks of expert data per stream and refresh (0: no expert data)"""
    streams: list[Stream] = field(default_factory=list)

    def __post_init__(self) -> None:
        a = self.args
        self.rng = np.random.default_rng([self.seed, 77])
        self.exclude: frozenset[str] = frozenset()
        if a.targets == "task":
            self.sizes = [make_source(a.task, a.scramble_min, a.scramble_max).num_modules]
        elif a.targets == "random":
            self.sizes = parse_sizes(a.sizes)
            self.exclude = heldout_exclusions() if a.exclude_heldout else frozenset()
        else:
            raise ReconError(f"--targets must be 'task' or 'random' (got {a.targets!r})")
        first = a.scramble_max if a.curriculum <= 0 else a.scramble_min
        self.streams = [self._build(n, first, k) for k, n in enumerate(self.sizes)]
        self.turn = 0

    def _tasks(self, n: int, depth: int) -> tuple[TaskSource, list[Task]]:
        """The env's source and the tasks whose targets the expert data reaches."""
        a = self.args
        if a.targets == "task":
            src = make_source(a.task, a.scramble_min, depth)
            base = src.base if isinstance(src, ScrambleSource) else src.tasks[0]  # type: ignore[attr-defined]
            return src, [base]
        tasks = RandomTargetSource(
            n,
            min(a.scramble_min, depth),
            depth,
            reshape_p=a.reshape_p,
            bank_size=a.bank_size,
            seed=int(self.rng.integers(1 << 31)),
            exclude=self.exclude,
        ).bank()
        return TaskList(tasks), tasks

    def _expert(self, tasks: list[Task], depth: int) -> ExpertDataset | None:
        if self.expert_walks <= 0:
            return None
        a, rng = self.args, self.rng
        hi = max(1, min(a.walk_max, depth))
        walks = []
        for w in range(self.expert_walks):
            t = tasks[w % len(tasks)]
            length = int(rng.integers(min(max(1, a.walk_min), hi), hi + 1))
            walks.append(reversed_random_walk(t.target, t.initial.types, length, rng, name="expert"))
        return ExpertDataset.from_trajectories(walks)

    def _build(self, n: int, depth: int, k: int) -> Stream:
        source, tasks = self._tasks(n, depth)
        env_seed = self.seed + 7919 * (k + 1) + int(self.rng.integers(1 << 20))
        env = make_env(source, self.num_envs, env_seed, self.max_steps)
        obs, _ = env.reset(seed=env_seed)
        return Stream(env, obs, depth, self._expert(tasks, depth))

    def next(self, progress: float) -> Stream:
        """The stream whose turn it is, refreshed (new targets, current depth) when it is due."""
        a = self.args
        k = self.turn % len(self.streams)
        self.turn += 1
        s = self.streams[k]
        depth = depth_at(a, progress)
        due = a.targets == "random" and s.updates > 0 and s.updates % a.refresh_interval == 0
        if due or (a.targets == "random" and depth != s.depth):
            updates = s.updates
            self.streams[k] = s = self._build(self.sizes[k], depth, k)
            s.updates = updates
        elif depth != s.depth:  # a scrambling env follows the new depth from its next resets on
            s.env.source.max_depth = s.depth = depth  # type: ignore[attr-defined]
            if self.expert_walks:
                s.expert = self._expert(self._tasks(self.sizes[k], depth)[1], depth)
        s.updates += 1
        return s


def evaluation_source(args: RunArgs, seed: int = 4242) -> TaskSource:
    """What the training curve is evaluated on: the training target's scrambles, or (random targets) a
    fixed list of 16-module random-target tasks at the full depth range, drawn from its own seed."""
    if args.targets == "task":
        return make_source(args.task, args.scramble_min, args.scramble_max)
    n = 16 if 16 in parse_sizes(args.sizes) else parse_sizes(args.sizes)[-1]
    src = RandomTargetSource(
        n,
        args.scramble_min,
        args.scramble_max,
        bank_size=args.eval_episodes,
        seed=seed,
        exclude=heldout_exclusions(),
    )
    return TaskList(src.bank())

"""The learning benchmark's evaluation suites: held-out (the table) and validation (the sweep).

Each suite is a fixed list of tasks drawn from its own seed, played once per policy:

- ``scramble16-dD`` (D = 2..16): scrambles of the default spacecraft's target (the training target of
  the paper's set-up; for policies trained on random targets it is one more unseen target);
- ``unseen16-dD``: scrambles of random 16-module targets with type names no training run draws;
- ``reshape16``: random 16-module reshapes (random start and random target);
- ``station16``: the second bundled structure (its own start and scrambles of its target);
- ``random32``: scrambles of random 32-module targets (beyond the largest training size, 24), and
  ``random8``, ``random24`` likewise (depths 4, 8, 16: the module-count axis of the figures).

``validation16`` (random 16-module targets, depths 2..16, another seed) is what the learning-rate sweep
chooses on; it shares no target with the held-out suites (:func:`suite_target_hashes` checks it and
goal-conditioned training excludes all of them).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from maniskill_recon.assets import default_task, generalisation_task
from maniskill_recon.envs.task_sources import random_type_names, target_hash
from maniskill_recon.model.generators import random_configuration, random_task, scramble, target_of
from maniskill_recon.model.task import Target, Task

DEPTHS = (2, 4, 6, 8, 10, 12, 14, 16)
DEPTHS32 = (4, 8, 16)
SIZES = (8, 24, 32)
SEED = 2026
VALIDATION_SEED = 3031


def _scrambles(
    target: Target, types: list[str], depth: int, count: int, rng: np.random.Generator, name: str
) -> list[Task]:
    out: list[Task] = []
    while len(out) < count:
        t = scramble(target, types, depth, rng, name=f"{name}-d{depth}-{len(out)}")
        if t.lower_bound() > 0:  # a walk can come back to the target: such a start tests nothing
            out.append(t)
    return out


def _random_target(n: int, rng: np.random.Generator) -> tuple[Target, list[str]]:
    """A random target with fresh type names (an anchor and four others) and 30% free orientations."""
    names = random_type_names(5, rng)
    types = [names[0]] + [names[1 + int(k)] for k in rng.integers(4, size=n - 1)]
    free = [False] + [bool(x) for x in rng.random(n - 1) < 0.3]
    return target_of(random_configuration(n, rng, types), free), types


def _unseen_scrambles(n: int, depths: tuple[int, ...], per_depth: int, seed: list[int], name: str) -> dict:
    suites = {}
    for d in depths:
        rng = np.random.default_rng([*seed, d])
        tasks = []
        for k in range(per_depth):  # every task has its own target
            target, types = _random_target(n, rng)
            tasks += _scrambles(target, types, d, 1, rng, f"{name}-{k}")
        suites[f"{name}-d{d}"] = tasks
    return suites


def heldout_suites(per_depth: int = 8, unseen: int = 32, seed: int = SEED) -> dict[str, list[Task]]:
    """The held-out tasks, by suite name (see the module docstring); ``per_depth`` tasks per depth."""
    base, station = default_task(), generalisation_task()
    suites: dict[str, list[Task]] = {}
    for d in DEPTHS:
        rng = np.random.default_rng([seed, 1, d])
        suites[f"scramble16-d{d}"] = _scrambles(
            base.target, list(base.initial.types), d, per_depth, rng, "scramble16"
        )
    suites.update(_unseen_scrambles(16, DEPTHS, per_depth, [seed, 4], "unseen16"))
    rng = np.random.default_rng([seed, 3])
    reshapes = []
    for k in range(unseen):
        names = random_type_names(5, rng)
        types = [names[0]] + [names[1 + int(i)] for i in rng.integers(4, size=15)]
        reshapes.append(random_task(16, rng, types, null_orientation_p=0.3, name=f"reshape16-{k}"))
    suites["reshape16"] = reshapes
    st = [station]
    for d in DEPTHS:
        rng = np.random.default_rng([seed, 2, d])
        st += _scrambles(
            station.target, list(station.initial.types), d, max(1, per_depth // 2), rng, "station16"
        )
    suites["station16"] = st
    for n in SIZES:  # the module-count axis of the generalisation plot (16: ``unseen16``)
        suites.update(_unseen_scrambles(n, DEPTHS32, per_depth, [seed, 5, n], f"random{n}"))
    return suites


def validation_suite(per_depth: int = 4, seed: int = VALIDATION_SEED) -> list[Task]:
    """``validation16``: random 16-module targets at depths 2..16 (the learning-rate sweep's criterion)."""
    suites = _unseen_scrambles(16, DEPTHS, per_depth, [seed, 6], "validation16")
    return [t for d in DEPTHS for t in suites[f"validation16-d{d}"]]


@lru_cache(maxsize=1)
def suite_target_hashes() -> frozenset[str]:
    """Target hashes of every suite the benchmark evaluates on, at its full and its ``--quick`` sizes."""
    tasks = [t for per in (8, 2) for ts in heldout_suites(per, 32 if per == 8 else 4).values() for t in ts]
    tasks += validation_suite() + validation_suite(1)
    return frozenset(target_hash(t.target) for t in tasks)

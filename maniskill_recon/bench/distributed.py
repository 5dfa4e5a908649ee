"""Run benchmark jobs here or as Ray tasks on a cluster (``--ray-address``), with the same results.

Each job is a call of a module-level function on picklable arguments; its result is computed where the
job runs (wall times included). ``workers`` > 1 runs the jobs in that many local processes (spawned, so
no simulator or torch state is inherited; one job per process at a time, each single-threaded). Results
come back in submission order either way, so a suite run on a cluster writes the same records as a
local run of the same seeds (up to the measured times).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from maniskill_recon.model.errors import ReconError

R = TypeVar("R")


def run_jobs(
    fn: Callable[..., R],
    jobs: Sequence[tuple[Any, ...]],
    ray_address: str | None = None,
    workers: int = 1,
) -> Iterator[R]:
    """Yield ``fn(*job)`` for every job, in order: here (in ``workers`` processes when above one), or as
    Ray tasks (``"local"`` starts Ray here)."""
    if not ray_address and workers > 1:
        yield from _in_processes(fn, jobs, workers)
        return
    if not ray_address:
        for job in jobs:
            yield fn(*job)
        return
    try:
        import ray
    except ImportError as e:
        raise ReconError("--ray-address needs Ray: pip install 'maniskill-recon[distributed]'") from e
    ray.init(address=None if ray_address == "local" else ray_address, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=1)(fn)  # the planners are single-threaded
    refs = [remote.remote(*job) for job in jobs]  # all submitted at once: the cluster runs them in parallel
    for ref in refs:
        yield ray.get(ref)


def _in_processes(fn: Callable[..., R], jobs: Sequence[tuple[Any, ...]], workers: int) -> Iterator[R]:
    """``fn(*job)`` for every job in ``workers`` spawned processes, yielded in submission order."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_one_thread) as pool:
        futures = [pool.submit(fn, *job) for job in jobs]
        for f in futures:
            yield f.result()


def _one_thread() -> None:
    """A worker's torch uses one thread (the workers share the cores)."""
    import torch

    torch.set_num_threads(1)

"""``recon bench throughput``: masked env-steps/s of the batched env vs gymnasium's SyncVectorEnv.

Both sides run the default 16-module task in the same process, one after the other, with the same
policy: a uniformly random legal action, chosen from the mask the env returned on the previous step.
Only the env's ``step`` calls are timed (the action choice is the policy's cost, not the env's). The
batched env is measured with the flat mask in the observation (N*N*144 values, as the single env gives)
and with the compact ``move_mask`` (N*N*6; orientations are always free), and the ratio to
SyncVectorEnv at the same N is printed side by side.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch

from maniskill_recon.assets import default_task
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.envs import BatchedSpacecraftReconfigEnv, SpacecraftReconfigEnv
from maniskill_recon.model.orientation import NUM_ORIENTATIONS

BATCH_SIZES = (1, 64, 1024, 4096)


def _time_batched(n_envs: int, full_mask: bool, seconds: float, seed: int) -> float:
    env = BatchedSpacecraftReconfigEnv(num_envs=n_envs, tasks=default_task(), full_mask=full_mask, seed=seed)
    env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    steps, spent = 0, 0.0
    while spent < seconds or steps < 3:
        legal = env.move_masks().flatten(1)
        choice = (torch.rand(legal.shape, generator=g) * legal).argmax(1)
        actions = choice * NUM_ORIENTATIONS + torch.randint(NUM_ORIENTATIONS, (n_envs,), generator=g)
        t0 = time.perf_counter()
        env.step(actions)
        spent += time.perf_counter() - t0
        steps += 1
    return steps * n_envs / spent


def _time_sync(n_envs: int, seconds: float, seed: int) -> float:
    task = default_task()
    env = gym.vector.SyncVectorEnv([lambda: SpacecraftReconfigEnv(tasks=task) for _ in range(n_envs)])
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    steps, spent = 0, 0.0
    while spent < seconds or steps < 3:
        mask = obs["action_mask"]
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in mask])
        t0 = time.perf_counter()
        obs, *_ = env.step(actions)
        spent += time.perf_counter() - t0
        steps += 1
    env.close()
    return steps * n_envs / spent


def run_throughput_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    seconds = 0.2 if args.quick else 3.0
    sizes = (1, 64) if args.quick else BATCH_SIZES
    cores = os.cpu_count() or 1
    thread_counts = sorted({1, cores})
    default_threads = torch.get_num_threads()
    rows = []
    try:
        for n in sizes:
            for threads in thread_counts:
                torch.set_num_threads(threads)
                sync = _time_sync(n, seconds, args.seed)
                full = _time_batched(n, True, seconds, args.seed)
                compact = _time_batched(n, False, seconds, args.seed)
                rows.append(
                    {
                        "num_envs": n,
                        "torch_threads": threads,
                        "sync_vector_env": sync,
                        "batched_full_mask": full,
                        "batched_move_mask": compact,
                        "ratio_full": full / sync,
                        "ratio_move_mask": compact / sync,
                    }
                )
                print(
                    f"N={n:5d} threads={threads}  SyncVectorEnv {sync:9.0f}/s  batched(full) {full:9.0f}/s"
                    f" ({full / sync:6.1f}x)  batched(move_mask) {compact:9.0f}/s ({compact / sync:6.1f}x)",
                    flush=True,
                )
    finally:
        torch.set_num_threads(default_threads)
    if args.quick:
        return 0
    prov = provenance(argv)
    notes = (
        "Masked env-steps/s (env steps times envs per second of step() time) on the default 16-module task; "
        "random legal actions; all columns of a row measured in the same process, one after the other. "
        "ratio = batched / SyncVectorEnv at the same N and thread count. Targets: >= 100x at N = 1024 and "
        ">= 1e5 steps/s. torch's OpenMP threads spin-wait: when another process loads the cores, the "
        "2-thread rows collapse while 1 thread stays steady, so both are reported."
    )
    write_tables(
        args.out_dir,
        "throughput",
        "Planning-env throughput",
        prov,
        [
            "num_envs",
            "torch_threads",
            "sync_vector_env",
            "batched_full_mask",
            "batched_move_mask",
            "ratio_full",
            "ratio_move_mask",
        ],
        rows,
        notes,
    )
    print(f"wrote {args.out_dir}/throughput.md, .csv, .json")
    return 0

"""Demonstrations: the scripted solutions of randomised episodes as ManiSkill trajectories.

:func:`generate_demos` plays ``env.unwrapped.scripted_actions()`` on episodes with seeds
``seed, seed + 1, ...`` through ManiSkill's ``RecordEpisode`` (``.h5`` + ``.json`` in ManiSkill's
format; actions in ``pd_joint_pos``, which ManiSkill's ``replay_trajectory`` converts to
``pd_joint_delta_pos``). Episodes are written in chunks of ``chunk`` seeds, each recorded into a
temporary folder and renamed into place when complete, so an interrupted run resumes at the first
missing chunk and a finished dataset is the same whatever the interruptions; at the end the
chunks are merged into ``<out>/trajectory.h5`` + ``.json`` (rewritten from the chunks each time;
the modes are in the ``.json``). Only successful episodes are kept (ManiSkill's datasets hold
successes); the summary says how many were not.

The merged file's name is ManiSkill's own for source demonstrations because its
``replay_trajectory`` writes into the input's folder, naming its output after the input
(:func:`replay_output_path`): an input named ``trajectory.<obs>.<control>.<backend>.h5`` and
replayed in the same modes (no control-mode conversion) is its own output. With one process the
replay then fails (HDF5 cannot truncate the open input); with ``-n 2`` or more it overwrites the
input (``.h5`` and ``.json``) with the merge of its workers' files. ``trajectory.h5`` has one
dot-separated part, every replay output at least four: they cannot be equal.

Cost per episode: the reset's oracle sampling (:class:`~maniskill_recon.sim.randomization.HandlingSampler`)
and ManiSkill's per-step work. The recording adds little: the state after every step is read from
the bodies as one float32 row (``flat_state_dict``, :func:`~maniskill_recon.sim.fast_reads.sim_state_row`)
and :func:`~maniskill_recon.sim.demo_recorder.buffered_recorder` joins the step arrays once per
episode; both give ManiSkill's own files. With one env on the CPU the tasks' per-step bookkeeping
takes shortcuts (``SINGLE_ENV_SHORTCUTS``: the latch, dock and fail masks as Python floats, pure
reads skipped where they decide nothing, no contact test without contacts) that give the same
files bit for bit (``tests/test_handling_fast.py``, ``tests/test_demo_identity.py``).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.sim.demo_recorder import buffered_recorder
from maniskill_recon.sim.scene_gc import frozen_between_scenes

CONTROL_MODE = "pd_joint_pos"
DEMO_ENVS = ("SpacecraftHandling-v1", "SpacecraftWalkStep-v1")
#: The merged dataset of a demo folder (see the module docstring for why this name).
MERGED_TRAJECTORY = "trajectory.h5"


def replay_output_path(
    traj: str | os.PathLike[str],
    obs_mode: str,
    control_mode: str,
    sim_backend: str = "physx_cpu",
    proc: int | None = None,
) -> Path:
    """Where ManiSkill's ``replay_trajectory --save-traj`` (3.0.1, ``_main``) writes its replay of
    ``traj`` in the given modes: the input's folder, the input's name up to its first dot, then
    ``.<obs_mode>.<control_mode>.<sim_backend>``; with ``-n`` workers each writes ``.<proc>`` more,
    and their merge goes to the name without it."""
    path = Path(traj)
    name = os.path.splitext(path.name)[0].split(".")[0]
    parts = [name, obs_mode, control_mode, sim_backend] + ([] if proc is None else [str(proc)])
    return path.with_name(".".join(parts) + ".h5")


def _chunk_name(first_seed: int, count: int) -> str:
    return f"chunk-{first_seed:08d}-{count:04d}"


def make_demo_env(env_id: str, task: Any = None, obs_mode: str = "state") -> Any:
    """The env a demonstration is recorded in (CPU, JSON-serialisable kwargs only)."""
    import gymnasium as gym

    import maniskill_recon  # noqa: F401  (registers the ids)

    if env_id not in DEMO_ENVS:
        raise ReconError(f"demonstrations exist for {', '.join(DEMO_ENVS)}, not {env_id!r}")
    kwargs: dict[str, Any] = dict(obs_mode=obs_mode, control_mode=CONTROL_MODE, render_backend="cpu")
    if task is not None:
        kwargs["task"] = task
    return gym.make(env_id, sim_backend="physx_cpu", **kwargs)


def play_scripted(env: Any, seed: int) -> tuple[bool, int, str]:
    """Reset to episode ``seed`` and play its scripted solution until it ends: ``(success, steps,
    outcome)``, the outcome ``"success"``, ``"fail"`` (a fail condition ended it), ``"truncated"``
    or ``"not done"`` (the script ended first)."""
    env.reset(seed=seed)
    info: dict[str, Any] = {}
    steps, outcome = 0, "not done"
    # the rows as tensors: the env takes them as they are (ManiSkill copies a numpy action into a
    # new tensor), and a recorder stores the same values and dtype either way
    actions = torch.from_numpy(np.ascontiguousarray(env.unwrapped.scripted_actions()))
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        steps += 1
        term, trunc = bool(terminated), bool(truncated)  # one env: one-element tensors
        if term or trunc:
            outcome = "truncated" if trunc and not term else "fail"
            break
    ok = bool(info.get("success", [False])[0])
    return ok, steps, "success" if ok else outcome


def _record_chunk(
    env_id: str, task: Any, obs_mode: str, seeds: range, final: Path, bar: Any = None
) -> dict[str, Any]:
    """Record the episodes of ``seeds`` into ``final`` (``.h5`` + ``.json``), atomically."""
    tmp = Path(tempfile.mkdtemp(prefix=".chunk-", dir=final.parent))
    try:
        # every episode reconfigures: its collection need not walk the oracle's memo again
        with frozen_between_scenes():
            env = buffered_recorder(
                make_demo_env(env_id, task, obs_mode),
                output_dir=str(tmp),
                trajectory_name="chunk",
                save_on_reset=False,
                record_reward=True,
            )
            stats: dict[str, Any] = dict(episodes=0, failed=0, steps=0, failures=[])
            try:
                for seed in seeds:
                    ok, steps, outcome = play_scripted(env, seed)
                    env.flush_trajectory(save=ok)
                    stats["episodes"] += 1
                    stats["failed"] += int(not ok)
                    stats["steps"] += steps
                    if not ok:
                        stats["failures"].append([seed, outcome])
                    if bar is not None:
                        bar.update(1)
            finally:
                env.close()
        os.replace(tmp / "chunk.h5", final.with_suffix(".h5"))
        os.replace(tmp / "chunk.json", final.with_suffix(".json"))
        write_json_atomic(final.with_suffix(".stats.json"), stats)  # last: marks the chunk complete
        return stats
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _record_job(job: tuple[str, Any, str, int, int, str]) -> int:
    """One chunk in a worker process (``generate_demos(workers=...)``): its episode count."""
    env_id, task, obs_mode, first, n, final = job
    _record_chunk(env_id, task, obs_mode, range(first, first + n), Path(final))
    return n


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the workers)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def generate_demos(
    env_id: str,
    count: int,
    out: str | os.PathLike[str],
    task: Any = None,
    seed: int = 0,
    chunk: int = 50,
    obs_mode: str = "state",
    progress: bool = True,
    workers: int = 1,
) -> dict[str, Any]:
    """Record the scripted solutions of episodes ``seed .. seed + count - 1`` into ``out`` (see the
    module docstring), ``workers`` chunks at a time in separate processes; returns a summary
    (episodes, kept, failed, the merged file, wall and CPU time of the chunks recorded in this
    call)."""
    from mani_skill.trajectory.merge_trajectory import merge_trajectories
    from tqdm import tqdm

    if count < 1 or chunk < 1 or workers < 1:
        raise ReconError(f"count, chunk and workers must be positive (got {count}, {chunk}, {workers})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chunks = [(s, min(chunk, seed + count - s)) for s in range(seed, seed + count, chunk)]
    done = [c for c in chunks if (out / f"{_chunk_name(*c)}.stats.json").exists()]
    bar = tqdm(total=count, initial=sum(n for _, n in done), unit="episode", disable=not progress)
    recorded, t0, cpu0 = 0, time.perf_counter(), _cpu_seconds()
    todo = [(first, n) for first, n in chunks if (first, n) not in done]
    if workers == 1:
        for first, n in todo:
            _record_chunk(env_id, task, obs_mode, range(first, first + n), out / _chunk_name(first, n), bar)
            recorded += n
    elif todo:
        jobs = [(env_id, task, obs_mode, first, n, str(out / _chunk_name(first, n))) for first, n in todo]
        # spawn: a fresh interpreter per worker (no forked SAPIEN or torch state)
        with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for n in pool.imap_unordered(_record_job, jobs):
                recorded += n
                bar.update(n)
    elapsed, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    stats = [json.loads((out / f"{_chunk_name(*c)}.stats.json").read_text(encoding="utf-8")) for c in chunks]
    merged = out / MERGED_TRAJECTORY
    tmp_merged = merged.with_name(".merging." + merged.name)
    merge_trajectories(str(tmp_merged), [str(out / f"{_chunk_name(*c)}.h5") for c in chunks])
    os.replace(tmp_merged, merged)
    os.replace(tmp_merged.with_suffix(".json"), merged.with_suffix(".json"))
    failed = sum(s["failed"] for s in stats)
    summary = dict(
        env_id=env_id,
        episodes=count,
        kept=count - failed,
        failed=failed,
        success_rate=(count - failed) / count,
        trajectory=str(merged),
        recorded_now=recorded,
        seconds_now=elapsed,
        cpu_seconds_now=cpu,
        workers=workers,
        episodes_per_minute_now=(60.0 * recorded / elapsed) if recorded else float("nan"),
        # what one core does when it is not shared: the machine's load does not enter it
        episodes_per_cpu_minute_now=(60.0 * recorded / cpu) if recorded else float("nan"),
        mean_steps=float(np.mean([s["steps"] / max(s["episodes"], 1) for s in stats])),
        failures=[f for s in stats for f in s.get("failures", [])],
    )
    return summary


def parse_task_spec(text: str | None) -> Any:
    """A ``--task`` argument: JSON (a mapping or a list, see
    :mod:`maniskill_recon.sim.randomization`) or a name, file or folder; checked here, so a bad
    one is a one-line error before any simulation starts."""
    from maniskill_recon.sim.randomization import task_source

    if text is None:
        return None
    spec: Any = text
    if text.lstrip().startswith(("{", "[")):
        try:
            spec = json.loads(text)
        except json.JSONDecodeError as err:
            raise ReconError(f"--task: not valid JSON: {err}") from None
    task_source(spec)
    return spec


def benchmark_demos(
    env_id: str,
    count: int,
    task: Any = None,
    seed: int = 0,
    progress: bool = True,
    workers: int = 1,
    chunk: int = 50,
) -> dict[str, Any]:
    """The demonstration generator on ``count`` fresh episodes, in a temporary folder: the
    scripted solution's success rate and the episodes written per minute (no video)."""
    with tempfile.TemporaryDirectory(prefix="recon-demo-bench-") as tmp:
        summary = generate_demos(
            env_id, count, tmp, task=task, seed=seed, progress=progress, workers=workers, chunk=chunk
        )
    summary.pop("trajectory")
    return summary

"""Evaluation of low-level controllers on ``SpacecraftHandling-v1``: the same episode seeds for
every controller, one physx_cpu env per worker process.

A controller is named by a string (picklable, so worker processes rebuild it):

- ``"scripted"``: the env's scripted solution (``pd_joint_pos`` targets; once the script ends its
  last target is held), the reference;
- ``"scripted-delta"``: the same targets as ``pd_joint_delta_pos`` actions from the joint
  positions of each step (:func:`~maniskill_recon.policies.handling_policy.pos_to_delta`, the
  conversion BC learns): the reference in the learned policies' action space;
- ``"random"``: uniform random ``pd_joint_delta_pos`` actions (seeded by the episode seed);
- ``"checkpoint:PATH"``: a :class:`~maniskill_recon.policies.handling_policy.HandlingPolicy`,
  acting with its mean action (deterministic).

Every episode runs until it terminates (success or a fail condition) or reaches ``max_steps``.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from maniskill_recon.policies.handling_policy import (
    CONTROL_MODE,
    delta_scale,
    load_policy,
    make_cpu_env,
    pos_to_delta,
)

#: The first entries of the state observation are the arm's 5 joint positions.
QPOS = slice(0, 5)

_WORKER: dict[str, Any] = {}


class Controller:
    """One controller's actions in one env (see the module docstring for the names)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.model = None
        if name.startswith("checkpoint:"):
            self.model = load_policy(name.split(":", 1)[1])[0]
        elif name not in ("scripted", "scripted-delta", "random"):
            raise ValueError(
                f"unknown controller {name!r} (scripted, scripted-delta, random or checkpoint:PATH)"
            )
        self.control_mode = "pd_joint_pos" if name == "scripted" else CONTROL_MODE
        self._rows: np.ndarray | None = None
        self._rng = np.random.default_rng(0)
        self._scale: np.ndarray | None = None

    def start(self, env: Any, seed: int) -> None:
        """Called after the reset to episode ``seed``."""
        if self.name.startswith("scripted"):
            self._rows = env.unwrapped.setup.joint_targets(1.0 / env.unwrapped.CONTROL_FREQ).astype(
                np.float32
            )
            self._scale = delta_scale(env) if self.name == "scripted-delta" else None
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, t: int) -> np.ndarray:
        if self.model is not None:
            with torch.no_grad():
                return self.model.mean_action(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        if self._rows is not None:
            row = self._rows[min(t, len(self._rows) - 1)]
            return row if self._scale is None else pos_to_delta(row, obs[QPOS], self._scale)
        return self._rng.uniform(-1.0, 1.0, size=5).astype(np.float32)


def run_episode(env: Any, controller: Controller, seed: int, max_steps: int) -> dict[str, Any]:
    """Episode ``seed`` with ``controller``: success, fail, steps, return, whether the module was
    grasped, the docking error (mm, deg; successes only) and the final module-to-goal distance."""
    obs, _ = env.reset(seed=seed)
    controller.start(env, seed)
    ret, grasped, info = 0.0, False, {}
    steps = 0
    for t in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(controller.act(obs, t))
        ret += float(reward)
        steps = t + 1
        grasped |= bool(info["is_grasped"]) or bool(info["is_docked"])
        if terminated or truncated:
            break
    success = bool(info.get("success", False))
    dock_mm = float(info["dock_pos_error"]) * 1e3 if success else None
    dock_deg = math.degrees(float(info["dock_angle_error"])) if success else None
    return dict(
        seed=int(seed),
        success=success,
        fail=bool(info.get("fail", False)) and not success,
        steps=steps,
        ret=ret,
        grasped=grasped,
        dock_pos_error_mm=dock_mm,
        dock_angle_error_deg=dock_deg,
        final_module_to_goal_m=float(info["module_to_goal_dist"]),
        final_foot_to_grasp_m=float(info["foot_to_grasp_dist"]),
    )


def _init_worker(name: str, max_steps: int, task: Any) -> None:
    torch.set_num_threads(1)
    controller = Controller(name)
    _WORKER.update(
        controller=controller,
        env=make_cpu_env(controller.control_mode, max_episode_steps=max_steps, task=task),
        max_steps=max_steps,
    )


def _worker_episode(seed: int) -> dict[str, Any]:
    return run_episode(_WORKER["env"], _WORKER["controller"], seed, _WORKER["max_steps"])


def evaluate(
    name: str,
    seeds: Sequence[int],
    max_steps: int,
    workers: int = 1,
    task: Any = None,
    progress: bool = True,
    label: str | None = None,
) -> dict[str, Any]:
    """Every episode of ``seeds`` with controller ``name`` (in this process with ``workers=1``,
    else in ``workers`` spawned processes); returns :func:`summarise` of them plus the episodes."""
    from tqdm import tqdm

    Controller(name)  # a bad name or checkpoint fails here, before any worker starts
    bar = tqdm(total=len(seeds), desc=f"eval {label or name}", disable=not progress)
    episodes: list[dict[str, Any]] = []
    if workers <= 1:
        _init_worker(name, max_steps, task)
        try:
            for s in seeds:
                episodes.append(_worker_episode(int(s)))
                bar.update(1)
        finally:
            _WORKER.pop("env").close()
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(seeds)), _init_worker, (name, max_steps, task)) as pool:
            for ep in pool.imap(_worker_episode, [int(s) for s in seeds]):
                episodes.append(ep)
                bar.update(1)
    bar.close()
    return {**summarise(episodes), "per_episode": episodes}


def summarise(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Rates and means over episodes (the rows of the low-level benchmark)."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to summarise")
    docks = [e["dock_pos_error_mm"] for e in episodes if e["dock_pos_error_mm"] is not None]
    return dict(
        episodes=n,
        successes=sum(e["success"] for e in episodes),
        success_rate=sum(e["success"] for e in episodes) / n,
        fail_rate=sum(e["fail"] for e in episodes) / n,
        grasp_rate=sum(e["grasped"] for e in episodes) / n,
        mean_return=float(np.mean([e["ret"] for e in episodes])),
        mean_steps=float(np.mean([e["steps"] for e in episodes])),
        median_dock_pos_error_mm=float(np.median(docks)) if docks else None,
        median_final_module_to_goal_m=float(np.median([e["final_module_to_goal_m"] for e in episodes])),
        median_final_foot_to_grasp_m=float(np.median([e["final_foot_to_grasp_m"] for e in episodes])),
    )

"""``SpacecraftReconfig-v1``: the planning environment, one spacecraft at a time (reference semantics).

Task description: move modules by pick-and-place until every target entry is satisfied.
Episodes: each reset draws a task from the task source (a task, a list, a file, a folder or the
scramble generator). Action: a discrete move index (:mod:`.action_layout`); the observation carries
the legal-action mask. Reward: ``-LB(s') / N`` after each step (0 exactly at the target, the shape of
the paper's Fig. 9), minus ``illegal_penalty`` for an illegal action, which leaves the state as it
was. Termination: target reached. Truncation: ``max_steps`` steps (default ``4 N``).

``arm_aware=True`` masks the moves the walking arm cannot carry out from where it stands and adds
``arm_base`` to the observation (:mod:`.arm_mask`); a legal move the arm cannot do counts as illegal.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from maniskill_recon.envs.action_layout import FACES, decode, num_actions
from maniskill_recon.envs.arm_mask import ArmTracker
from maniskill_recon.envs.spaces import encode_configuration, encode_target, observation_space
from maniskill_recon.envs.task_sources import TaskSource, as_task_source
from maniskill_recon.model.lattice import ORIGIN, cut_cells
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import DIRECTION_TUPLES, NUM_ORIENTATIONS, ROTATION_FACES
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Task

DEFAULT_TASK = "default"


def move_mask(config: Configuration) -> np.ndarray:
    """(N, N, 6) bool: is move (i, j, k) legal (for every orientation)."""
    n = len(config)
    mask = np.zeros((n, n, FACES), dtype=bool)
    cuts = cut_cells(set(config.cells), ORIGIN)
    occ = config.occupant()
    for i in range(1, n):
        if config.cells[i] in cuts:
            continue
        for j in range(n):
            if j == i:
                continue
            x, y, z = config.cells[j]
            for k, d in enumerate(ROTATION_FACES[config.orientations[j]]):
                dx, dy, dz = DIRECTION_TUPLES[d]
                o = occ.get((x + dx, y + dy, z + dz))
                mask[i, j, k] = o is None or o == i
    return mask


class SpacecraftReconfigEnv(gym.Env):
    """Single-spacecraft planning env. See the module docstring for the task definition."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        tasks: TaskSource | Task | list[Task] | str | None = None,
        max_steps: int | None = None,
        illegal_penalty: float = 1.0,
        render_mode: str | None = None,
        arm_aware: bool = False,
    ) -> None:
        if tasks is None:
            from maniskill_recon.assets import default_task

            tasks = default_task()
        self.source = as_task_source(tasks)
        self.n = self.source.num_modules
        self.max_steps = max_steps if max_steps is not None else 4 * self.n
        self.illegal_penalty = illegal_penalty
        self.render_mode = render_mode
        self.observation_space = observation_space(self.n, arm_aware)
        self.arm: ArmTracker | None = None
        self.arm_aware = arm_aware
        self.action_space = gym.spaces.Discrete(num_actions(self.n))
        self.task: Task | None = None
        self.config: Configuration | None = None
        self.steps = 0

    # -- gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        task = (options or {}).get("task")
        if task is not None and task.num_modules != self.n:
            raise ValueError(f"task {task.name!r} has {task.num_modules} modules; this env has {self.n}")
        self.task = task if task is not None else self.source.sample(self.np_random)
        self.config = self.task.initial
        self.steps = 0
        if self.arm_aware:
            self.arm = ArmTracker(self.task)
        self._target_obs = encode_target(self.task)
        return self._obs(), self._info(False)

    def step(self, action: int):
        assert self.task is not None and self.config is not None, "call reset() first"
        i, j, k, o = decode(self.n, int(action))
        legal = bool(self._mask[i, j, k])
        if legal:
            move = Move.make(self.config.ids[i], self.config.ids[j], k, o)
            legal = self.arm is None or (bool(self._arm_mask[action]) and self.arm.apply(self.config, move))
        if legal:
            self.config = self.config.apply_unchecked(move)
        self.steps += 1
        lb = self.task.target.lower_bound(self.config)
        reward = -lb / self.n - (0.0 if legal else self.illegal_penalty)
        terminated = lb == 0
        truncated = not terminated and self.steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info(not legal)

    def render(self) -> str | None:
        if self.render_mode != "ansi" or self.config is None or self.task is None:
            return None
        lines = [f"step {self.steps}  LB {self.task.target.lower_bound(self.config)}"]
        for mid, t, c, o in zip(
            self.config.ids, self.config.types, self.config.cells, self.config.orientations, strict=True
        ):
            lines.append(f"  {mid:3d} {t:14s} {list(c)} o={o}")
        return "\n".join(lines)

    # -- helpers ----------------------------------------------------------------------------
    def action_masks(self) -> np.ndarray:
        """Flat legal-action mask (the sb3-contrib MaskablePPO convention); with ``arm_aware``
        only the moves the arm can execute from where it stands."""
        if self.arm is not None:
            return self._arm_mask
        return np.repeat(self._mask.reshape(-1), NUM_ORIENTATIONS)

    def _obs(self) -> dict[str, np.ndarray]:
        assert self.task is not None and self.config is not None
        self._mask = move_mask(self.config)
        if self.arm is not None:
            self._arm_mask = self.arm.mask(self.config, self._mask)
        obs = encode_configuration(self.task, self.config)
        if self.arm is not None:
            obs["arm_base"] = self.arm.observation()
        obs.update({k: v.copy() for k, v in self._target_obs.items()})
        obs["action_mask"] = self.action_masks().astype(np.int8)
        return obs

    def _info(self, illegal: bool) -> dict[str, Any]:
        assert self.task is not None and self.config is not None
        lb = self.task.target.lower_bound(self.config)
        return {"lower_bound": lb, "illegal": illegal, "is_success": lb == 0, "task": self.task.name}

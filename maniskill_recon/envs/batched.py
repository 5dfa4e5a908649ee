"""The natively batched ``SpacecraftReconfig-v1``: N spacecraft as tensors, stepped together in torch.

Same task, observation, action layout, reward and episode rules as :class:`.single.SpacecraftReconfigEnv`
(see its docstring), on a CPU or CUDA device. Observations, rewards and flags are torch tensors with
a leading batch dimension. Episodes auto-reset in the same step (gymnasium's ``SAME_STEP`` mode): the
returned observation of a finished env is the first of its next episode, and ``info["final_obs"]``
(with mask ``info["_final_obs"]``) holds the last observation of the finished one (without masks).

With ``full_mask=False`` the observation carries ``move_mask`` (B, N*N*6) instead of the flat
``action_mask`` (B, N*N*144): the same information (legality never depends on the orientation)
without the 24x copy. :meth:`action_masks` gives the flat mask on demand.

``arm_aware=True`` (needs ``full_mask``: executability depends on the orientation) masks, per env,
the moves the walking arm cannot do from where it stands and adds ``arm_base`` (B, 2) to the
observation, as the single env does (:mod:`.arm_mask`); those masks are computed on the CPU, env by
env, with the memoised feasibility oracle.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from maniskill_recon.envs.action_layout import FACES, decode, num_actions
from maniskill_recon.envs.arm_mask import ArmTracker
from maniskill_recon.envs.batched_core import LatticeKernels
from maniskill_recon.envs.spaces import (
    ANY_ORIENTATION,
    encode_configuration,
    encode_target,
    observation_space,
)
from maniskill_recon.envs.task_sources import ScrambleSource, TaskSource, as_task_source
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.generators import realize
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import NUM_ORIENTATIONS
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Task


def _encode_bank(tasks: list[Task], device: torch.device) -> dict[str, torch.Tensor]:
    rows = []
    for task in tasks:
        row = encode_configuration(task, task.initial)
        row.update(encode_target(task))
        rows.append(row)
    return {
        k: torch.as_tensor(np.stack([r[k] for r in rows]), device=device) for k in rows[0] if k != "satisfied"
    }


class BatchedSpacecraftReconfigEnv(gym.vector.VectorEnv):
    """``num_envs`` planning environments in one set of tensors."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        tasks: TaskSource | Task | list[Task] | str | None = None,
        device: str | torch.device = "cpu",
        max_steps: int | None = None,
        illegal_penalty: float = 1.0,
        full_mask: bool = True,
        seed: int | None = None,
        arm_aware: bool = False,
    ) -> None:
        if tasks is None:
            from maniskill_recon.assets import default_task

            tasks = default_task()
        self.source = as_task_source(tasks)
        self.n = n = self.source.num_modules
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.max_steps = max_steps if max_steps is not None else 4 * n
        self.illegal_penalty = illegal_penalty
        self.full_mask = full_mask
        self.k = LatticeKernels(n, self.device)
        if arm_aware and not full_mask:
            raise ReconError("arm_aware needs full_mask=True: what the arm can do depends on the orientation")
        self.arm_aware = arm_aware
        # what _obs returns: bool flags (the single env's are int8), move_mask without full_mask
        self.single_observation_space = observation_space(n, arm_aware, boolean=True, full_mask=full_mask)
        self.single_action_space = gym.spaces.Discrete(num_actions(n))
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.spaces.MultiDiscrete(np.full(num_envs, num_actions(n)))
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(0 if seed is None else seed)
        self._np_rng = np.random.default_rng(seed)

        if isinstance(self.source, ScrambleSource):
            base = self.source.base
            solved = realize(base.target, base.initial.types, self._np_rng)
            bank = [Task(base.name, solved, base.target)]
        else:
            bank = self.source.bank()
            if bank is None:
                bank = [self.source.sample(self._np_rng) for _ in range(4096)]
        self.bank = _encode_bank(bank, self.device)
        self._bank_tasks = bank
        self._arms = [ArmTracker(bank[0]) for _ in range(num_envs)] if arm_aware else []
        z = torch.zeros
        self.cells = z(num_envs, n, 3, dtype=torch.long, device=self.device)
        self.orient = z(num_envs, n, dtype=torch.long, device=self.device)
        self.types = z(num_envs, n, dtype=torch.long, device=self.device)
        self.t_cells = z(num_envs, n, 3, dtype=torch.long, device=self.device)
        self.t_types = z(num_envs, n, dtype=torch.long, device=self.device)
        self.t_orient = z(num_envs, n, dtype=torch.long, device=self.device)
        self.t_keys = z(num_envs, n, dtype=torch.long, device=self.device)
        self.type_match = z(num_envs, n, n, dtype=torch.bool, device=self.device)
        self.steps = z(num_envs, dtype=torch.long, device=self.device)
        self.task_index = z(num_envs, dtype=torch.long, device=self.device)
        self._mask = z(num_envs, n, n, FACES, dtype=torch.bool, device=self.device)
        self._arm_mask = z(num_envs, num_actions(n) if arm_aware else 0, dtype=torch.bool, device=self.device)
        self._sat = z(num_envs, n, dtype=torch.bool, device=self.device)

    # -- episode control ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset all envs, or those in ``options["reset_mask"]`` (a (B,) bool tensor or array).

        ``options["task_index"]`` (one bank index per reset env, in env order) picks the tasks of a
        :class:`TaskList` source instead of drawing them, so an evaluation can run every task once.
        """
        if seed is not None:
            self.generator.manual_seed(seed)
            self._np_rng = np.random.default_rng(seed)
        mask = (options or {}).get("reset_mask")
        ids = (
            torch.arange(self.num_envs, device=self.device)
            if mask is None
            else torch.as_tensor(mask, device=self.device).nonzero().flatten()
        )
        pick = (options or {}).get("task_index")
        if pick is not None:
            pick = torch.as_tensor(pick, dtype=torch.long, device=self.device).flatten()
            if pick.numel() != ids.numel():
                raise ReconError(f"task_index has {pick.numel()} entries for {ids.numel()} envs to reset")
            listed = 0 if isinstance(self.source, ScrambleSource) else len(self.bank["cells"])
            if not ((pick >= 0) & (pick < listed)).all():
                raise ReconError(f"task_index must index the source's {listed} listed tasks")
        self._reset_ids(ids, pick)
        return self._obs(), self._info(torch.zeros(self.num_envs, dtype=torch.bool, device=self.device))

    def _reset_ids(self, ids: torch.Tensor, pick: torch.Tensor | None = None) -> None:
        if ids.numel() == 0:
            return
        if pick is None:
            pick = torch.randint(
                len(self.bank["cells"]), (ids.numel(),), generator=self.generator, device=self.device
            )
        self.task_index[ids] = pick
        self.cells[ids] = self.bank["cells"][pick]
        self.orient[ids] = self.bank["orientations"][pick]
        self.types[ids] = self.bank["types"][pick]
        self.t_cells[ids] = self.bank["target_cells"][pick]
        self.t_types[ids] = self.bank["target_types"][pick]
        self.t_orient[ids] = self.bank["target_orientations"][pick]
        self.t_keys[ids] = self.k.keys(self.t_cells[ids])
        self.type_match[ids] = self.t_types[ids][:, :, None] == self.types[ids][:, None, :]
        self.steps[ids] = 0
        if isinstance(self.source, ScrambleSource):
            self._scramble(ids)
        self._refresh(ids)
        if self.arm_aware:
            for e in ids.tolist():
                self._arms[e].reset(self._bank_tasks[int(self.task_index[e])])
            self._refresh_arm(ids)

    def _config(self, e: int) -> Configuration:
        """Env ``e``'s configuration (ids and type names of its task)."""
        init = self._bank_tasks[int(self.task_index[e])].initial
        cells = tuple(tuple(int(v) for v in c) for c in self.cells[e].tolist())
        return Configuration(init.ids, init.types, cells, tuple(int(o) for o in self.orient[e].tolist()))

    def _refresh_arm(self, ids: torch.Tensor) -> None:
        """Recompute the arm-aware masks of envs ``ids`` (a no-op without ``arm_aware``)."""
        for e in ids.tolist() if self.arm_aware else []:
            legal = self._mask[e].cpu().numpy()
            self._arm_mask[e] = torch.as_tensor(
                self._arms[e].mask(self._config(e), legal), device=self.device
            )

    def _scramble(self, ids: torch.Tensor) -> None:
        """The scramble generator on the device: a batched random walk of per-env random depth.

        A walk that ends on the target (it can pass through it) takes further random moves, so that
        no episode starts solved unless its depth is 0.
        """
        lo, hi = self.source.min_depth, self.source.max_depth  # type: ignore[attr-defined]
        depth = torch.randint(lo, hi + 1, (ids.numel(),), generator=self.generator, device=self.device)
        for t in range(hi):
            self._random_moves(ids[depth > t])
        for _ in range(4 * self.n):
            solved = self._satisfied(ids).all(-1) & (depth > 0)
            if not solved.any():
                break
            self._random_moves(ids[solved])

    def _random_moves(self, ids: torch.Tensor) -> None:
        """One uniformly random legal (i, j, k) with a random orientation, for each env in ``ids``."""
        if ids.numel() == 0:
            return
        legal = self.k.move_mask(self.cells[ids], self.orient[ids]).flatten(1)
        choice = torch.multinomial(legal.to(torch.float32), 1, generator=self.generator).squeeze(1)
        o = torch.randint(NUM_ORIENTATIONS, (ids.numel(),), generator=self.generator, device=self.device)
        self._apply(ids, choice * NUM_ORIENTATIONS + o)

    def _apply(self, ids: torch.Tensor, actions: torch.Tensor) -> None:
        """Apply legal actions to envs ``ids`` (no legality check here)."""
        n = self.n
        o = actions % NUM_ORIENTATIONS
        k = (actions // NUM_ORIENTATIONS) % FACES
        j = (actions // (NUM_ORIENTATIONS * FACES)) % n
        i = actions // (NUM_ORIENTATIONS * FACES * n)
        cells_j = self.cells[ids, j]
        direction = self.k.rot_faces[self.orient[ids, j], k]
        self.cells[ids, i] = cells_j + self.k.dir_vec[direction]
        self.orient[ids, i] = o

    def _refresh(self, ids: torch.Tensor | None = None) -> None:
        """Recompute the legality mask and satisfaction of envs ``ids`` (default: all)."""
        if ids is None:
            self._mask = self.k.move_mask(self.cells, self.orient)
            self._sat = self._satisfied(slice(None))
        else:
            self._mask[ids] = self.k.move_mask(self.cells[ids], self.orient[ids])
            self._sat[ids] = self._satisfied(ids)

    def _satisfied(self, ids) -> torch.Tensor:
        return self.k.satisfied(
            self.cells[ids],
            self.orient[ids],
            self.t_keys[ids],
            self.t_orient[ids],
            self.type_match[ids],
            ANY_ORIENTATION,
        )

    # -- stepping ----------------------------------------------------------------------------
    def step(self, actions):
        actions = torch.as_tensor(actions, device=self.device, dtype=torch.long).reshape(self.num_envs)
        if ((actions < 0) | (actions >= num_actions(self.n))).any():
            raise ValueError(f"actions must be in [0, {num_actions(self.n)})")
        if self.arm_aware:
            legal = self._arm_mask.gather(1, actions[:, None]).squeeze(1)
            for e in legal.nonzero().flatten().tolist():
                i, j, k, o = decode(self.n, int(actions[e]))
                config = self._config(e)
                legal[e] = self._arms[e].apply(config, Move.make(config.ids[i], config.ids[j], k, o))
        else:
            legal = self._mask.flatten(1).gather(1, (actions // NUM_ORIENTATIONS)[:, None]).squeeze(1)
        ids = legal.nonzero().flatten()
        self._apply(ids, actions[ids])
        self.steps += 1
        self._mask = self.k.move_mask(self.cells, self.orient)
        self._sat = self._satisfied(slice(None))
        lb = self.n - self._sat.sum(-1)
        if self.arm_aware:
            self._refresh_arm(ids[lb[ids] > 0])  # finished envs are refreshed by their reset
        reward = -lb.to(torch.float32) / self.n - self.illegal_penalty * (~legal).to(torch.float32)
        terminated = lb == 0
        truncated = ~terminated & (self.steps >= self.max_steps)
        done = terminated | truncated
        info = self._info(~legal)
        if done.any():
            info["final_obs"] = {k: v for k, v in self._obs(with_mask=False).items()}
            info["_final_obs"] = done
            info["final_lower_bound"] = lb
            self._reset_ids(done.nonzero().flatten())
            info["lower_bound"] = self.n - self._sat.sum(-1)
        return self._obs(), reward, terminated, truncated, info

    # -- observations ------------------------------------------------------------------------
    def action_masks(self) -> torch.Tensor:
        """(B, N*N*6*24) bool flat legal-action mask (with ``arm_aware``: executable actions)."""
        if self.arm_aware:
            return self._arm_mask.clone()
        m = self._mask.flatten(1)
        return m[:, :, None].expand(-1, -1, NUM_ORIENTATIONS).reshape(self.num_envs, -1)

    def move_masks(self) -> torch.Tensor:
        """(B, N, N, 6) bool legality of (i, j, k) for any orientation."""
        return self._mask

    def _obs(self, with_mask: bool = True) -> dict[str, torch.Tensor]:
        obs = {
            "cells": self.cells.clone(),
            "orientations": self.orient.clone(),
            "types": self.types.clone(),
            "target_cells": self.t_cells.clone(),
            "target_types": self.t_types.clone(),
            "target_orientations": self.t_orient.clone(),
            "satisfied": self._sat.clone(),
        }
        if self.arm_aware:
            obs["arm_base"] = torch.as_tensor(
                np.stack([a.observation() for a in self._arms]), device=self.device
            )
        if not with_mask:
            return obs
        if self.full_mask:
            obs["action_mask"] = self.action_masks()
        else:
            obs["move_mask"] = self._mask.flatten(1).clone()
        return obs

    def _info(self, illegal: torch.Tensor) -> dict[str, Any]:
        lb = self.n - self._sat.sum(-1)
        return {"lower_bound": lb, "illegal": illegal, "is_success": lb == 0}

"""The full state of ``SpacecraftHandling-v1``: the latch is part of ``get_state_dict()``.

ManiSkill's state holds the bodies (poses, velocities, joint positions). What else drives the
dynamics of a carry is the latch: whether foot_b holds the module (then a drive holds it, at the
relative pose measured at the grasp, and the module is a dynamic body), its roll, the dock, and
which module the scene carries. :class:`LatchState` adds them under ``state["task"]`` and
restores them, so a state saved before the grasp and restored after it replays the same physics.
With ``latch="scene"`` the structure's latch target is part of it too (``structure_latch``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch

from maniskill_recon.sim.fast_reads import FlatState, sim_state_row

#: The leaves of the task state (:meth:`LatchState._task_state`), in its order, and their widths.
_TASK_LAYOUT = tuple(
    ("task", key, width)
    for key, width in (
        ("carried_index", 1),
        ("is_grasped", 1),
        ("is_docked", 1),
        ("roll", 1),
        ("dock_pos_error", 1),
        ("dock_angle_error", 1),
        ("latch", 7),
    )
)


class LatchState:
    """Mixin of :class:`~maniskill_recon.sim.handling_env.SpacecraftHandlingEnv` (its attributes)."""

    carried_index: int
    carried: Any
    scene: Any
    agent: Any
    dynamic_payload: bool
    latch_mode: str
    free_bus: bool
    num_envs: int
    device: torch.device
    _grasped: torch.Tensor
    _any_grasped: bool
    _docked: torch.Tensor
    _roll: torch.Tensor
    _dock_pos_err: torch.Tensor
    _dock_ang_err: torch.Tensor
    _latch_pose: torch.Tensor
    _structure_target: torch.Tensor
    _step_errors: Any
    _switch_latches: Any

    def _task_state(self) -> dict[str, torch.Tensor]:
        """What drives the dynamics besides the bodies: the latch (grasped, its roll and the
        relative pose it holds the module at), the dock, and which module is carried."""
        b = self.num_envs
        col = lambda x: x.float().reshape(b, -1).clone()  # noqa: E731
        out = dict(
            carried_index=torch.full((b, 1), float(self.carried_index), device=self.device),
            is_grasped=col(self._grasped),
            is_docked=col(self._docked),
            roll=col(self._roll),
            dock_pos_error=col(self._dock_pos_err),
            dock_angle_error=col(self._dock_ang_err),
            latch=self._latch_pose.clone(),
        )
        if self.latch_mode == "scene":
            out["structure_latch"] = self._structure_target.clone()
        return out

    def _set_task_state(
        self, task: dict[str, torch.Tensor], env_idx: torch.Tensor | None, before: bool
    ) -> None:
        """Restore :meth:`_task_state` (``before``: the part that must precede the bodies' state:
        a latched module is dynamic when its velocity is set)."""
        idx = torch.arange(self.num_envs, device=self.device) if env_idx is None else env_idx
        get = {
            k: torch.as_tensor(v, device=self.device).reshape(len(idx), -1).float() for k, v in task.items()
        }
        grasped = get["is_grasped"][:, 0] > 0.5
        latched = self.latch_mode == "grasp" and not self.free_bus and bool(grasped[0]) and 0 in idx.tolist()
        if before:
            if int(get["carried_index"][0, 0]) != self.carried_index:
                raise ValueError(
                    f"the state carries module index {int(get['carried_index'][0, 0])}, this scene "
                    f"{self.carried_index}: reset to the state's episode first"
                )
            if self.latch_mode == "scene" and "structure_latch" not in get:
                raise ValueError("the state has no structure_latch: it was not saved with latch='scene'")
            if latched:
                self.carried._bodies[0].kinematic = False
            return
        self._grasped[idx] = grasped
        self._any_grasped = bool(self._grasped.any())
        self._docked[idx] = get["is_docked"][:, 0] > 0.5
        self._roll[idx] = get["roll"][:, 0].round().long()
        self._dock_pos_err[idx] = get["dock_pos_error"][:, 0]
        self._dock_ang_err[idx] = get["dock_angle_error"][:, 0]
        self._latch_pose[idx] = get["latch"]
        if self.latch_mode == "scene":
            self._structure_target[idx] = get["structure_latch"]
            pairs = list(zip(idx.tolist(), grasped.tolist(), strict=True))
            for held in (True, False):
                self._switch_latches([i for i, h in pairs if h == held], held=held, measure=False)
            return
        if not self.dynamic_payload or self.free_bus or 0 not in idx.tolist():
            return
        self._unlatch()
        if latched:
            raw = get["latch"][0].cpu().numpy().astype(float)
            self._latch(sapien.Pose(raw[:3], raw[3:]))
        else:  # part of the structure: before the grasp, or fixed to it after the dock
            self.carried._bodies[0].kinematic = True

    def get_state_dict(self) -> dict:
        state = super().get_state_dict()
        state["task"] = self._task_state()
        return state

    def flat_state_dict(self) -> FlatState | None:
        """:meth:`get_state_dict` as one float32 row (the same values, read without tensors: what
        the demonstration recorder keeps per step) on the CPU backend with one env and no
        controller state, and not ``latch="scene"``; None otherwise."""
        sim = sim_state_row(self.scene)
        if sim is None or self.latch_mode == "scene" or len(self.agent.get_controller_state()) > 0:
            return None
        task = np.empty((1, 13), dtype=np.float32)  # the float32 values of _task_state's tensors
        task[0, 0] = self.carried_index
        for k, x in enumerate(
            (self._grasped, self._docked, self._roll, self._dock_pos_err, self._dock_ang_err)
        ):
            task[0, 1 + k] = x.numpy()[0]
        task[0, 6:] = self._latch_pose.numpy()[0]
        cached = self.__dict__.get("_flat_layout")
        if cached is None or cached[0] is not sim.layout:
            cached = self.__dict__["_flat_layout"] = (sim.layout, sim.layout + _TASK_LAYOUT)
        return FlatState(cached[1], np.concatenate([sim.row, task], axis=1))

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None) -> None:
        self._step_errors = None  # what the last control step measured is no longer the state
        task = state.get("task")
        if task is not None:
            self._set_task_state(task, env_idx, before=True)
        super().set_state_dict(state, env_idx)
        if task is not None:
            self._set_task_state(task, env_idx, before=False)

    def set_state(self, state: Any, env_idx: torch.Tensor | None = None) -> None:
        """A flat state (:meth:`get_state`): the bodies as ManiSkill lays them out, then the task
        state."""
        self.set_state_dict(self._unflatten(torch.as_tensor(state)), env_idx)

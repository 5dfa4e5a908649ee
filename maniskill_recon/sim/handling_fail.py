"""The fail conditions of ``SpacecraftHandling-v1`` (randomised episodes, or ``check_fail=True``).

An episode fails on an unexpected contact of the last physics substep
(:func:`maniskill_recon.contacts.step_contacts`: an arm link on the structure or on itself, a foot
on a module it does not stand on, the carried module on the structure away from its start and
target cells), a joint driven into its limit, or the carried module farther from the base than the
arm can hold it. Contacts are read from the CPU backend only; the GPU backend refuses
``check_fail`` (:meth:`~maniskill_recon.sim.structure_env.SpacecraftStructureEnv._check_backend`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from maniskill_recon import contacts
from maniskill_recon.kinematics.constants import ARM_LENGTH_M
from maniskill_recon.motion.handling import DOCK_WINDOW_M, L
from maniskill_recon.sim.fast_reads import pose_of, raw_pose_of
from maniskill_recon.sim.handling_latch import f32

#: Relative margin of the float64 shortcut of the reach test (:meth:`HandlingFail._too_far_single`):
#: the float32 expression's rounding (the differences, squares, sum and root) stays below 1e-6 of
#: the distance.
_FAR_MARGIN = 1e-5


class HandlingFail:
    """Mixin of :class:`~maniskill_recon.sim.handling_env.SpacecraftHandlingEnv`: its ``fail``."""

    scene: Any
    carried: Any
    setup: Any
    carried_index: int
    num_envs: int
    device: torch.device
    free_bus: bool
    gpu_sim_enabled: bool
    _single_cpu: bool
    _module_poses: list[torch.Tensor]
    _stand_on: str | None
    _base_raw: torch.Tensor
    _docked: torch.Tensor
    in_bus: Any
    module_at: Any
    _joints_at_limit: Any
    _joint_at_limit_single: Any

    def _fail(self) -> torch.Tensor:
        """(B,) the fail conditions (see the module docstring)."""
        if self._single_cpu:
            return torch.full((1,), self._fails_single(), dtype=torch.bool, device=self.device)
        far = torch.linalg.norm(pose_of(self.carried).p - self._base_raw[:, :3], dim=-1) > ARM_LENGTH_M + L
        return self._unexpected_contact() | self._joints_at_limit() | (far & ~self._docked)

    def _fails_single(self) -> bool:
        """:meth:`_fail` of one env on the CPU, its conditions tested in turn (each is a pure
        read) and compared as Python floats against the float32 threshold. With no contact at
        all in the last substep (nearly every step of a scripted carry) none is unexpected, and
        nothing of the contact test is computed."""
        if self.scene.px.get_contacts() and bool(self._unexpected_contact()):
            return True
        if self._joint_at_limit_single():
            return True
        if bool(self._docked):
            return False
        return self._too_far_single()

    def _too_far_single(self) -> bool:
        """Whether the carried module is farther from the base than the arm can hold it, as the
        float32 tensor expression of :meth:`_fail` decides it: from the float32 positions in
        float64 where the distance is clear of the threshold by far more than float32's rounding
        (a few units in 1e7 of it), by that expression otherwise."""
        limit = f32(ARM_LENGTH_M + L)
        p = raw_pose_of(self.carried)[:3].tolist()
        b = self._base_raw.numpy()[0, :3].tolist()
        dist = math.hypot(p[0] - b[0], p[1] - b[1], p[2] - b[2])
        if abs(dist - limit) > _FAR_MARGIN * limit:
            return dist > limit
        exact = torch.linalg.norm(pose_of(self.carried).p - self._base_raw[:, :3], dim=-1)
        return float(exact) > limit

    def _unexpected_contact(self) -> torch.Tensor:
        """(B,) an unexpected contact in the last substep (CPU only: the GPU backend refuses
        ``check_fail``)."""
        out = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        if self.gpu_sim_enabled:
            return out
        carried, feet, ends = self._contact_context()
        if self.free_bus:
            p = self.in_bus(pose_of(self.carried)).p[0].cpu().numpy().astype(float)
        else:  # the world frame is the bus frame: the body's own float32 position
            p = raw_pose_of(self.carried)[:3].astype(float)
        near = min(float(np.linalg.norm(p - e)) for e in ends) <= L + DOCK_WINDOW_M
        found = contacts.step_contacts(self.scene, carried, near, feet, module_at=self._module_at_or_none())
        out[0] = any(unexpected > 0.0 for _, unexpected in found.values())
        return out

    def _contact_context(self) -> tuple[str, dict[str, set[str | None]], tuple[np.ndarray, np.ndarray]]:
        """The carried module's name, the modules each foot may touch, and the module's start
        and target positions (float): fixed for an episode, so built once for it (its setup and
        its scene's module poses)."""
        s, start = self.setup, self._module_poses[self.carried_index]
        cached = self.__dict__.get("_contact_ctx")
        if cached is None or cached[0] is not s or cached[1] is not start:
            feet = {"foot_a": {self._stand_on}} if self._stand_on else {}
            ends = (start[:3].cpu().numpy().astype(float), s.goal_pose[:3, 3])
            cached = self._contact_ctx = (s, start, (f"module_{s.move.module}", feet, ends))
        return cached[2]

    def _module_at_or_none(self) -> Any:
        """On a free bus, what names the bus module at a contact point (the bus is one body)."""
        return self.module_at if self.free_bus else None

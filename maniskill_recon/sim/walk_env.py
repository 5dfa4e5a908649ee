"""``SpacecraftWalkStep-v1``: one step of the walking arm, from face to face, in physics.

Walking is a chain of these episodes. foot_a is rooted on the base face; foot_b swings from where
it is docked to the next foothold. Then the roles swap: the next episode is rooted at the foothold
foot_b has just docked on (walker5 is symmetric, so the same URDF rooted at its other foot is the
same arm; :func:`maniskill_recon.sim.execute.reroot` gives its joint vector). The last swing before
a carry ends at the carry's start pose instead of on a face (``dock=False``).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Pose

from maniskill_recon.kinematics import fk, ik
from maniskill_recon.kinematics.constants import FOOT_PLATE_SIZE_M
from maniskill_recon.model import Task
from maniskill_recon.motion import chain_collides, joint_positions
from maniskill_recon.motion.handling import L
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv, quat_angle, raw_pose
from maniskill_recon.sim.task_setup import resolve_task


def default_step(task: Task) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A step for the default episode: foot_a on the lowest surface-map node with two neighbours
    between which foot_b can swing clear of the structure, foot_b docked on the first of them, the
    foothold the second (first collision-free IK branches): ``(base_pose, init_qpos, foothold)``."""
    smap = SurfaceMap.build(task.initial)
    cubes = np.asarray(task.initial.cells, dtype=float) * L

    def docked(base: np.ndarray, node: int) -> tuple[np.ndarray, np.ndarray] | None:
        for r in range(4):
            pose = smap.foothold(node, r)
            for q in ik(np.linalg.inv(base) @ pose):
                if not chain_collides(base, q, cubes):
                    return q, pose
        return None

    from maniskill_recon.motion.walking import plan_swing

    for a in sorted(smap.graph):
        base = smap.foothold(a, 0)
        ends = [d for b in sorted(smap.graph[a]) if (d := docked(base, b)) is not None]
        for (q0, _), (q1, pose) in zip(ends, ends[1:], strict=False):
            if plan_swing(base, q0, [(0, q1)], cubes, land=True)[0] == 0:  # a clean swing
                return base, q0, pose
    raise ValueError(f"no walking step on the structure of task {task.name!r}")


@register_env("SpacecraftWalkStep-v1", max_episode_steps=1000)
class SpacecraftWalkStepEnv(SpacecraftStructureEnv):
    """
    **Task Description:**
    A modular spacecraft floats in zero gravity (modules are kinematic; the structure of a
    recon-task/1 file, default ``default16``). The walker5 arm stands with foot_a docked on a face
    (``base_pose``, a world face frame). It must bring foot_b to ``foothold`` (a world pose: a
    free face's frame, where foot_b docks, or with ``dock=False`` the start pose of a carry)
    without touching the structure: the links collide with the modules; the feet do not (their
    plates sit flush on faces by design). ``env.unwrapped`` has no scripted solution of its own:
    :func:`maniskill_recon.sim.execute.walk` sends the swing of the kinematic walk planner.

    **Randomizations:**
    - the arm starts at ``init_qpos`` plus Gaussian joint noise of std ``robot_init_qpos_noise``
      (default 0.02 rad).

    **Success Conditions:**
    - foot_b within 2 mm (position) and 0.5 deg (rotation) of ``foothold``.
    """

    MAX_REWARD = 2.0

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "walker5",
        task: Task | str | os.PathLike[str] | None = None,
        base_pose: np.ndarray | None = None,
        init_qpos: np.ndarray | None = None,
        foothold: np.ndarray | None = None,
        dock: bool = True,
        robot_init_qpos_noise: float = 0.02,
        **kwargs: Any,
    ) -> None:
        self.task = resolve_task(task)
        if base_pose is None or init_qpos is None or foothold is None:
            base_pose, init_qpos, foothold = default_step(self.task)
        self.base_pose = np.asarray(base_pose, dtype=float)
        self.init_qpos = np.asarray(init_qpos, dtype=float)
        self.foothold = np.asarray(foothold, dtype=float)
        self.dock = dock
        super().__init__(*args, robot_uids=robot_uids, robot_init_qpos_noise=robot_init_qpos_noise, **kwargs)

    def _view_points(self) -> np.ndarray:
        joints = joint_positions(self.init_qpos) @ self.base_pose[:3, :3].T + self.base_pose[:3, 3]
        start = self.base_pose @ fk(self.init_qpos)
        return np.vstack([joints, start[None, :3, 3], self.foothold[None, :3, 3]])

    # -- loading ------------------------------------------------------------------------------
    def _load_scene(self, options: dict) -> None:
        self._build_modules()
        plate = [FOOT_PLATE_SIZE_M[0] / 2, FOOT_PLATE_SIZE_M[1] / 2, 0.005]
        self.foothold_marker = self._ghost("foothold_marker", plate, self.foothold, (0.1, 0.9, 0.2, 0.4))
        self._target = self._tensor(raw_pose(self.foothold))

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        with torch.device(self.device):
            b = len(env_idx)
            self._reset_structure_and_arm(b, self.init_qpos)
            self.foothold_marker.set_pose(Pose.create(self._target.repeat(b, 1)))

    # -- task interface -----------------------------------------------------------------------
    def _errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        foot = self.in_bus(self.agent.foot_b.pose)  # the foothold is a structure frame
        target = self._target.expand(len(foot.p), 7)
        return torch.linalg.norm(foot.p - target[:, :3], dim=-1), quat_angle(foot.q, target[:, 3:])

    def evaluate(self) -> dict[str, torch.Tensor]:
        dist, angle = self._errors()
        return dict(
            success=(dist <= self.SUCCESS_POS_TOL) & (angle <= self.SUCCESS_ANGLE_TOL),
            foot_to_target_dist=dist,
            foot_to_target_angle=angle,
        )

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        b = len(info["success"])
        return dict(foot_b_pose=self.agent.foot_b.pose.raw_pose, target_pose=self._target.expand(b, 7))

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        reward = 1.0 - torch.tanh(5.0 * info["foot_to_target_dist"] + info["foot_to_target_angle"])
        return torch.where(info["success"], torch.full_like(reward, self.MAX_REWARD), reward)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs=obs, action=action, info=info) / self.MAX_REWARD

"""``SpacecraftHandling-v1``: the walking arm carries one module to its next lattice pose.

Lattice -> world: cell ``c`` is centred at ``c * L`` (``L = MODULE_EDGE_M``) and a module with
orientation ``o`` has rotation ``ROTATION_MATRICES[o]`` (local -> world), as in
:mod:`maniskill_recon.motion.surface_map`. Feet dock on a face with outward normal ``n`` at face
centre ``c`` with their frame at ``c`` and ``z = n``.

The geometric set-up of the episode (where the arm stands, which face of the module it grasps, the
joint path) is solved once, in numpy, by :func:`plan_handling`; the environment only simulates it.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Actor, Pose
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from maniskill_recon.kinematics import JOINT_LIMITS_RAD
from maniskill_recon.model import Move, Task
from maniskill_recon.motion import joint_positions
from maniskill_recon.sim.agent import Walker5
from maniskill_recon.sim.handling_plan import (
    MESH_DIR,
    L,
    best_first_move,
    plan_handling,
    pose_matrix,
    resolve_task,
)


def _sapien_pose(T: np.ndarray) -> sapien.Pose:
    return sapien.Pose(np.asarray(T, dtype=np.float32))


def _raw_pose(T: np.ndarray) -> np.ndarray:
    """``[x, y, z, qw, qx, qy, qz]`` of a 4x4 transform (ManiSkill's raw pose layout)."""
    pose = _sapien_pose(T)
    return np.concatenate([pose.p, pose.q])


def _quat_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Rotation angle between unit quaternions (wxyz, ``(B, 4)``); atan2 is exact near zero."""
    w = torch.abs(torch.sum(q1 * q2, dim=-1))
    # |vector part of conj(q1) * q2|: w1 v2 - w2 v1 - v1 x v2.
    v = q1[:, :1] * q2[:, 1:] - q2[:, :1] * q1[:, 1:] - torch.linalg.cross(q1[:, 1:], q2[:, 1:])
    return 2.0 * torch.atan2(torch.linalg.norm(v, dim=-1), w)


def compose_raw_poses(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a * b`` of raw poses ``(B, 7)`` (p, wxyz): the few tensor ops of it, without ManiSkill's
    ``Pose`` wrappers, because the carried module follows foot_b after every physics substep."""
    qa, qb = a[:, 3:], b[:, 3:]
    w, u = qa[:, :1], qa[:, 1:]
    t = 2.0 * torch.linalg.cross(u, b[:, :3])
    p = a[:, :3] + b[:, :3] + w * t + torch.linalg.cross(u, t)
    q = torch.cat([w * qb[:, :1] - (u * qb[:, 1:]).sum(-1, keepdim=True),
                   w * qb[:, 1:] + qb[:, :1] * u + torch.linalg.cross(u, qb[:, 1:])], -1)
    return torch.cat([p, q], -1)


@register_env("SpacecraftHandling-v1", max_episode_steps=1000)
class SpacecraftHandlingEnv(BaseEnv):
    """
    **Task Description:**
    A modular spacecraft (0.5 m cube modules on an integer lattice, from a recon-task/1 file;
    default: the bundled 16-module ``default16``) floats in zero gravity. The walker5 arm stands
    with foot_a docked on a free face of it. It must dock foot_b on the grasp face of one module,
    carry the module out of its cell and dock it at the destination of one high-level ``Move``
    (default: the first move of the ``best`` plan). Modules are kinematic actors: the structure
    is rigid and cannot drift. The latch is automatic: once foot_b is within ``LATCH_POS_TOL`` /
    ``LATCH_ANGLE_TOL`` of the grasp face (any of its 4 rolls) the module is attached at the ideal
    docked relative pose and follows foot_b after every physics step (a kinematic attach: no drive,
    so nothing is created after GPU initialisation). At its target (success tolerance) it is
    released, snapped onto its exact lattice pose. The links collide with the structure; foot
    plates and the carried module have no contacts with modules or the arm (``*_GROUPS``). The
    latch state is not part of ``get_state()``. ``env.setup.joint_targets(dt)`` is a scripted
    solution (use it with ``control_mode="pd_joint_pos_vel"`` and ``velocities=True`` for the
    closest tracking; the agent's default mode is ``pd_joint_delta_pos``).

    **Randomizations:**
    - the arm starts at the handling path's retreat pose P1 (foot_b ``L`` out from the grasp
      face) plus Gaussian joint noise of std ``robot_init_qpos_noise`` (default 0.02 rad).

    **Success Conditions:**
    - the carried module is within 2 mm (position) and 0.5 deg (rotation) of its target pose.

    **Backends:** ``sim_backend="physx_cpu"`` is the default. On ``physx_cuda`` (several envs)
    all bodies must exist before GPU initialisation: the modules, the goal marker and the arm are
    all built in ``_load_scene``/``_load_agent``, and the attach writes kinematic poses through the
    GPU buffers. The GPU path is untested (it was written on a machine without a GPU).
    """

    SUPPORTED_ROBOTS = ["walker5"]
    agent: Walker5

    SUCCESS_POS_TOL = 2e-3
    SUCCESS_ANGLE_TOL = math.radians(0.5)
    LATCH_POS_TOL = 5e-3
    LATCH_ANGLE_TOL = math.radians(2.0)
    SIM_FREQ = 100
    CONTROL_FREQ = 20
    #: PhysX collision groups 0/1: shapes A, B collide iff ``A.g0 & B.g1 or B.g0 & A.g1``. Links
    #: (1, 0b11) meet each other, the feet (default 1, 1) and structure modules (0b10, 0); feet
    #: and modules never meet: the plates sit flush on faces by design. The carried module (0, 0)
    #: meets nothing: it is moved kinematically, and a contact with the arm carrying it would be
    #: an unbounded force fed back through the arm (the planner keeps the two apart instead).
    LINK_GROUPS, MODULE_GROUPS, CARRIED_GROUPS = (1, 0b11), (0b10, 0), (0, 0)
    MAX_REWARD = 4.0

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "walker5",
        task: Task | str | os.PathLike[str] | None = None,
        move: Move | dict | None = None,
        base_face: tuple[int, int] | None = None,
        robot_init_qpos_noise: float = 0.02,
        **kwargs: Any,
    ) -> None:
        self.task = resolve_task(task)
        if move is None:
            move = best_first_move(self.task)
        elif isinstance(move, dict):
            move = Move.from_dict(move)
        self.setup = plan_handling(self.task.initial, move, base_face)
        self.robot_init_qpos_noise = robot_init_qpos_noise
        kwargs.setdefault("sim_backend", "physx_cpu")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- configuration ------------------------------------------------------------------------
    @property
    def _default_sim_config(self) -> SimConfig:
        # spacing: sub-scenes on the GPU backend must not overlap (structure plus a 2.5 m arm).
        return SimConfig(
            sim_freq=self.SIM_FREQ,
            control_freq=self.CONTROL_FREQ,
            spacing=20.0,
            scene_config=SceneConfig(gravity=np.zeros(3)),
        )

    def _view(self, side: tuple[float, float, float], fov: float) -> Pose:
        """Camera from ``side`` tilted towards the base normal (where the arm stands), far enough
        that structure, goal and the arm's key poses fit in ``fov``."""
        s = self.setup
        joints = joint_positions(s.path.q_key).reshape(-1, 3) @ s.base_pose[:3, :3].T + s.base_pose[:3, 3]
        pts = np.vstack([np.array(self.task.initial.cells, dtype=float) * L, s.goal_pose[:3, 3], joints])
        centre = (pts.min(0) + pts.max(0)) / 2
        radius = float(np.linalg.norm(pts - centre, axis=1).max()) + L / 2
        d = np.asarray(side, dtype=float) + 0.8 * s.base_pose[:3, 2]
        eye = centre + d / np.linalg.norm(d) * radius / math.sin(fov / 2)
        return sapien_utils.look_at(eye=eye, target=centre)

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        pose = self._view((1.0, -1.0, 0.3), 1.0)
        return [CameraConfig("base_camera", pose=pose, width=128, height=128, fov=1.0, near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        pose = self._view((1.2, -0.9, 0.4), 1.0)
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.0, near=0.01, far=100)

    # -- loading ------------------------------------------------------------------------------
    def _load_agent(self, options: dict) -> None:
        # foot_a's frame is the base face frame: the URDF root frame is foot_a's frame.
        super()._load_agent(options, _sapien_pose(self.setup.base_pose))
        for link in self.agent.robot.links:
            if link.name not in ("foot_a", "foot_b"):
                for group, value in enumerate(self.LINK_GROUPS):
                    link.set_collision_group(group, value)

    def _load_scene(self, options: dict) -> None:
        cfg = self.task.initial
        self.modules: list[Actor] = []
        for mid, mtype, cell, orient in zip(cfg.ids, cfg.types, cfg.cells, cfg.orientations, strict=True):
            builder = self.scene.create_actor_builder()
            builder.add_box_collision(half_size=[L / 2] * 3)
            mesh = MESH_DIR / f"module_{mtype}.glb"
            builder.add_visual_from_file(str(mesh if mesh.exists() else MESH_DIR / "module_generic.glb"))
            builder.initial_pose = _sapien_pose(pose_matrix(cell, orient))
            actor = builder.build_kinematic(name=f"module_{mid}")
            carried = len(self.modules) == self.setup.module_index
            for group, value in enumerate(self.CARRIED_GROUPS if carried else self.MODULE_GROUPS):
                actor.set_collision_group(group, value)
            self.modules.append(actor)
        self.carried = self.modules[self.setup.module_index]
        # Translucent ghost at the target: for videos only, hidden from the sensor camera.
        ghost = self.scene.create_actor_builder()
        ghost.add_box_visual(
            half_size=[L / 2 * 1.01] * 3,
            material=sapien.render.RenderMaterial(base_color=[0.1, 0.9, 0.2, 0.3]),
        )
        ghost.initial_pose = _sapien_pose(self.setup.goal_pose)
        self.goal_marker = ghost.build_kinematic(name="goal_marker")
        self._hidden_objects.append(self.goal_marker)

        def batch(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float32), device=self.device)

        s = self.setup
        self._module_poses = [
            batch(_raw_pose(pose_matrix(c, o))) for c, o in zip(cfg.cells, cfg.orientations, strict=True)
        ]
        self._goal = batch(_raw_pose(s.goal_pose))
        self._grasp_pos = batch(s.grasp_frames[0, :3, 3])
        self._grasp_rot = batch(s.grasp_frames[:, :3, :3])  # (4 rolls, 3, 3)
        self._module_in_foot = batch(np.stack([_raw_pose(T) for T in s.module_in_foot]))
        self._grasped = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._docked = torch.zeros_like(self._grasped)
        self._roll = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        with torch.device(self.device):
            b = len(env_idx)
            for actor, raw in zip(self.modules, self._module_poses, strict=True):
                actor.set_pose(Pose.create(raw.repeat(b, 1)))
            self.goal_marker.set_pose(Pose.create(self._goal.repeat(b, 1)))
            self.agent.robot.set_pose(_sapien_pose(self.setup.base_pose))
            q0 = torch.as_tensor(self.setup.init_qpos, dtype=torch.float32).repeat(b, 1)
            q0 = q0 + self.robot_init_qpos_noise * torch.randn((b, 5))
            lo, hi = (torch.tensor(v, dtype=torch.float32) for v in zip(*JOINT_LIMITS_RAD, strict=True))
            self.agent.reset(torch.clamp(q0, lo, hi))
            self._grasped[env_idx] = False
            self._docked[env_idx] = False

    # -- grasp / carry ------------------------------------------------------------------------
    def _foot_errors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """foot_b's distance to the grasp face centre, its rotation error to the nearest of the
        4 rolls of the grasp frame, and that roll's index (each ``(B,)``)."""
        foot = self.agent.foot_b.pose
        dist = torch.linalg.norm(foot.p - self._grasp_pos, dim=-1)
        R = foot.to_transformation_matrix()[:, :3, :3]
        # trace(Rg^T R) per roll -> rotation angle; the smallest angle picks the roll.
        tr = torch.einsum("rij,bij->br", self._grasp_rot, R)
        angles = torch.arccos(torch.clamp((tr - 1.0) / 2.0, -1.0, 1.0))
        angle, roll = angles.min(dim=-1)
        return dist, angle, roll

    def _carry(self) -> None:
        """Put the latched module at foot_b's pose times the docked relative pose."""
        if not bool(self._grasped.any()):
            return
        attached = compose_raw_poses(self.agent.foot_b.pose.raw_pose, self._module_in_foot[self._roll])
        self.carried.set_pose(
            Pose.create(torch.where(self._grasped[:, None], attached, self.carried.pose.raw_pose))
        )

    def _after_simulation_step(self) -> None:
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        self._carry()
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_rigid_dynamic_data()

    def _after_control_step(self) -> None:
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        dist, angle, roll = self._foot_errors()
        latch = ~self._grasped & ~self._docked & (dist < self.LATCH_POS_TOL) & (angle < self.LATCH_ANGLE_TOL)
        self._roll = torch.where(latch, roll, self._roll)
        self._grasped |= latch
        self._carry()
        pos_err, ang_err = self._goal_errors()
        release = self._grasped & (pos_err <= self.SUCCESS_POS_TOL) & (ang_err <= self.SUCCESS_ANGLE_TOL)
        if bool(release.any()):
            self._grasped &= ~release
            self._docked |= release
            cur = self.carried.pose.raw_pose
            self.carried.set_pose(Pose.create(torch.where(release[:, None], self._goal, cur)))
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_rigid_dynamic_data()

    def _goal_errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        pose = self.carried.pose
        goal = self._goal.expand(len(pose.p), 7)
        return torch.linalg.norm(pose.p - goal[:, :3], dim=-1), _quat_angle(pose.q, goal[:, 3:])

    # -- task interface -----------------------------------------------------------------------
    def evaluate(self) -> dict[str, torch.Tensor]:
        pos_err, ang_err = self._goal_errors()
        foot_dist, foot_angle, _ = self._foot_errors()
        return dict(
            success=(pos_err <= self.SUCCESS_POS_TOL) & (ang_err <= self.SUCCESS_ANGLE_TOL),
            is_grasped=self._grasped.clone(),
            is_docked=self._docked.clone(),
            module_to_goal_dist=pos_err,
            module_to_goal_angle=ang_err,
            foot_to_grasp_dist=foot_dist,
            foot_to_grasp_angle=foot_angle,
        )

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        b = len(info["success"])
        obs = dict(
            foot_b_pose=self.agent.foot_b.pose.raw_pose,
            is_grasped=info["is_grasped"].float()[:, None],
            grasp_face_pos=self._grasp_pos.expand(b, 3),
            goal_pose=self._goal.expand(b, 7),
        )
        if self.obs_mode_struct.use_state:
            obs["module_pose"] = self.carried.pose.raw_pose
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        # Stage 1 (reach): foot_b to the grasp face, position and alignment; stage 2 (carry),
        # worth 2 more once latched: the module to its target pose. Success is worth the maximum.
        reach = 1.0 - torch.tanh(5.0 * info["foot_to_grasp_dist"] + info["foot_to_grasp_angle"])
        place = 1.0 - torch.tanh(5.0 * info["module_to_goal_dist"] + info["module_to_goal_angle"])
        holding = info["is_grasped"] | info["is_docked"]
        reward = torch.where(holding, 2.0 + place, reach)
        return torch.where(info["success"], torch.full_like(reward, self.MAX_REWARD), reward)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs=obs, action=action, info=info) / self.MAX_REWARD

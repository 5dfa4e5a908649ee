"""``SpacecraftHandling-v1``: the walking arm carries one module to its next lattice pose.

The structure, the arm's mounting, collision groups and cameras come from
:class:`~maniskill_recon.sim.structure_env.SpacecraftStructureEnv` (lattice and face frames there).

The geometric set-up of the episode (where the arm stands, which face of the module it grasps, the
joint path) is solved once, in numpy, by :func:`plan_handling` (answered by the memoised oracle);
the environment only simulates it.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Pose

from maniskill_recon.model import Move, Task
from maniskill_recon.motion import joint_positions
from maniskill_recon.motion.handling import HandlingSetup, L
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv, quat_angle, raw_pose
from maniskill_recon.sim.task_setup import best_first_move, resolve_task


def compose_raw_poses(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a * b`` of raw poses ``(B, 7)`` (p, wxyz): the few tensor ops of it, without ManiSkill's
    ``Pose`` wrappers, because the carried module follows foot_b after every physics substep."""
    qa, qb = a[:, 3:], b[:, 3:]
    w, u = qa[:, :1], qa[:, 1:]
    t = 2.0 * torch.linalg.cross(u, b[:, :3])
    p = a[:, :3] + b[:, :3] + w * t + torch.linalg.cross(u, t)
    q = torch.cat(
        [
            w * qb[:, :1] - (u * qb[:, 1:]).sum(-1, keepdim=True),
            w * qb[:, 1:] + qb[:, :1] * u + torch.linalg.cross(u, qb[:, 1:]),
        ],
        -1,
    )
    return torch.cat([p, q], -1)


@register_env("SpacecraftHandling-v1", max_episode_steps=1000)
class SpacecraftHandlingEnv(SpacecraftStructureEnv):
    """
    **Task Description:**
    A modular spacecraft (0.5 m cube modules on an integer lattice, from a recon-task/1 file;
    default: the bundled 16-module ``default16``) floats in zero gravity. The walker5 arm stands
    with foot_a docked on a free face of it. It must dock foot_b on the grasp face of one module,
    carry the module out of its cell and dock it at the destination of one high-level ``Move``
    (default: the first move of the ``best`` plan). The structure's modules are kinematic (rigid,
    world-fixed). On the CPU backend the carried module is a dynamic rigid body of its type's mass
    and inertia (``assets/modules/module_masses.json``): kinematic, as part of the structure, until
    foot_b is on its grasp face (within ``DYNAMIC_LATCH_POS_TOL`` / ``LATCH_ANGLE_TOL``, any of its
    4 rolls); then a stiff spring drive latches it to foot_b at the relative pose measured at that
    moment, and the arm's PD controllers carry it. Once it rests within the success tolerance of
    its target, the docking error is recorded (``dock_pos_error`` / ``dock_angle_error``) and the
    module is fixed to the structure where it is (kinematic again, no snap). Its collision box is
    ``CARRIED_SHAPE_INSET_M`` smaller than the lattice cube and frictionless (play between flush
    neighbours). On ``physx_cuda`` no drive can be created after initialisation, so there the module
    is attached kinematically (set to foot_b's pose every substep) and snapped onto its target at
    the release. Collision groups: ``SpacecraftStructureEnv``. The latch state is not part of
    ``get_state()``. ``env.setup.joint_targets(dt)`` is a scripted
    solution (use it with ``control_mode="pd_joint_pos_vel"`` and ``velocities=True`` for the
    closest tracking; the agent's default mode is ``pd_joint_delta_pos``).

    **Randomizations:**
    - the arm starts at the handling path's retreat pose P1 (foot_b ``L`` out from the grasp
      face) plus Gaussian joint noise of std ``robot_init_qpos_noise`` (default 0.02 rad).

    **Success Conditions:**
    - the arm brought the carried module to rest within 2 mm (position) and 0.5 deg (rotation)
      of its target pose (measured before the module is fixed to the structure).

    **Backends:** ``sim_backend="physx_cpu"`` is the default. On ``physx_cuda`` (several envs)
    all bodies must exist before GPU initialisation: the modules, the goal marker and the arm are
    all built in ``_load_scene``/``_load_agent``, and the attach writes kinematic poses through the
    GPU buffers. The GPU path is untested (it was written on a machine without a GPU).

    **Free bus** (``bus="free"``, CPU): the structure is the free root of the arm's articulation
    (:mod:`maniskill_recon.sim.bus`) and the episode starts latched: the module is a link welded
    to foot_b at ``held`` (its pose in foot_b's frame; default the ideal latch of the setup's roll)
    and the arm starts at the grasp posture. Goal, grasp and rest are measured in the bus frame;
    the episode ends at the dock (the next one welds the module into the bus).
    """

    LATCH_POS_TOL = 5e-3
    LATCH_ANGLE_TOL = math.radians(2.0)
    #: The dynamic latch holds the module where foot_b meets it, so foot_b must be on the face: a
    #: latch taken short of it would press the module into its neighbours for the rest of the way.
    DYNAMIC_LATCH_POS_TOL = 5e-4
    #: The latch: a 6-DOF spring-damper drive between foot_b and the module (linear N/m, N s/m;
    #: angular N m/rad, N m s/rad), stiff enough to hold the heaviest module within a millimetre.
    LATCH_STIFFNESS, LATCH_DAMPING = 1.0e6, 2.0e4
    LATCH_ANGULAR_STIFFNESS, LATCH_ANGULAR_DAMPING = 1.0e6, 2.0e4
    #: The carried module counts as at rest (ready for the latch to the structure) below these.
    REST_SPEED = 2e-3
    REST_ANGULAR_SPEED = 0.01
    MAX_REWARD = 4.0

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "walker5",
        task: Task | str | os.PathLike[str] | None = None,
        move: Move | dict | None = None,
        base_face: tuple[int, int] | None = None,
        base_pose: np.ndarray | None = None,
        init_qpos: np.ndarray | None = None,
        setup: HandlingSetup | None = None,
        held: np.ndarray | None = None,
        robot_init_qpos_noise: float = 0.02,
        **kwargs: Any,
    ) -> None:
        self.task = resolve_task(task)
        if setup is not None:  # a carry chosen by the caller (one of ORACLE.setups)
            move = setup.move
        elif move is None:
            move = best_first_move(self.task)
        elif isinstance(move, dict):
            move = Move.from_dict(move)
        self.setup = ORACLE.plan(self.task.initial, move, base_face) if setup is None else setup
        if base_pose is not None:  # foot_a where a walk really left it, a hair off the face
            self.setup = self.setup.rebased(base_pose)
        free = kwargs.get("bus", "fixed") == "free"
        if free:  # the carry starts latched: the module welded to foot_b (ideally, by default)
            self.held = (
                self.setup.module_in_foot[self.setup.roll] if held is None else np.asarray(held, dtype=float)
            )
        start = self.setup.path.q_key[0] if free else self.setup.init_qpos
        self.init_qpos = start if init_qpos is None else np.asarray(init_qpos, dtype=float)
        self.base_pose, self.carried_index = self.setup.base_pose, self.setup.module_index
        # drives cannot be created after GPU initialisation: the GPU path attaches kinematically
        self.dynamic_payload = kwargs.get("sim_backend", "physx_cpu") in ("physx_cpu", "cpu")
        super().__init__(*args, robot_uids=robot_uids, robot_init_qpos_noise=robot_init_qpos_noise, **kwargs)

    def _view_points(self) -> np.ndarray:
        s = self.setup
        joints = joint_positions(s.path.q_key).reshape(-1, 3) @ s.base_pose[:3, :3].T + s.base_pose[:3, 3]
        return np.vstack([s.goal_pose[None, :3, 3], joints])

    # -- loading ------------------------------------------------------------------------------
    def _load_scene(self, options: dict) -> None:
        self._build_modules()
        held = self.modules[self.setup.module_index] is None  # a link of the arm (free bus)
        name = f"module_{self.setup.move.module}"
        self.carried = self.agent.robot.links_map[name] if held else self.modules[self.setup.module_index]
        s = self.setup
        self.goal_marker = self._ghost("goal_marker", [L / 2 * 1.01] * 3, s.goal_pose, (0.1, 0.9, 0.2, 0.3))
        self._goal = self._tensor(raw_pose(s.goal_pose))
        self._grasp_pos = self._tensor(s.grasp_frames[0, :3, 3])
        self._grasp_rot = self._tensor(s.grasp_frames[:, :3, :3])  # (4 rolls, 3, 3)
        self._module_in_foot = self._tensor(np.stack([raw_pose(T) for T in s.module_in_foot]))
        self._grasped = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._docked = torch.zeros_like(self._grasped)
        self._dock_pos_err = torch.full((self.num_envs,), torch.nan, device=self.device)
        self._dock_ang_err = torch.full_like(self._dock_pos_err, torch.nan)
        self._drive = None
        self._roll = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        with torch.device(self.device):
            b = len(env_idx)
            self._reset_structure_and_arm(b, self.init_qpos)
            self.goal_marker.set_pose(Pose.create(self._goal.repeat(b, 1)))
            if self.dynamic_payload and not self.free_bus:
                self._unlatch()
                self.carried._bodies[0].kinematic = True  # part of the structure until grasped
            self._grasped[env_idx] = self.free_bus  # a free bus's carry starts latched
            self._roll[env_idx] = self.setup.roll
            self._docked[env_idx] = False
            self._dock_pos_err[env_idx] = torch.nan
            self._dock_ang_err[env_idx] = torch.nan

    # -- grasp / carry ------------------------------------------------------------------------
    def _foot_errors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """foot_b's distance to the grasp face centre, its rotation error to the nearest of the
        4 rolls of the grasp frame, and that roll's index (each ``(B,)``)."""
        foot = self.agent.foot_b.pose
        foot = self.in_bus(foot)  # the grasp frames are structure frames
        dist = torch.linalg.norm(foot.p - self._grasp_pos, dim=-1)
        R = foot.to_transformation_matrix()[:, :3, :3]
        # trace(Rg^T R) per roll -> rotation angle; the smallest angle picks the roll.
        tr = torch.einsum("rij,bij->br", self._grasp_rot, R)
        angles = torch.arccos(torch.clamp((tr - 1.0) / 2.0, -1.0, 1.0))
        angle, roll = angles.min(dim=-1)
        return dist, angle, roll

    def _carry(self) -> None:
        """Kinematic payload only: put the latched module at foot_b's pose times the docked
        relative pose."""
        if self.dynamic_payload or not bool(self._grasped.any()):
            return
        attached = compose_raw_poses(self.agent.foot_b.pose.raw_pose, self._module_in_foot[self._roll])
        self.carried.set_pose(
            Pose.create(torch.where(self._grasped[:, None], attached, self.carried.pose.raw_pose))
        )

    def _latch(self) -> None:
        """Dynamic payload: the module becomes a free body, and a stiff drive holds it at its pose
        relative to foot_b *as measured now* (no jump onto an ideal pose)."""
        foot, body = self.agent.foot_b._bodies[0], self.carried._bodies[0]
        body.kinematic = False
        in_module = body.entity_pose.inv() * foot.entity_pose
        drive = self.scene.sub_scenes[0].create_drive(foot, sapien.Pose(), body, in_module)
        for set_axis in (drive.set_drive_property_x, drive.set_drive_property_y, drive.set_drive_property_z):
            set_axis(self.LATCH_STIFFNESS, self.LATCH_DAMPING)
        drive.set_drive_property_slerp(self.LATCH_ANGULAR_STIFFNESS, self.LATCH_ANGULAR_DAMPING)
        drive.set_drive_target(sapien.Pose())
        self._drive = drive

    def _unlatch(self) -> None:
        if self._drive is not None:
            self._drive.entity.remove_component(self._drive)
            self._drive = None

    def _release(self) -> None:
        """Dynamic payload: foot_b lets go and the module is latched to the structure where it is
        (kinematic from now on, at its measured pose: no snap). On a free bus the episode ends
        here: the next one welds the module into the bus at its measured pose."""
        if self.free_bus:
            return
        self._unlatch()
        body = self.carried._bodies[0]
        body.set_linear_velocity(np.zeros(3))
        body.set_angular_velocity(np.zeros(3))
        body.kinematic = True

    def _after_simulation_step(self) -> None:
        if self.dynamic_payload:
            return
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        self._carry()
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_rigid_dynamic_data()

    def _after_control_step(self) -> None:
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        dist, angle, roll = self._foot_errors()
        tol = self.DYNAMIC_LATCH_POS_TOL if self.dynamic_payload else self.LATCH_POS_TOL
        latch = ~self._grasped & ~self._docked & (dist < tol) & (angle < self.LATCH_ANGLE_TOL)
        latch &= not self.free_bus
        self._roll = torch.where(latch, roll, self._roll)
        self._grasped |= latch
        if self.dynamic_payload and not self.free_bus and bool(latch[0]):
            self._latch()
        self._carry()
        pos_err, ang_err = self._goal_errors()
        release = self._grasped & (pos_err <= self.SUCCESS_POS_TOL) & (ang_err <= self.SUCCESS_ANGLE_TOL)
        if self.dynamic_payload:
            # docked once the arm has brought the module within tolerance and it has come to rest
            v_rel, w_rel = self._carried_velocity_in_bus()
            v, w = torch.linalg.norm(v_rel, dim=-1), torch.linalg.norm(w_rel, dim=-1)
            release &= (v < self.REST_SPEED) & (w < self.REST_ANGULAR_SPEED)
        if bool(release.any()):
            # the docking error, measured before the latch to the structure (and any snap)
            self._dock_pos_err = torch.where(release, pos_err, self._dock_pos_err)
            self._dock_ang_err = torch.where(release, ang_err, self._dock_ang_err)
            self._grasped &= ~release
            self._docked |= release
            if self.dynamic_payload:
                self._release()
            else:
                cur = self.carried.pose.raw_pose
                self.carried.set_pose(Pose.create(torch.where(release[:, None], self._goal, cur)))
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_rigid_dynamic_data()

    def _carried_velocity_in_bus(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The carried module's linear and angular velocity relative to the structure (world
        axes): its own on a fixed bus; minus the free bus's rigid motion at its centre."""
        v, w = self.carried.linear_velocity, self.carried.angular_velocity
        if not self.free_bus:
            return v, w
        bus = self.agent.robot.links_map["bus"]
        T = bus.pose.to_transformation_matrix()
        com = (T[:, :3, :3] @ self._tensor(self.bus_body.com)[:, None])[..., 0] + T[:, :3, 3]
        w_bus = bus.angular_velocity
        return v - bus.linear_velocity - torch.linalg.cross(w_bus, self.carried.pose.p - com), w - w_bus

    def _goal_errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        pose = self.in_bus(self.carried.pose)
        goal = self._goal.expand(len(pose.p), 7)
        return torch.linalg.norm(pose.p - goal[:, :3], dim=-1), quat_angle(pose.q, goal[:, 3:])

    # -- task interface -----------------------------------------------------------------------
    def evaluate(self) -> dict[str, torch.Tensor]:
        pos_err, ang_err = self._goal_errors()
        foot_dist, foot_angle, _ = self._foot_errors()
        return dict(
            # docked: the arm brought the module within tolerance (measured before the latch to
            # the structure)
            success=self._docked.clone(),
            dock_pos_error=self._dock_pos_err.clone(),
            dock_angle_error=self._dock_ang_err.clone(),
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

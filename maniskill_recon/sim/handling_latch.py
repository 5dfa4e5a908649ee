"""The grasp, carry and dock of ``SpacecraftHandling-v1``: when foot_b latches the module, how the
module follows it, and when it docks.

After every control step (:meth:`HandlingLatch._after_control_step`) foot_b latches the module once
it is on the grasp face (within the latch tolerances, any of the face's 4 rolls), and the module
docks once it rests within the success tolerance of its target. How the module follows foot_b
depends on the backend ManiSkill resolved (``dynamic_payload``):

- CPU (``physx_cpu``): the module is a dynamic rigid body; at the latch it turns dynamic and a stiff
  spring drive holds it at its pose relative to foot_b *as measured then* (:meth:`_latch`); at the
  dock the drive is removed and the module becomes kinematic where it is (:meth:`_release`: no
  snap; on a free bus nothing happens: the episode ends there).
- GPU (``physx_cuda``): no drive can be created after GPU initialisation, so the module stays
  kinematic, set to foot_b's pose times the ideal relative pose of its roll after every physics
  substep while some env holds it (:meth:`_carry`; only link and rigid-body poses are fetched
  then), and it is snapped onto its target at the dock.

With one env on the CPU (``SINGLE_ENV_SHORTCUTS``) the latch and dock masks are first decided as
Python floats against the float32 tolerances: a step where nothing latches or docks, nearly all,
builds no mask tensors; and foot_b's and the module's errors are measured in one batch of tensor
operations (:meth:`HandlingLatch._errors_single`). The values are those of the tensor code
(``tests/test_handling_fast.py``, ``tests/test_demo_identity.py``).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.utils.structs import Pose

from maniskill_recon.sim.fast_reads import pose_of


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


def quat_angle_to(q1: torch.Tensor, q2: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """:func:`~maniskill_recon.sim.structure_env.quat_angle` of ``q1`` and ``q2``, ``q2`` given as
    ``(q2, q2[:, :1], q2[:, 1:])`` (views its caller keeps): the same operations in the same
    order, hence the same float32 values, with fewer tensor operations per control step."""
    q, w2, u2 = q2
    u1 = q1[:, 1:]
    w = torch.abs(torch.sum(q1 * q, dim=-1))
    v = q1[:, :1] * u2 - w2 * u1 - torch.linalg.cross(u1, u2)
    return 2.0 * torch.atan2(torch.linalg.norm(v, dim=-1), w)


@functools.cache
def f32(x: float) -> float:
    """``x`` rounded to float32: what a float32 tensor is compared with when compared with ``x``."""
    return float(np.float32(x))


class HandlingLatch:
    """Mixin of :class:`~maniskill_recon.sim.handling_env.SpacecraftHandlingEnv`: the latch to
    foot_b, the carry and the dock (its attributes are the env's, made in ``_load_scene`` and
    ``_initialize_episode``)."""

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
    SUCCESS_POS_TOL: float
    SUCCESS_ANGLE_TOL: float

    agent: Any
    scene: Any
    carried: Any
    bus_body: Any
    num_envs: int
    device: torch.device
    dynamic_payload: bool
    free_bus: bool
    gpu_sim_enabled: bool
    _single_cpu: bool
    _goal: torch.Tensor
    _grasp_pos: torch.Tensor
    _grasp_q: torch.Tensor
    _module_in_foot: torch.Tensor
    _latch_pose: torch.Tensor
    _grasped: torch.Tensor
    _docked: torch.Tensor
    _roll: torch.Tensor
    _dock_pos_err: torch.Tensor
    _dock_ang_err: torch.Tensor
    _drive: Any
    in_bus: Any
    _tensor: Any

    #: Kinematic payload: whether some env holds its module (set after each control step and
    #: each state restore), so a substep reads nothing from the GPU before the grasp or after
    #: the dock.
    _any_grasped = False
    #: The errors the last control step measured after its physics, for its own evaluate only.
    _step_errors: tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, torch.Tensor]] | None = None

    # -- errors -----------------------------------------------------------------------------------
    def _targets(self) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, tuple[torch.Tensor, ...]]:
        """What the errors compare with, as views (:func:`quat_angle_to`'s parts of the grasp
        frames' quaternions, the goal position, the goal quaternion's parts): made once per
        scene (the tensors are replaced only when the scene is rebuilt; an episode's values
        are written into them, and show through the views)."""
        cached = self.__dict__.get("_target_views")
        if cached is None or cached[0] is not self._grasp_q or cached[1] is not self._goal:
            grasp, goal = self._grasp_q.view(-1, 4), self._goal[:, 3:]
            views = ((grasp, grasp[:, :1], grasp[:, 1:]), self._goal[:, :3], (goal, goal[:, :1], goal[:, 1:]))
            cached = self._target_views = (self._grasp_q, self._goal, views)
        return cached[2]

    def _errors_single(self) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, torch.Tensor]]:
        """``(_foot_errors(), _goal_errors())`` of one env, in one batch of tensor operations (the
        4 roll rows of foot_b's angle and the module's row; the two distance rows): the same
        values, since every operation is elementwise or a reduction along a row, whatever the
        number of rows (``tests/test_demo_identity.py``)."""
        cached = self.__dict__.get("_merged_targets")
        if cached is None or cached[0] is not self._grasp_q or cached[1] is not self._goal:
            # the episode's targets side by side (copies: dropped when an episode writes new ones)
            q = torch.cat([self._grasp_q.view(-1, 4), self._goal[:, 3:]])
            cached = (
                self._grasp_q,
                self._goal,
                (q, q[:, :1], q[:, 1:]),
                torch.cat([self._grasp_pos, self._goal[:, :3]]),
            )
            self._merged_targets = cached
        _, _, q_to, p_to = cached
        foot = self.in_bus(pose_of(self.agent.foot_b))
        module = self.in_bus(pose_of(self.carried))
        dist = torch.linalg.norm(torch.cat([foot.p, module.p]) - p_to, dim=-1)
        angles = quat_angle_to(torch.cat([foot.q.expand(4, 4), module.q]), q_to)
        angle, roll = angles[:4].reshape(1, 4).min(dim=-1)
        return (dist[:1], angle, roll), (dist[1:], angles[4:])

    def _foot_errors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """foot_b's distance to the grasp face centre, its rotation error to the nearest of the
        4 rolls of the grasp frame, and that roll's index (each ``(B,)``)."""
        foot = self.in_bus(pose_of(self.agent.foot_b))  # the grasp frames are structure frames
        dist = torch.linalg.norm(foot.p - self._grasp_pos, dim=-1)
        b = len(dist)
        # the angle to each roll's frame (quaternions: no rotation matrices per step); one env's
        # quaternion is only broadcast to the 4 rows (the values of the copy the reshape makes)
        q = foot.q.expand(4, 4) if b == 1 else foot.q[:, None].expand(b, 4, 4).reshape(-1, 4)
        angles = quat_angle_to(q, self._targets()[0])
        angle, roll = angles.reshape(b, 4).min(dim=-1)
        return dist, angle, roll

    def _goal_errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The carried module's distance and rotation angle to its target (bus frame, ``(B,)``)."""
        pose = self.in_bus(pose_of(self.carried))
        _, goal_p, goal_q = self._targets()
        return torch.linalg.norm(pose.p - goal_p, dim=-1), quat_angle_to(pose.q, goal_q)

    def _carried_velocity_in_bus(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The carried module's linear and angular velocity relative to the structure (world
        axes): its own on a fixed bus; minus the free bus's rigid motion at its centre."""
        v, w = self.carried.linear_velocity, self.carried.angular_velocity
        if not self.free_bus:
            return v, w
        bus = self.agent.robot.links_map["bus"]
        T = pose_of(bus).to_transformation_matrix()
        com = (T[:, :3, :3] @ self._tensor(self.bus_body.com)[:, None])[..., 0] + T[:, :3, 3]
        w_bus = bus.angular_velocity
        return v - bus.linear_velocity - torch.linalg.cross(w_bus, pose_of(self.carried).p - com), w - w_bus

    # -- the payload ------------------------------------------------------------------------------
    def _carry(self) -> None:
        """Kinematic payload only: put the latched module at foot_b's pose times the docked
        relative pose."""
        if self.dynamic_payload or not bool(self._grasped.any()):
            return
        in_foot = self._module_in_foot[torch.arange(self.num_envs, device=self.device), self._roll]
        attached = compose_raw_poses(self.agent.foot_b.pose.raw_pose, in_foot)
        self.carried.set_pose(
            Pose.create(torch.where(self._grasped[:, None], attached, self.carried.pose.raw_pose))
        )

    def _latch(self, in_module: sapien.Pose | None = None) -> None:
        """Dynamic payload: the module becomes a free body, and a stiff drive holds it at its pose
        relative to foot_b *as measured now* (no jump onto an ideal pose), or at ``in_module``
        (foot_b's pose in the module's frame: a restored state's latch)."""
        foot, body = self.agent.foot_b._bodies[0], self.carried._bodies[0]
        body.kinematic = False
        if in_module is None:
            in_module = body.entity_pose.inv() * foot.entity_pose
        drive = self.scene.sub_scenes[0].create_drive(foot, sapien.Pose(), body, in_module)
        for set_axis in (drive.set_drive_property_x, drive.set_drive_property_y, drive.set_drive_property_z):
            set_axis(self.LATCH_STIFFNESS, self.LATCH_DAMPING)
        drive.set_drive_property_slerp(self.LATCH_ANGULAR_STIFFNESS, self.LATCH_ANGULAR_DAMPING)
        drive.set_drive_target(sapien.Pose())
        self._drive = drive
        self._latch_pose[0] = self._tensor(np.concatenate([in_module.p, in_module.q]))

    def _unlatch(self) -> None:
        """Dynamic payload: remove the latch drive, if there is one."""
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

    # -- ManiSkill's step hooks -------------------------------------------------------------------
    def _after_simulation_step(self) -> None:
        if self.dynamic_payload or not self._any_grasped:
            return
        if self.gpu_sim_enabled:
            # what _carry reads: foot_b's pose (link poses) and the module's (rigid bodies), not
            # the velocities, joint states and targets of a full fetch
            self.scene.px.gpu_fetch_articulation_link_pose()
            self.scene.px.gpu_fetch_rigid_dynamic_data()
        self._carry()
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_rigid_dynamic_data()

    def _after_control_step(self) -> None:
        self._step_errors = None
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()
        # one env on the CPU: the masks decided as Python floats first (module docstring), and
        # both errors measured at once (_carry moves nothing of a dynamic payload)
        single = self._single_cpu and self.dynamic_payload
        goal_errors: tuple[torch.Tensor, torch.Tensor] | None
        foot_errors, goal_errors = self._errors_single() if single else (self._foot_errors(), None)
        dist, angle, roll = foot_errors
        tol = self.DYNAMIC_LATCH_POS_TOL if self.dynamic_payload else self.LATCH_POS_TOL
        if single:  # one-element tensors: bool() and float() read them without indexing
            grasped = bool(self._grasped)
            may_latch = not (grasped or self.free_bus or bool(self._docked))
            may_latch = may_latch and float(dist) < f32(tol)
            may_latch = may_latch and float(angle) < f32(self.LATCH_ANGLE_TOL)
        if not single or may_latch:
            latch = ~self._grasped & ~self._docked & (dist < tol) & (angle < self.LATCH_ANGLE_TOL)
            latch &= not self.free_bus
            self._roll = torch.where(latch, roll, self._roll)
            self._grasped |= latch
            if self.dynamic_payload and not self.free_bus and bool(latch[0]):
                self._latch()
            grasped = single and bool(self._grasped[0])
        self._carry()
        if goal_errors is None:
            goal_errors = self._goal_errors()
        pos_err, ang_err = goal_errors
        if single:
            may_release = grasped and float(pos_err) <= f32(self.SUCCESS_POS_TOL)
            may_release = may_release and float(ang_err) <= f32(self.SUCCESS_ANGLE_TOL)
        if not single or may_release:
            release = self._grasped & (pos_err <= self.SUCCESS_POS_TOL) & (ang_err <= self.SUCCESS_ANGLE_TOL)
            if self.dynamic_payload and bool(release.any()):
                # docked once the arm has brought the module within tolerance and it has come
                # to rest (the velocities are read only where some env is within tolerance:
                # they decide nothing elsewhere)
                v_rel, w_rel = self._carried_velocity_in_bus()
                v, w = torch.linalg.norm(v_rel, dim=-1), torch.linalg.norm(w_rel, dim=-1)
                release &= (v < self.REST_SPEED) & (w < self.REST_ANGULAR_SPEED)
            if bool(release.any()):
                goal_errors = self._dock(release, pos_err, ang_err, goal_errors)
            self._any_grasped = bool(self._grasped.any())
        else:
            self._any_grasped = grasped
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_rigid_dynamic_data()
        elif goal_errors is not None:
            # for this step's evaluate (get_info follows at once): nothing moved since (a latch
            # or a release changes no pose); it takes them once, then computes its own
            self._step_errors = (foot_errors, goal_errors)

    def _dock(
        self,
        release: torch.Tensor,
        pos_err: torch.Tensor,
        ang_err: torch.Tensor,
        goal_errors: tuple[torch.Tensor, torch.Tensor],
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The envs of ``release`` dock: their docking error is recorded (measured before the
        latch to the structure, and any snap) and foot_b lets go. Returns the goal errors that
        still hold (None once a kinematic module was snapped onto its target)."""
        self._dock_pos_err = torch.where(release, pos_err, self._dock_pos_err)
        self._dock_ang_err = torch.where(release, ang_err, self._dock_ang_err)
        self._grasped &= ~release
        self._docked |= release
        if self.dynamic_payload:
            self._release()
            return goal_errors
        cur = self.carried.pose.raw_pose
        self.carried.set_pose(Pose.create(torch.where(release[:, None], self._goal, cur)))
        return None

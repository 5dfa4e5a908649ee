"""The grasp, carry and dock of ``SpacecraftHandling-v1``: when foot_b latches the module, how the
module follows it, and when it docks.

After every control step (:meth:`HandlingLatch._after_control_step`) foot_b latches the module once
it is on the grasp face (within the latch tolerances, any of the face's 4 rolls), and the module
docks once it rests within the success tolerance of its target. How the module follows foot_b is
the env's ``latch`` (``latch_mode``; ``"auto"``: ``"grasp"`` on ``physx_cpu``, ``"scene"`` on
``physx_cuda``):

- ``"grasp"`` (CPU): the module is kinematic while part of the structure; at the latch it turns
  dynamic and a stiff spring drive, created then, holds it at its pose relative to foot_b *as
  measured then* (:meth:`_latch`); at the dock the drive is removed and the module becomes
  kinematic where it is (:meth:`_release`: no snap; on a free bus nothing happens: the episode
  ends there). Every published physics number uses this mode.
- ``"scene"`` (the GPU's, also on the CPU): no drive can be created, nor a body turned kinematic,
  after GPU initialisation, so both latches exist from the start, one pair per env
  (:meth:`_build_latch_drives`): foot_b to the module, and the world to the module (the
  structure's latch). The module is a dynamic body throughout; a latch is switched on (its
  stiffness, and as its target the relative pose measured at that moment) or off (zero stiffness
  and damping). The structure's latch holds it before the grasp and from the dock on, foot_b's in
  between (:meth:`_switch_latches`). ``tests/test_scene_latch.py`` compares it with ``"grasp"``.
- ``"kinematic"`` (opt-in only; scripted, not simulated): the module stays kinematic, set to
  foot_b's pose times the ideal relative pose of its roll after every physics substep while some
  env holds it (:meth:`_carry`), and it is snapped onto its target at the dock.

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
from mani_skill.utils.structs.drive import Drive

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
    latch_mode: str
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
    _foot_latch: Any
    _structure_latch: Any
    _structure_target: torch.Tensor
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

    def _grab(self, latch: torch.Tensor) -> None:
        """Dynamic payload: foot_b latches the module in the envs of ``latch``."""
        if self.latch_mode == "scene":
            self._switch_latches(latch.nonzero().flatten().tolist(), held=True)
        elif bool(latch[0]):  # "grasp": the CPU's one env
            self._latch()

    def _release(self, release: torch.Tensor) -> None:
        """Dynamic payload: foot_b lets go in the envs of ``release`` and the module is latched to
        the structure where it is (no snap): ``"scene"``: the structure's latch at its measured
        pose; ``"grasp"``: kinematic from now on at its measured pose. On a free bus the episode
        ends here: the next one welds the module into the bus at its measured pose."""
        if self.free_bus:
            return
        if self.latch_mode == "scene":
            self._switch_latches(release.nonzero().flatten().tolist(), held=False)
            return
        self._unlatch()
        body = self.carried._bodies[0]
        body.set_linear_velocity(np.zeros(3))
        body.set_angular_velocity(np.zeros(3))
        body.kinematic = True

    # -- the scene's latches ("scene") --------------------------------------------------------
    def _build_latch_drives(self) -> None:
        """The two latches of every env, made with the scene (before GPU initialisation), both off.

        foot_b's: its frame on foot_b at the module's centre where the ideal latch holds it (the
        same point for every grasp face and roll), its frame on the module at the centre, so the
        spring acts between coincident points; the structure's: the world frame to the module's
        centre (the structure is world-fixed). Their targets are set when they are switched on."""
        centre = self._scene_setup.module_in_foot[0][:3, 3]
        self._foot_anchor = sapien.Pose(np.asarray(centre, dtype=float))
        foot = [link.entity for link in self.agent.foot_b._objs]
        bodies = [body.entity for body in self.carried._bodies]
        n, centre_frame = len(bodies), sapien.Pose()
        make = functools.partial(Drive.create_from_entities, self.scene)
        self._foot_latch = make(foot, self._foot_anchor, bodies, centre_frame)
        self._structure_latch = make([None] * n, sapien.Pose(), bodies, centre_frame)
        for drive in (self._foot_latch, self._structure_latch):
            for i in range(n):
                self._set_drive(drive._objs[i], None)

    def _set_drive(self, drive: Any, target: sapien.Pose | None) -> None:
        """One env's latch on at ``target`` (the child frame's pose in the parent frame), or off."""
        on = target is not None
        k, c = (self.LATCH_STIFFNESS, self.LATCH_DAMPING) if on else (0.0, 0.0)
        ka, ca = (self.LATCH_ANGULAR_STIFFNESS, self.LATCH_ANGULAR_DAMPING) if on else (0.0, 0.0)
        for set_axis in (drive.set_drive_property_x, drive.set_drive_property_y, drive.set_drive_property_z):
            set_axis(k, c)
        drive.set_drive_property_slerp(ka, ca)
        if target is not None:
            drive.set_drive_target(target)

    def _switch_latches(self, envs: list[int], held: bool, measure: bool = True) -> None:
        """In the envs ``envs``: foot_b's latch on and the structure's off (``held``), or the
        reverse. The latch switched on holds the module where it is now (``measure``: foot_b's
        pose in the module's frame into ``_latch_pose``, or the module's world pose into
        ``_structure_target``), or where those already say (an episode start, a restored state)."""
        if not envs:
            return
        if measure:
            idx = torch.tensor(envs, device=self.device)
            module = pose_of(self.carried)
            if held:
                self._latch_pose[idx] = (module.inv() * pose_of(self.agent.foot_b)).raw_pose[idx]
            else:
                self._structure_target[idx] = module.raw_pose[idx]
        anchor_inv = self._foot_anchor.inv()
        for i in envs:
            if held:
                raw = self._latch_pose[i].cpu().numpy().astype(float)
                # the module's centre frame in foot_b's anchor frame
                self._set_drive(self._foot_latch._objs[i], anchor_inv * sapien.Pose(raw[:3], raw[3:]).inv())
                self._set_drive(self._structure_latch._objs[i], None)
            else:
                raw = self._structure_target[i].cpu().numpy().astype(float)
                self._set_drive(self._foot_latch._objs[i], None)
                self._set_drive(self._structure_latch._objs[i], sapien.Pose(raw[:3], raw[3:]))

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
            if self.dynamic_payload and not self.free_bus and bool(latch.any()):
                self._grab(latch)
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
            self._release(release)
            return goal_errors
        cur = self.carried.pose.raw_pose
        self.carried.set_pose(Pose.create(torch.where(release[:, None], self._goal, cur)))
        return None

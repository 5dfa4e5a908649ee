"""``SpacecraftHandling-v1``: the walking arm carries one module to its next lattice pose.

The structure, the arm's mounting, collision groups and cameras come from
:class:`~maniskill_recon.sim.structure_env.SpacecraftStructureEnv` (lattice and face frames there).

The geometric set-up of an episode (where the arm stands, which face of the module it grasps, the
joint path) is solved in numpy by the memoised oracle (:func:`plan_handling`'s answers): drawn per
reset by :class:`~maniskill_recon.sim.randomization.HandlingSampler`, or given once (a fixed
episode); the environment only simulates it. Its full state: :mod:`.handling_state`; its reward:
:mod:`.reward`.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.utils.structs import Pose

from maniskill_recon import contacts
from maniskill_recon.kinematics import fk
from maniskill_recon.kinematics.constants import ARM_LENGTH_M
from maniskill_recon.model import Move, Task
from maniskill_recon.motion import joint_positions
from maniskill_recon.motion.handling import DOCK_WINDOW_M, HandlingSetup, L, pose_matrix
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.sim import reward as rewards
from maniskill_recon.sim.fast_reads import pose_of, raw_pose_of
from maniskill_recon.sim.handling_state import LatchState
from maniskill_recon.sim.randomization import HandlingSampler, TaskSpec, task_source
from maniskill_recon.sim.structure_env import (
    SpacecraftStructureEnv,
    module_under_face,
    quat_angle,
    raw_pose,
)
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


@functools.cache
def _f32(x: float) -> float:
    """``x`` rounded to float32: what a float32 tensor is compared with when compared with ``x``."""
    return float(np.float32(x))


class SpacecraftHandlingEnv(LatchState, SpacecraftStructureEnv):
    """
    **Task Description:**
    A modular spacecraft (0.5 m cube modules on an integer lattice) floats in zero gravity. The
    walker5 arm stands with foot_a docked on a free face of it. It must dock foot_b on the grasp
    face of one module, carry the module out of its cell and dock it at the destination of one
    high-level ``Move``. The structure's modules are kinematic (rigid, world-fixed). On the CPU
    backend the carried module is a dynamic rigid body of its type's mass and inertia
    (``assets/modules/module_masses.json``): kinematic, as part of the structure, until foot_b is
    on its grasp face (within ``DYNAMIC_LATCH_POS_TOL`` / ``LATCH_ANGLE_TOL``, any of its 4 rolls);
    then a stiff spring drive latches it to foot_b at the relative pose measured at that moment,
    and the arm's PD controllers carry it. Once it rests within the success tolerance of its
    target, the docking error is recorded (``dock_pos_error`` / ``dock_angle_error``) and the
    module is fixed to the structure where it is (kinematic again, no snap). Its collision box is
    ``CARRIED_SHAPE_INSET_M`` smaller than the lattice cube and frictionless (play between flush
    neighbours). On ``physx_cuda`` no drive can be created after initialisation, so there the
    module is attached kinematically (set to foot_b's pose every substep) and snapped onto its
    target at the release. Collision groups: ``SpacecraftStructureEnv``.
    ``env.unwrapped.scripted_actions()`` is the scripted solution of the episode (the handling
    path of ``env.unwrapped.setup``, in the env's control mode).

    **Randomizations** (``task``: a task spec of :mod:`maniskill_recon.sim.randomization`,
    default ``default16``; every reset, from its episode seed):
    - a structure of the task source (a task, a list, a folder, scrambles, random structures);
    - a random legal move the executable-planning oracle can carry out, and one of up to
      ``max_bases`` (default 2) arm bases it can do it from (the oracle's first ones);
    - the arm starts at the handling path's retreat pose P1 (foot_b ``L`` out from the grasp
      face) plus Gaussian joint noise of std ``robot_init_qpos_noise`` (default 0.02 rad).
    A fixed episode instead (``move``, ``base_face``, ``setup``, ``base_pose``, ``init_qpos``,
    ``module_poses`` or ``bus="free"`` given: what the plan executor builds) is the same at every
    reset. A new structure or carried module reconfigures the scene (a full reset); a partial
    reset draws a move of the loaded scene's carried module.

    **Success Conditions:**
    - the arm brought the carried module to rest within 2 mm (position) and 0.5 deg (rotation)
      of its target pose (measured before the module is fixed to the structure).

    **Fail Conditions** (randomised episodes, or ``check_fail=True``; CPU only: contacts of the
    last substep): an unexpected contact (:mod:`maniskill_recon.contacts`: an arm link on the
    structure or on itself, a foot on a module it does not stand on, the carried module on the
    structure away from its start and target cells), a joint at its limit, or the carried module
    farther from the base than the arm can hold it.

    **Backends:** ``sim_backend="physx_cpu"`` is the default; what is decided per backend is
    decided on the one ManiSkill resolved (``"auto"`` is the CPU with one env, the GPU with
    several). On ``physx_cuda`` (several envs) all bodies must exist before GPU initialisation:
    the modules, the goal marker and the arm are all built in ``_load_scene``/``_load_agent``.
    What a GPU run does and does not do:
    - the carried module is kinematic, set to foot_b's pose after every substep while some env
      holds it (only the link and rigid-body poses are fetched then; nothing before the grasp or
      after the dock), and snapped onto its target at the release: no payload dynamics;
    - one structure and one carried module per scene: every env of a full reset runs env 0's
      structure, with its own move of that module and its own base; the structure changes only
      at a full reset whose env 0 draws another one (a partial reset keeps it);
    - no contact test: ``check_fail=True`` (the default of randomised episodes) raises a
      one-line error; pass ``check_fail=False`` (then no ``fail`` is reported);
    - no free bus (``bus="free"`` raises);
    - untested: it was written on machines without a GPU (``tests/test_demo_speed.py`` checks
      the backend decisions on the CPU).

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
    MAX_REWARD = rewards.HANDLING_MAX_REWARD

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "walker5",
        task: TaskSpec | Task = None,
        move: Move | dict | None = None,
        base_face: tuple[int, int] | None = None,
        base_pose: np.ndarray | None = None,
        init_qpos: np.ndarray | None = None,
        setup: HandlingSetup | None = None,
        held: np.ndarray | None = None,
        robot_init_qpos_noise: float = 0.02,
        max_bases: int = 2,
        check_fail: bool | None = None,
        **kwargs: Any,
    ) -> None:
        fixed = any(v is not None for v in (move, base_face, base_pose, init_qpos, setup, held))
        fixed |= kwargs.get("bus", "fixed") == "free" or bool(kwargs.get("module_poses"))
        self.check_fail = (not fixed) if check_fail is None else check_fail
        self._explicit_qpos = None if init_qpos is None else np.asarray(init_qpos, dtype=float)
        if fixed:
            self._fixed_setup(task, move, base_face, base_pose, setup, held, kwargs.get("bus", "fixed"))
        else:
            self.sampler = HandlingSampler(task_source(task), max_bases)
        super().__init__(*args, robot_uids=robot_uids, robot_init_qpos_noise=robot_init_qpos_noise, **kwargs)

    @property
    def dynamic_payload(self) -> bool:  # type: ignore[override]
        """Whether the carried module is a dynamic body held by a drive: on the simulation
        backend ManiSkill resolved (``sim_backend="auto"`` included), CPU only, since drives
        cannot be created after GPU initialisation (the GPU path attaches kinematically)."""
        return self.backend.sim_backend == "physx_cpu"

    def _fixed_setup(
        self,
        task: Any,
        move: Move | dict | None,
        base_face: tuple[int, int] | None,
        base_pose: np.ndarray | None,
        setup: HandlingSetup | None,
        held: np.ndarray | None,
        bus: str,
    ) -> None:
        """The one episode of a fixed env (every reset the same)."""
        self.task = resolve_task(task)
        if setup is not None:  # a carry chosen by the caller (one of ORACLE.setups)
            move = setup.move
        elif move is None:
            move = best_first_move(self.task)
        elif isinstance(move, dict):
            move = Move.from_dict(move)
        chosen = ORACLE.plan(self.task.initial, move, base_face) if setup is None else setup
        if base_pose is not None:  # foot_a where a walk really left it, a hair off the face
            chosen = chosen.rebased(base_pose)
        if bus == "free":  # the carry starts latched: the module welded to foot_b (ideally, by default)
            self.held = chosen.module_in_foot[chosen.roll] if held is None else np.asarray(held, dtype=float)
        self._use_scene_episode((self.task, chosen))

    # -- episodes ---------------------------------------------------------------------------------
    def _draw(self, rng: np.random.Generator, scene: Any) -> tuple[Task, HandlingSetup]:
        if scene is None:
            return self.sampler.sample(rng)
        return self.sampler.sample(rng, task=scene[0], module=scene[1].move.module)

    def _scene_key(self, episode: tuple[Task, HandlingSetup]) -> Any:
        task, setup = episode
        return task.initial, setup.module_index

    def _use_scene_episode(self, episode: tuple[Task, HandlingSetup]) -> None:
        self.task, setup = episode
        self._scene_setup = setup
        self.base_pose, self.carried_index = setup.base_pose, setup.module_index

    @property
    def setup(self) -> HandlingSetup:
        """The carry env 0 runs now (its scripted solution: :meth:`scripted_actions`)."""
        return self._episodes.get(0, (None, self._scene_setup))[1]

    def _start_qpos(self, setup: HandlingSetup) -> np.ndarray:
        if self._explicit_qpos is not None:
            return self._explicit_qpos
        return setup.path.q_key[0] if self.free_bus else setup.init_qpos

    @property
    def init_qpos(self) -> np.ndarray:
        """Env 0's start posture (before the noise)."""
        return self._start_qpos(self.setup)

    def scripted_actions(self, env: int = 0) -> np.ndarray:
        """The scripted solution of env ``env``'s episode, one action a row, for the control mode
        (``pd_joint_pos`` targets, ``pd_joint_pos_vel`` targets and velocities; the closest
        tracking is ``pd_joint_pos_vel``)."""
        setup = self._episodes.get(env, (None, self._scene_setup))[1]
        mode = self.control_mode
        if mode not in ("pd_joint_pos", "pd_joint_pos_vel"):
            raise ValueError(f"the scripted solution is given in pd_joint_pos(_vel), not {mode!r}")
        return setup.joint_targets(1.0 / self.CONTROL_FREQ, velocities=mode == "pd_joint_pos_vel").astype(
            np.float32
        )

    def _view_points(self) -> np.ndarray:
        s = self._scene_setup
        joints = joint_positions(s.path.q_key).reshape(-1, 3) @ s.base_pose[:3, :3].T + s.base_pose[:3, 3]
        return np.vstack([s.goal_pose[None, :3, 3], joints])

    # -- loading ------------------------------------------------------------------------------
    def _load_scene(self, options: dict) -> None:
        self._build_modules()
        held = self.modules[self.carried_index] is None  # a link of the arm (free bus)
        s = self._scene_setup
        name = f"module_{s.move.module}"
        self.carried = self.agent.robot.links_map[name] if held else self.modules[self.carried_index]
        self.goal_marker = self._ghost("goal_marker", [L / 2 * 1.01] * 3, s.goal_pose, (0.1, 0.9, 0.2, 0.3))
        b = self.num_envs
        z = functools.partial(torch.zeros, device=self.device)
        self._goal, self._base_raw, self._latch_pose = z(b, 7), z(b, 7), z(b, 7)
        self._grasp_pos, self._grasp_q, self._module_in_foot = z(b, 3), z(b, 4, 4), z(b, 4, 7)
        self._scales = {k: z(b) for k in ("reach_d0", "reach_a0", "carry_d0", "carry_a0")}
        self._grasped = z(b, dtype=torch.bool)
        self._docked = torch.zeros_like(self._grasped)
        self._dock_pos_err = torch.full((b,), torch.nan, device=self.device)
        self._dock_ang_err = torch.full_like(self._dock_pos_err, torch.nan)
        self._drive = None
        self._roll = z(b, dtype=torch.long)
        self._stand_on = module_under_face(self.task.initial, s.base_pose)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        self._step_errors = None
        with torch.device(self.device):
            idx = env_idx.tolist()
            setups = [self._episodes.get(i, (None, self._scene_setup))[1] for i in idx]
            t = self._tensor
            self._goal[env_idx] = t(np.stack([raw_pose(s.goal_pose) for s in setups]))
            self._base_raw[env_idx] = t(np.stack([raw_pose(s.base_pose) for s in setups]))
            self._grasp_pos[env_idx] = t(np.stack([s.grasp_frames[0, :3, 3] for s in setups]))
            self._grasp_q[env_idx] = t(np.stack([[raw_pose(F)[3:] for F in s.grasp_frames] for s in setups]))
            self._module_in_foot[env_idx] = t(
                np.stack([[raw_pose(T) for T in s.module_in_foot] for s in setups])
            )
            q0 = np.stack([self._start_qpos(s) for s in setups])
            self._reset_structure_and_arm(len(idx), q0, None if self.free_bus else self._base_raw[env_idx])
            self.goal_marker.set_pose(Pose.create(self._goal[env_idx]))
            if self.dynamic_payload and not self.free_bus:
                self._unlatch()
                self.carried._bodies[0].kinematic = True  # part of the structure until grasped
            self._grasped[env_idx] = self.free_bus  # a free bus's carry starts latched
            self._any_grasped = bool(self._grasped.any())
            self._roll[env_idx] = t(np.array([s.roll for s in setups])).long()
            self._docked[env_idx] = False
            self._dock_pos_err[env_idx] = torch.nan
            self._dock_ang_err[env_idx] = torch.nan
            self._latch_pose[env_idx] = 0.0
            self._set_scales(env_idx, setups, q0)

    def _set_scales(self, env_idx: torch.Tensor, setups: list[HandlingSetup], q0: np.ndarray) -> None:
        """The reward's stage-start distances (:mod:`.reward`), from the episode's nominal start."""
        reach_d, carry_d, carry_a = [], [], []
        cfg = self.task.initial
        for s, q in zip(setups, q0, strict=True):
            foot = s.base_pose @ fk(q)
            reach_d.append(np.linalg.norm(foot[:3, 3] - s.grasp_frames[0, :3, 3]))
            i = s.module_index
            M = self.module_poses.get(cfg.ids[i], pose_matrix(cfg.cells[i], cfg.orientations[i]))
            carry_d.append(np.linalg.norm(M[:3, 3] - s.goal_pose[:3, 3]))
            c = (np.trace(M[:3, :3].T @ s.goal_pose[:3, :3]) - 1.0) / 2.0
            carry_a.append(math.acos(max(-1.0, min(1.0, c))))
        self._scales["reach_d0"][env_idx] = self._tensor(np.array(reach_d))
        self._scales["reach_a0"][env_idx] = 0.0  # foot_b starts aligned with its grasp frame
        self._scales["carry_d0"][env_idx] = self._tensor(np.array(carry_d))
        self._scales["carry_a0"][env_idx] = self._tensor(np.array(carry_a))

    # -- grasp / carry ------------------------------------------------------------------------
    def _foot_errors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """foot_b's distance to the grasp face centre, its rotation error to the nearest of the
        4 rolls of the grasp frame, and that roll's index (each ``(B,)``)."""
        foot = self.in_bus(pose_of(self.agent.foot_b))  # the grasp frames are structure frames
        dist = torch.linalg.norm(foot.p - self._grasp_pos, dim=-1)
        b = len(dist)
        # the angle to each roll's frame (quaternions: no rotation matrices per step)
        angles = quat_angle(foot.q[:, None].expand(b, 4, 4).reshape(-1, 4), self._grasp_q.reshape(-1, 4))
        angle, roll = angles.reshape(b, 4).min(dim=-1)
        return dist, angle, roll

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

    #: Kinematic payload: whether some env holds its module (set after each control step and
    #: each state restore), so a substep reads nothing from the GPU before the grasp or after
    #: the dock.
    _any_grasped = False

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
        # one env on the CPU: the masks' comparisons as Python floats against the float32
        # tolerances (what the tensor comparisons compute), so that a step where nothing latches
        # or docks, nearly all of them, builds no mask tensors
        single = self._single_cpu
        foot_errors = self._foot_errors()
        dist, angle, roll = foot_errors
        tol = self.DYNAMIC_LATCH_POS_TOL if self.dynamic_payload else self.LATCH_POS_TOL
        if single:
            grasped = bool(self._grasped[0])
            may_latch = not (grasped or self.free_bus or bool(self._docked[0]))
            may_latch = may_latch and float(dist[0]) < _f32(tol)
            may_latch = may_latch and float(angle[0]) < _f32(self.LATCH_ANGLE_TOL)
        if not single or may_latch:
            latch = ~self._grasped & ~self._docked & (dist < tol) & (angle < self.LATCH_ANGLE_TOL)
            latch &= not self.free_bus
            self._roll = torch.where(latch, roll, self._roll)
            self._grasped |= latch
            if self.dynamic_payload and not self.free_bus and bool(latch[0]):
                self._latch()
            grasped = single and bool(self._grasped[0])
        self._carry()
        goal_errors: tuple[torch.Tensor, torch.Tensor] | None = self._goal_errors()
        pos_err, ang_err = goal_errors
        if single:
            may_release = grasped and float(pos_err[0]) <= _f32(self.SUCCESS_POS_TOL)
            may_release = may_release and float(ang_err[0]) <= _f32(self.SUCCESS_ANGLE_TOL)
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

    def _goal_errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        pose = self.in_bus(pose_of(self.carried))
        return torch.linalg.norm(pose.p - self._goal[:, :3], dim=-1), quat_angle(pose.q, self._goal[:, 3:])

    # -- fail ---------------------------------------------------------------------------------
    def _unexpected_contact(self) -> torch.Tensor:
        """(B,) an unexpected contact in the last substep (CPU only: the GPU backend refuses
        ``check_fail``, :meth:`_check_backend`)."""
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
        return self.module_at if self.free_bus else None

    def _fail(self) -> torch.Tensor:
        """(B,) the fail conditions (see the class docstring)."""
        if self._single_cpu:
            return torch.tensor([self._fails_single()], device=self.device)
        far = torch.linalg.norm(pose_of(self.carried).p - self._base_raw[:, :3], dim=-1) > ARM_LENGTH_M + L
        return self._unexpected_contact() | self._joints_at_limit() | (far & ~self._docked)

    def _fails_single(self) -> bool:
        """:meth:`_fail` of one env on the CPU, its conditions tested in turn (each is a pure
        read) and compared as Python floats against the float32 threshold."""
        if bool(self._unexpected_contact()[0]) or self._joint_at_limit_single():
            return True
        if bool(self._docked[0]):
            return False
        dist = torch.linalg.norm(pose_of(self.carried).p - self._base_raw[:, :3], dim=-1)
        return float(dist[0]) > _f32(ARM_LENGTH_M + L)

    # -- task interface -----------------------------------------------------------------------
    #: The errors the last control step measured after its physics, for its own evaluate only.
    _step_errors: tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, torch.Tensor]] | None = None

    def evaluate(self) -> dict[str, torch.Tensor]:
        cached, self._step_errors = self._step_errors, None
        foot_errors, goal_errors = cached or (self._foot_errors(), self._goal_errors())
        pos_err, ang_err = goal_errors
        foot_dist, foot_angle, _ = foot_errors
        out = dict(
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
        if self.check_fail:
            out["fail"] = self._fail() & ~self._docked
        return out

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        obs = dict(
            foot_b_pose=pose_of(self.agent.foot_b).raw_pose,
            is_grasped=info["is_grasped"].float()[:, None],
            grasp_face_pos=self._grasp_pos.clone(),
            goal_pose=self._goal.clone(),
        )
        if self.obs_mode_struct.use_state:
            obs["module_pose"] = pose_of(self.carried).raw_pose
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        """Staged: reach, grasp, carry, dock (:func:`~maniskill_recon.sim.reward.handling_reward`)."""
        return rewards.handling_reward(info, self._scales)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs=obs, action=action, info=info) / self.MAX_REWARD

"""``SpacecraftHandling-v1``: the walking arm carries one module to its next lattice pose.

The structure, the arm's mounting, collision groups and cameras come from
:class:`~maniskill_recon.sim.structure_env.SpacecraftStructureEnv` (lattice and face frames there).
The task class keeps ManiSkill's hooks; the separate concerns live in their own modules:

- the episodes, drawn or fixed, and their scripted solution: :mod:`.handling_episode` (the
  geometry of a carry is solved in numpy by the memoised oracle, :func:`plan_handling`'s answers;
  the environment only simulates it);
- the latch to foot_b, the carry and the dock: :mod:`.handling_latch`;
- the fail conditions: :mod:`.handling_fail`;
- the full state (the latch in ``get_state_dict()``): :mod:`.handling_state`;
- the staged reward: :mod:`.reward`.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import torch
from mani_skill.utils.structs import Pose

from maniskill_recon.kinematics import fk
from maniskill_recon.model import Move, Task
from maniskill_recon.motion import joint_positions
from maniskill_recon.motion.handling import HandlingSetup, L, pose_matrix
from maniskill_recon.sim import reward as rewards
from maniskill_recon.sim.fast_reads import pose_of
from maniskill_recon.sim.handling_episode import HandlingEpisode
from maniskill_recon.sim.handling_fail import HandlingFail
from maniskill_recon.sim.handling_latch import HandlingLatch, compose_raw_poses
from maniskill_recon.sim.handling_state import LatchState
from maniskill_recon.sim.randomization import HandlingSampler, TaskSpec, task_source
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv, module_under_face, raw_pose

__all__ = ["LATCH_MODES", "SpacecraftHandlingEnv", "compose_raw_poses"]

#: The ``latch`` options (:mod:`.handling_latch`).
LATCH_MODES = ("auto", "grasp", "scene", "kinematic")


class SpacecraftHandlingEnv(LatchState, HandlingLatch, HandlingFail, HandlingEpisode, SpacecraftStructureEnv):
    """
    **Task Description:**
    A modular spacecraft (0.5 m cube modules on an integer lattice) floats in zero gravity. The
    walker5 arm stands with foot_a docked on a free face of it. It must dock foot_b on the grasp
    face of one module, carry the module out of its cell and dock it at the destination of one
    high-level ``Move``. The structure's modules are kinematic (rigid, world-fixed). The carried
    module is part of the structure until foot_b is on its grasp face (within
    ``DYNAMIC_LATCH_POS_TOL`` / ``LATCH_ANGLE_TOL``, any of its 4 rolls); then foot_b latches it
    and the arm's PD controllers carry it; once it rests within the success tolerance of its
    target, the docking error is recorded (``dock_pos_error`` / ``dock_angle_error``) and it is
    fixed to the structure again where it rests (:mod:`.handling_latch`: a dynamic body of its
    type's mass, ``assets/modules/module_masses.json``, held by a stiff drive; ``latch``:
    ``"grasp"``, the CPU's default, creates the drive at the grasp and makes the module kinematic
    at the dock; ``"scene"``, ``physx_cuda``'s, switches two drives made with the scene, foot_b's
    and the structure's; ``"kinematic"``, opt-in, attaches it kinematically and snaps it onto its
    target). Its collision box is
    ``CARRIED_SHAPE_INSET_M`` smaller than the lattice cube and frictionless (play between flush
    neighbours). Collision groups: ``SpacecraftStructureEnv``. ``env.unwrapped.scripted_actions()``
    is the scripted solution of the episode (the handling path of ``env.unwrapped.setup``, in the
    env's control mode).

    **Randomizations** (``task``: a task spec of :mod:`maniskill_recon.sim.randomization`,
    default ``default16``; every reset, from its episode seed):
    - a structure of the task source (a task, a list, a folder, scrambles, random structures);
    - a random legal move the executable-planning oracle can carry out, and one of up to
      ``max_bases`` (default 2) arm bases it can do it from (the oracle's first ones);
    - the arm starts at the handling path's retreat pose P1 (foot_b ``L`` out from the grasp
      face) plus Gaussian joint noise of std ``robot_init_qpos_noise`` (default 0.02 rad).
    A fixed episode instead (``move``, ``base_face``, ``setup``, ``base_pose``, ``init_qpos``,
    ``module_poses`` or ``bus="free"`` given: what the plan executor builds) is the same at every
    reset (:mod:`.handling_episode`). A new structure or carried module reconfigures the scene (a
    full reset); a partial reset draws a move of the loaded scene's carried module.

    **Success Conditions:**
    - the arm brought the carried module to rest within 2 mm (position) and 0.5 deg (rotation)
      of its target pose (measured before the module is fixed to the structure).

    **Fail Conditions** (randomised episodes, or ``check_fail=True``; CPU only:
    :mod:`.handling_fail`): an unexpected contact in the last substep, a joint at its limit, or
    the carried module farther from the base than the arm can hold it.

    **Backends:** ``sim_backend="physx_cpu"`` is the default; what is decided per backend is
    decided on the one ManiSkill resolved (``"auto"`` is the CPU with one env, the GPU with
    several). On ``physx_cuda`` (several envs) all bodies exist before GPU initialisation (built
    in ``_load_scene``/``_load_agent``), the latch drives included (``latch="scene"``, which the
    CPU runs the same way: ``tests/test_scene_latch.py``); one structure and one carried module
    per scene (every env of a full reset runs env 0's structure with its own move of that module
    and its own base; a partial reset keeps it); no contact test (``check_fail=True``, the default
    of randomised episodes, raises a one-line error: pass ``check_fail=False``, then no ``fail`` is
    reported); no free bus. Untested on a GPU: written on machines without one
    (``tests/test_demo_speed.py`` checks the backend decisions on the CPU;
    ``scripts/device_check.py`` is the check to run on one).

    **Free bus** (``bus="free"``, CPU): the structure is the free root of the arm's articulation
    (:mod:`maniskill_recon.sim.bus`) and the episode starts latched: the module is a link welded
    to foot_b at ``held`` (its pose in foot_b's frame; default the ideal latch of the setup's roll)
    and the arm starts at the grasp posture. Goal, grasp and rest are measured in the bus frame;
    the episode ends at the dock (the next one welds the module into the bus).
    """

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
        latch: str = "auto",
        **kwargs: Any,
    ) -> None:
        if latch not in LATCH_MODES:
            raise ValueError(f"latch must be one of {', '.join(LATCH_MODES)}, not {latch!r}")
        if latch == "scene" and kwargs.get("bus", "fixed") == "free":
            raise ValueError("latch='scene' needs bus='fixed' (a free bus's carry starts welded to foot_b)")
        self.latch = latch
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
    def latch_mode(self) -> str:
        """How the module follows foot_b (:mod:`.handling_latch`): ``latch``, ``"auto"`` resolved
        on the simulation backend ManiSkill resolved (``sim_backend="auto"`` included):
        ``"grasp"`` on ``physx_cpu``, ``"scene"`` on ``physx_cuda`` (no drive can be created
        after GPU initialisation)."""
        if self.latch != "auto":
            return self.latch
        return "grasp" if self.backend.sim_backend == "physx_cpu" else "scene"

    @property
    def dynamic_payload(self) -> bool:  # type: ignore[override]
        """Whether the carried module is a dynamic body held by a drive (every mode but
        ``"kinematic"``)."""
        return self.latch_mode != "kinematic"

    def _view_points(self) -> np.ndarray:
        s = self._scene_setup
        joints = joint_positions(s.path.q_key).reshape(-1, 3) @ s.base_pose[:3, :3].T + s.base_pose[:3, 3]
        return np.vstack([s.goal_pose[None, :3, 3], joints])

    # -- loading ------------------------------------------------------------------------------
    def _load_scene(self, options: dict) -> None:
        if self.latch_mode == "grasp" and self.backend.sim_backend != "physx_cpu":
            raise ValueError(
                "latch='grasp' creates its drive at the grasp, which physx_cuda does not allow: use 'scene'"
            )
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
        self._structure_target = z(b, 7)
        if self.latch_mode == "scene":
            self._build_latch_drives()
        self._roll = z(b, dtype=torch.long)
        self._stand_on = module_under_face(self.task.initial, s.base_pose)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        self._step_errors = None
        with torch.device(self.device):
            idx = env_idx.tolist()
            setups = [self._setup_of(i) for i in idx]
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
            if self.latch_mode == "scene":  # held by the structure's latch at its start pose
                self.carried.set_linear_velocity(torch.zeros(len(idx), 3))
                self.carried.set_angular_velocity(torch.zeros(len(idx), 3))
                self._structure_target[env_idx] = self._module_poses[self.carried_index]
                self._switch_latches(idx, held=False, measure=False)
            elif self.dynamic_payload and not self.free_bus:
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
        self.__dict__.pop("_merged_targets", None)  # the goal and grasp frames written above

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

    # -- task interface -----------------------------------------------------------------------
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

"""``SpacecraftWalkStep-v1``: one step of the walking arm, from face to face, in physics.

Walking is a chain of these episodes. foot_a is rooted on the base face; foot_b swings from where
it is docked to the next foothold. Then the roles swap: the next episode is rooted at the foothold
foot_b has just docked on (walker5 is symmetric, so the same URDF rooted at its other foot is the
same arm; :func:`maniskill_recon.sim.execute.reroot` gives its joint vector). The last swing before
a carry ends at the carry's start pose instead of on a face (``dock=False``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from mani_skill.utils.structs import Pose

from maniskill_recon import contacts
from maniskill_recon.kinematics import fk
from maniskill_recon.kinematics.constants import FOOT_PLATE_SIZE_M
from maniskill_recon.model import Task
from maniskill_recon.motion import joint_positions
from maniskill_recon.motion.handling import DOCK_WINDOW_M, L
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.swing_plan import plan_swing
from maniskill_recon.sim import reward as rewards
from maniskill_recon.sim.fast_reads import pose_of
from maniskill_recon.sim.randomization import TaskSpec, WalkSampler, WalkStep, dock_on, task_source
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv, module_under_face, quat_angle, raw_pose
from maniskill_recon.sim.task_setup import resolve_task


def default_step(task: Task) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A step for the default episode: foot_a on the lowest surface-map node with two neighbours
    between which foot_b can swing clear of the structure, foot_b docked on the first of them, the
    foothold the second (first collision-free IK branches): ``(base_pose, init_qpos, foothold)``."""
    smap = SurfaceMap.build(task.initial)
    cubes = np.asarray(task.initial.cells, dtype=float) * L
    for a in sorted(smap.graph):
        base = smap.foothold(a, 0)
        ends = [d for b in sorted(smap.graph[a]) if (d := dock_on(smap, cubes, base, b)) is not None]
        for (q0, _), (q1, pose) in zip(ends, ends[1:], strict=False):
            if plan_swing(base, q0, [(0, q1)], cubes, land=True)[0] == 0:  # a clean swing
                return base, q0, pose
    raise ValueError(f"no walking step on the structure of task {task.name!r}")


class SpacecraftWalkStepEnv(SpacecraftStructureEnv):
    """
    **Task Description:**
    A modular spacecraft floats in zero gravity (modules are kinematic). The walker5 arm stands
    with foot_a docked on a face (``base_pose``, a world face frame). It must bring foot_b to
    ``foothold`` (a world pose: a free face's frame, where foot_b docks, or with ``dock=False`` the
    start pose of a carry) without touching the structure: the links collide with the modules; the
    feet do not (their plates sit flush on faces by design). ``env.unwrapped.scripted_actions()``
    is the clear swing of the walk planner for the episode (randomised episodes; the plan
    executor sends its own swings to a fixed one).

    **Randomizations** (``task``: a task spec of :mod:`maniskill_recon.sim.randomization`,
    default ``default16``; every reset, from its episode seed):
    - a structure of the task source;
    - foot_a on a random free face, foot_b docked on one of its neighbouring faces, the foothold
      another of them, such that the walk planner's direct swing touches nothing;
    - Gaussian joint noise of std ``robot_init_qpos_noise`` (default 0.02 rad) on the start.
    ``base_pose``, ``init_qpos`` and ``foothold`` given make a fixed episode instead.

    **Success Conditions:**
    - foot_b within 2 mm (position) and 0.5 deg (rotation) of ``foothold``.

    **Fail Conditions** (randomised episodes, or ``check_fail=True``): an unexpected contact (a
    link on the structure or itself, a foot on a module other than the one it stands on, lifts
    from or lands on) or a joint at its limit. CPU only: on ``physx_cuda`` ``check_fail=True``
    (the default of randomised episodes) raises a one-line error; every env of a full reset
    runs env 0's structure (one structure per scene).
    """

    MAX_REWARD = rewards.WALK_MAX_REWARD

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "walker5",
        task: TaskSpec | Task = None,
        base_pose: np.ndarray | None = None,
        init_qpos: np.ndarray | None = None,
        foothold: np.ndarray | None = None,
        dock: bool = True,
        robot_init_qpos_noise: float = 0.02,
        check_fail: bool | None = None,
        **kwargs: Any,
    ) -> None:
        fixed = base_pose is not None or init_qpos is not None or foothold is not None
        fixed |= kwargs.get("bus", "fixed") == "free" or bool(kwargs.get("module_poses"))
        self.check_fail = (not fixed) if check_fail is None else check_fail
        self.dock = dock
        if fixed:
            task_obj = resolve_task(task)
            if base_pose is None or init_qpos is None or foothold is None:
                base_pose, init_qpos, foothold = default_step(task_obj)
            step = WalkStep(
                np.asarray(base_pose, dtype=float), np.asarray(init_qpos, dtype=float),
                np.asarray(foothold, dtype=float), None,
            )  # fmt: skip
            self._use_scene_episode((task_obj, step))
        else:
            self.sampler = WalkSampler(task_source(task))
        super().__init__(*args, robot_uids=robot_uids, robot_init_qpos_noise=robot_init_qpos_noise, **kwargs)

    # -- episodes ---------------------------------------------------------------------------------
    def _draw(self, rng: np.random.Generator, scene: Any) -> tuple[Task, WalkStep]:
        return self.sampler.sample(rng, task=None if scene is None else scene[0])

    def _scene_key(self, episode: tuple[Task, WalkStep]) -> Any:
        return episode[0].initial

    def _use_scene_episode(self, episode: tuple[Task, WalkStep]) -> None:
        self.task, self._scene_step = episode

    def _step_of(self, env: int) -> WalkStep:
        return self._episodes.get(env, (None, self._scene_step))[1]

    @property
    def base_pose(self) -> np.ndarray:  # type: ignore[override]
        """Env 0's foot_a frame (world)."""
        return self._step_of(0).base_pose

    @property
    def init_qpos(self) -> np.ndarray:
        """Env 0's start posture (before the noise)."""
        return self._step_of(0).init_qpos

    @property
    def foothold(self) -> np.ndarray:
        """Env 0's target frame for foot_b (world)."""
        return self._step_of(0).foothold

    def scripted_actions(self, env: int = 0) -> np.ndarray:
        """The walk planner's swing for env ``env`` (randomised episodes), one action a row, in
        ``pd_joint_pos`` or ``pd_joint_pos_vel``."""
        swing = self._step_of(env).swing
        if swing is None:
            raise ValueError("a fixed walking step has no scripted swing of its own (the executor sends one)")
        mode = self.control_mode
        if mode not in ("pd_joint_pos", "pd_joint_pos_vel"):
            raise ValueError(f"the scripted solution is given in pd_joint_pos(_vel), not {mode!r}")
        rows = swing.targets(1.0 / self.CONTROL_FREQ).astype(np.float32)
        return rows if mode == "pd_joint_pos_vel" else rows[:, :5]

    def _view_points(self) -> np.ndarray:
        st = self._scene_step
        joints = joint_positions(st.init_qpos) @ st.base_pose[:3, :3].T + st.base_pose[:3, 3]
        start = st.base_pose @ fk(st.init_qpos)
        return np.vstack([joints, start[None, :3, 3], st.foothold[None, :3, 3]])

    # -- loading ------------------------------------------------------------------------------
    def _load_scene(self, options: dict) -> None:
        self._build_modules()
        plate = [FOOT_PLATE_SIZE_M[0] / 2, FOOT_PLATE_SIZE_M[1] / 2, 0.005]
        st = self._scene_step
        self.foothold_marker = self._ghost("foothold_marker", plate, st.foothold, (0.1, 0.9, 0.2, 0.4))
        b = self.num_envs
        self._target = torch.zeros(b, 7, device=self.device)
        self._scales = {k: torch.zeros(b, device=self.device) for k in ("reach_d0", "reach_a0")}
        self._feet: dict[int, dict[str, set[str]]] = {}

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        with torch.device(self.device):
            idx = env_idx.tolist()
            steps = [self._step_of(i) for i in idx]
            t = self._tensor
            self._target[env_idx] = t(np.stack([raw_pose(st.foothold) for st in steps]))
            base = t(np.stack([raw_pose(st.base_pose) for st in steps]))
            q0 = np.stack([st.init_qpos for st in steps])
            self._reset_structure_and_arm(len(idx), q0, None if self.free_bus else base)
            self.foothold_marker.set_pose(Pose.create(self._target[env_idx]))
            d0, a0 = [], []
            cfg = self.task.initial
            for i, st in zip(idx, steps, strict=True):
                start = st.base_pose @ fk(st.init_qpos)
                d0.append(np.linalg.norm(start[:3, 3] - st.foothold[:3, 3]))
                c = (np.trace(start[:3, :3].T @ st.foothold[:3, :3]) - 1.0) / 2.0
                a0.append(float(np.arccos(np.clip(c, -1.0, 1.0))))
                on = {m for m in (module_under_face(cfg, start), module_under_face(cfg, st.foothold)) if m}
                self._feet[i] = {
                    "foot_a": {m for m in [module_under_face(cfg, st.base_pose)] if m},
                    "foot_b": on,
                }
            self._scales["reach_d0"][env_idx] = t(np.array(d0))
            self._scales["reach_a0"][env_idx] = t(np.array(a0))

    # -- task interface -----------------------------------------------------------------------
    def _errors(self) -> tuple[torch.Tensor, torch.Tensor]:
        foot = self.in_bus(pose_of(self.agent.foot_b))  # the foothold is a structure frame
        return torch.linalg.norm(foot.p - self._target[:, :3], dim=-1), quat_angle(
            foot.q, self._target[:, 3:]
        )

    def _unexpected_contact(self) -> torch.Tensor:
        """(B,) an unexpected contact in the last substep (CPU; env 0). foot_b may touch the
        modules it lifts from or lands on only within the docking window of those faces."""
        out = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        if self.gpu_sim_enabled or 0 not in self._feet:
            return out
        st = self._step_of(0)
        p = self.in_bus(pose_of(self.agent.foot_b)).p[0].cpu().numpy().astype(float)
        start = (st.base_pose @ fk(st.init_qpos))[:3, 3]
        docking = min(np.linalg.norm(p - start), np.linalg.norm(p - st.foothold[:3, 3])) <= DOCK_WINDOW_M
        feet = dict(self._feet[0]) if docking else {"foot_a": self._feet[0]["foot_a"]}
        found = contacts.step_contacts(self.scene, None, False, feet)
        out[0] = any(unexpected > 0.0 for _, unexpected in found.values())
        return out

    def evaluate(self) -> dict[str, torch.Tensor]:
        dist, angle = self._errors()
        success = (dist <= self.SUCCESS_POS_TOL) & (angle <= self.SUCCESS_ANGLE_TOL)
        out = dict(success=success, foot_to_target_dist=dist, foot_to_target_angle=angle)
        if self.check_fail:
            out["fail"] = (self._unexpected_contact() | self._joints_at_limit()) & ~success
        return out

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        return dict(foot_b_pose=self.agent.foot_b.pose.raw_pose, target_pose=self._target.clone())

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        """foot_b's progress to the foothold (:func:`~maniskill_recon.sim.reward.walk_reward`)."""
        return rewards.walk_reward(info, self._scales)

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs=obs, action=action, info=info) / self.MAX_REWARD

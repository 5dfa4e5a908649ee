"""Depth-based docking in SAPIEN: foot_b's camera sees the face it docks on, ICP corrects the dock.

The experiment docks foot_b on the grasp face of one carry (default: the first carry of the
``best`` plan of ``default16``, as ``SpacecraftHandling-v1`` builds it), with foot_a on the carry's
base face, in physics (``pd_joint_pos_vel`` tracking of Cartesian lines, the structure kinematic).

**Calibration error (what is injected).** The arm's *prior* of the target face, its pose in the
arm's own base frame (foot_a), is the true face frame composed with a rigid error ``delta`` at the
face centre: ``F_prior = F_true @ delta``, with exactly ``calib_pos_m`` of translation (uniformly
random direction) and exactly ``calib_rot_rad`` of rotation (uniformly random axis through the face
centre). It stands for everything that places the target in the arm's frame before it looks: a
miscalibrated base (foot_a's latch a hair off its face), the structure's model, the arm's
kinematic model. Separately, the camera's mount on foot_b (its extrinsics) is believed to be
``M_true @ epsilon`` (``mount_pos_m`` / ``mount_rot_rad``, the same construction): that error is
not removed by looking, it is what the correction is left with. Depth noise: ``DepthNoise``.

**One docking episode.** From the carry's start pose P1 (0.5 m out), foot_b moves along a straight
line to the *last approach pose*, ``approach_m`` out from the prior along its normal, and settles.
*Without correction* it then docks on the prior. *With correction* it looks ``looks`` times: it
renders the foot camera's depth, estimates the face pose by ICP from the current belief
(:mod:`maniskill_recon.perception`), places the face at ``fk(q_measured) @ M_believed @ T_cam_face``
(the arm's kinematic model and the believed mount), and, before another look, moves to the last
approach pose of that estimate; then it docks on the last estimate. An estimate that the
perception flags (out of view, not determined) is not used: the belief stays what it was. A
target pose a 5-DOF arm cannot reach exactly is reached as closely as its IK allows.

**Docking error** (the handling env's definition of foot_b on a face: the distance from foot_b's
frame to the face centre and the angle to the nearest of the face frame's 4 rolls), measured in
the simulation once foot_b has come to rest on its final target, before any latch (the env has no
latch). Within tolerance: ``SUCCESS_POS_TOL`` / ``SUCCESS_ANGLE_TOL`` (2 mm / 0.5 deg, a foot on
its foothold); latchable: the handling env's dynamic latch window (0.5 mm / 2 deg).
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from mani_skill.sensors.camera import CameraConfig

from maniskill_recon.kinematics import fk, ik
from maniskill_recon.model import Move, Task
from maniskill_recon.motion.handling import HandlingSetup, L, pose_matrix
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.motion.quintic import quintic, quintic_eval, sample_times
from maniskill_recon.motion.trajectory import follow_frame, interpolate_pose
from maniskill_recon.perception import (
    CV_IN_SAPIEN,
    DepthNoise,
    Intrinsics,
    depth_to_points,
    estimate_face_pose,
    pose_error,
    rigid_offset,
    structure_face_model,
)
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv, _mesh, sapien_pose
from maniskill_recon.sim.task_setup import best_first_move, resolve_task

CAMERA_UID = "foot_b_depth"
#: Out-of-plane slack (m, and unit-vector components) of the IK that seeds :func:`reach`.
REACH_TOL = 0.05
#: Damped least-squares steps of :func:`reach` from that seed.
REACH_ITERATIONS = 6
#: Control steps to rest before a look and after the dock (20 Hz).
SETTLE_STEPS, FINAL_SETTLE_STEPS = 10, 30
#: Shortest move, and the mean speed of the last centimetres (m/s).
MIN_MOVE_S, DOCK_SPEED_M_S = 1.0, 0.03
#: Modules whose centres lie within this of the face centre are part of the face's model.
NEAR_M = 0.9
#: The handling env's dynamic latch window (foot_b on the grasp face), kept for the report.
LATCH_POS_TOL, LATCH_ANGLE_TOL = 5e-4, math.radians(2.0)


@dataclass(frozen=True)
class FootCamera:
    """A depth camera on foot_b: its optical centre in foot_b's frame (on a short mast above the
    plate's corner: from there it sees past the plate the ring's outer corner, the face's edges
    and the gaps to the neighbours), looking along foot_b's -z (at the face), with a square image
    of ``width`` x ``height`` pixels and vertical field of view ``fov_rad``."""

    position_m: tuple[float, float, float] = (0.15, 0.15, 0.1)
    width: int = 128
    height: int = 128
    fov_rad: float = 1.6
    near_m: float = 0.005
    far_m: float = 1.0

    def pose_in_foot(self) -> np.ndarray:
        """The OpenCV camera frame in foot_b's frame (its z, the optical axis, is foot_b's -z)."""
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = self.position_m
        return T

    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_fov(self.width, self.height, self.fov_rad)


@dataclass(frozen=True)
class DockConfig:
    """One condition of the experiment (sizes of the injected errors, sensor noise, approach)."""

    calib_pos_m: float = 0.01
    calib_rot_rad: float = math.radians(2.0)
    mount_pos_m: float = 0.0
    mount_rot_rad: float = 0.0
    noise: DepthNoise = field(default_factory=DepthNoise)
    approach_m: float = 0.05
    looks: int = 2

    def __post_init__(self) -> None:
        for name in ("calib_pos_m", "calib_rot_rad", "mount_pos_m", "mount_rot_rad"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.01 <= self.approach_m <= 0.3:
            raise ValueError(f"approach_m must be in [0.01, 0.3] m, got {self.approach_m}")
        if self.looks < 1:
            raise ValueError(f"looks must be >= 1, got {self.looks}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class DepthDockEnv(SpacecraftStructureEnv):
    """The structure with walker5 on a carry's base face and a depth camera mounted on foot_b
    (``FootCamera``, built with the scene, before any GPU initialisation). No latch and no
    carried body: the episode is foot_b's dock on the grasp face, measured by the caller."""

    def __init__(
        self, *args: Any, task: Task, setup: HandlingSetup, foot_camera: FootCamera, **kwargs: Any
    ) -> None:
        self.task, self.setup, self.foot_camera = task, setup, foot_camera
        self.base_pose, self.init_qpos = setup.base_pose, setup.init_qpos
        kwargs.setdefault("reward_mode", "none")
        super().__init__(*args, robot_init_qpos_noise=0.0, **kwargs)

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        c = self.foot_camera
        # SAPIEN's camera entity looks along its x axis (y left, z up): the OpenCV frame turned back
        pose = sapien_pose(c.pose_in_foot() @ np.linalg.inv(CV_IN_SAPIEN))
        return [
            CameraConfig(
                CAMERA_UID, pose=pose, width=c.width, height=c.height, fov=c.fov_rad, near=c.near_m,
                far=c.far_m, mount=self.agent.foot_b, shader_pack="default",
            )
        ]  # fmt: skip

    def _load_scene(self, options: dict) -> None:
        self._build_modules()

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        with torch.device(self.device):
            self._reset_structure_and_arm(len(env_idx), self.init_qpos)

    def evaluate(self) -> dict[str, torch.Tensor]:
        return {}

    def depth(self) -> np.ndarray:
        """``(H, W)`` the foot camera's depth now (m along the optical axis, 0: no return), from
        the renderer's float position buffer (the int16 millimetre ``depth`` observation would
        quantise it)."""
        self.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        cam = self._sensors[CAMERA_UID]
        cam.capture()
        pos = cam.get_obs(
            rgb=False, depth=False, position=True, segmentation=False, apply_texture_transforms=False
        )
        return np.maximum(-pos["Position"][0, ..., 2].cpu().numpy().astype(float), 0.0)

    def foot_b_in_foot_a(self) -> np.ndarray:
        """foot_b's pose in foot_a's frame as simulated (ground truth, 4x4)."""
        a = self.agent.foot_a.pose.to_transformation_matrix()[0].numpy().astype(float)
        b = self.agent.foot_b.pose.to_transformation_matrix()[0].numpy().astype(float)
        return np.linalg.inv(a) @ b

    def qpos(self) -> np.ndarray:
        return self.agent.robot.get_qpos()[0].numpy().astype(float)


def reach(T: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Joints putting foot_b as near ``T`` (foot_a frame) as the 5-DOF arm can: a perturbed 6-DOF
    target is reachable only up to one direction. The IK branch nearest ``q_ref`` (dropping up
    to :data:`REACH_TOL` out of the arm's plane) seeds a damped least-squares fit of the pose
    (:func:`~maniskill_recon.motion.trajectory.follow_frame`: metres and radians); an
    exactly reachable ``T`` is met exactly. ``ValueError`` where no branch is near."""
    sols = ik(T, tol=REACH_TOL)
    if len(sols) == 0:
        raise ValueError("docking pose out of the arm's reach")
    q = sols[int(np.argmin(np.linalg.norm(sols - q_ref, axis=1)))]
    return follow_frame(q[None], np.asarray(T) @ np.linalg.inv(fk(q)), iterations=REACH_ITERATIONS)[0]


def line_targets(q0: np.ndarray, T1: np.ndarray, duration: float, dt: float) -> np.ndarray:
    """``pd_joint_pos_vel`` rows ``(N, 10)`` moving foot_b on the straight line from ``fk(q0)`` to
    ``T1`` (geodesic in rotation) with a quintic time scaling: at rest at both ends."""
    t = sample_times(duration, dt)
    s = quintic_eval(quintic(0.0, 1.0, duration), t)[0]
    T0 = fk(q0)
    q = np.empty((len(t), 5))
    prev = np.asarray(q0, dtype=float)
    for k, x in enumerate(s):
        prev = q[k] = reach(interpolate_pose(T0, T1, float(x)), prev)
    qd = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
    qd[0] = qd[-1] = 0.0
    return np.hstack([q, qd])


def hold(q: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` rows holding ``q`` at rest."""
    return np.tile(np.concatenate([q, np.zeros(5)]), (steps, 1))


def out_along_normal(F: np.ndarray, d: float) -> np.ndarray:
    """The foot pose ``d`` out from the face frame ``F`` along its normal."""
    T = np.array(F, dtype=float)
    T[:3, 3] += d * T[:3, 2]
    return T


class DepthDockExperiment:
    """The docking experiment on one carry's grasp face: one env, any number of episodes."""

    def __init__(
        self, task: Task | str | None = None, move: Move | None = None, camera: FootCamera | None = None
    ) -> None:
        """``task`` (default ``default16``); ``move``: the carry whose grasp face foot_b docks on
        (default the first move of the ``best`` plan, planned here)."""
        os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))  # SAPIEN wants one
        self.task = resolve_task(task)
        move = best_first_move(self.task) if move is None else move
        self.setup = ORACLE.plan(self.task.initial, move, None)
        self.camera = camera or FootCamera()
        self.K = self.camera.intrinsics()
        s, cfg = self.setup, self.task.initial
        #: the true face frame in foot_a's frame (what a perfect dock puts foot_b at)
        self.F_true = np.linalg.inv(s.base_pose) @ s.grasp_frames[s.roll]
        # the known geometry around the face: the module and its neighbours, seen from the face
        world_to_face = np.linalg.inv(s.grasp_frames[s.roll])
        self.model = structure_face_model(
            [
                (_mesh(t), world_to_face @ pose_matrix(c, o))
                for t, c, o in zip(cfg.types, cfg.cells, cfg.orientations, strict=True)
                if np.linalg.norm(np.asarray(c, dtype=float) * L - s.grasp_frames[s.roll][:3, 3]) < NEAR_M
            ]
        )
        self.env = DepthDockEnv(
            task=self.task, setup=s, foot_camera=self.camera, control_mode="pd_joint_pos_vel",
            obs_mode="none", render_backend="cpu",
        )  # fmt: skip
        self.dt = 1.0 / self.env.CONTROL_FREQ

    def close(self) -> None:
        self.env.close()

    def _play(self, rows: np.ndarray) -> None:
        for a in rows.astype(np.float32):
            self.env.step(a)

    def _move(self, T: np.ndarray, duration: float) -> np.ndarray:
        """Move foot_b to ``T`` (from the last command) and rest; returns the joints commanded."""
        rows = line_targets(self._q_cmd, T, duration, self.dt)
        self._play(np.vstack([rows, hold(rows[-1, :5], SETTLE_STEPS)]))
        self._q_cmd = rows[-1, :5]
        return self._q_cmd

    def _look(
        self,
        F_belief: np.ndarray,
        M_believed: np.ndarray,
        rng: np.random.Generator,
        cfg: DockConfig,
        seed: int,
    ) -> dict[str, Any]:
        """One depth look from where foot_b rests: the estimate and its error against the truth."""
        B = fk(self.env.qpos())  # where the arm's kinematic model puts foot_b
        depth = cfg.noise.apply(self.env.depth(), rng)
        pts = depth_to_points(depth, self.K, max_depth=self.camera.far_m)
        guess = np.linalg.inv(B @ M_believed) @ F_belief
        est = estimate_face_pose(pts, self.model, guess, seed=seed)
        F_est = B @ M_believed @ est.T_cam_face
        pos, ang = pose_error(F_est, self.F_true)
        height = float((self.env.foot_b_in_foot_a()[:3, 3] - self.F_true[:3, 3]) @ self.F_true[:3, 2])
        return dict(
            F=F_est, ok=est.ok, reason=est.reason, height_mm=height * 1e3, points=est.points,
            inliers=est.inliers, est_pos_error_mm=pos * 1e3, est_angle_error_deg=math.degrees(ang),
            std_pos_mm=est.std_pos_m * 1e3, std_angle_deg=math.degrees(est.std_rot_rad),
        )  # fmt: skip

    def run(self, cfg: DockConfig, seed: int, correct: bool) -> dict[str, Any]:
        """One docking episode (see the module docstring); the same ``seed`` draws the same
        calibration errors with and without ``correct``."""
        errors = np.random.default_rng([seed, 0])
        delta = rigid_offset(cfg.calib_pos_m, cfg.calib_rot_rad, errors)
        epsilon = rigid_offset(cfg.mount_pos_m, cfg.mount_rot_rad, errors)
        M_believed = self.camera.pose_in_foot() @ epsilon
        sensor = np.random.default_rng([seed, 1])
        self.env.reset(seed=seed)
        self._q_cmd = self.env.qpos()
        F_belief = self.F_true @ delta
        start = fk(self._q_cmd)
        far = float(np.linalg.norm(start[:3, 3] - out_along_normal(F_belief, cfg.approach_m)[:3, 3]))
        self._move(
            out_along_normal(F_belief, cfg.approach_m), max(MIN_MOVE_S, self.setup.durations[0] * far / L)
        )
        looks: list[dict[str, Any]] = []
        short = max(MIN_MOVE_S, cfg.approach_m / DOCK_SPEED_M_S)
        if correct:
            for k in range(cfg.looks):
                look = self._look(F_belief, M_believed, sensor, cfg, seed * 100 + k)
                F_est = look.pop("F")
                if look["ok"]:  # a flagged estimate is not used: the belief stays
                    F_belief = F_est
                looks.append(look)
                if k + 1 < cfg.looks:
                    self._move(out_along_normal(F_belief, cfg.approach_m), MIN_MOVE_S)
        q_final = self._move(F_belief, short)
        self._play(hold(q_final, FINAL_SETTLE_STEPS - SETTLE_STEPS))
        foot = self.env.foot_b_in_foot_a()
        pos, ang = pose_error(foot, self.F_true)
        target_pos, target_ang = pose_error(fk(q_final), self.F_true)
        tol_pos, tol_ang = SpacecraftStructureEnv.SUCCESS_POS_TOL, SpacecraftStructureEnv.SUCCESS_ANGLE_TOL
        return dict(
            seed=seed,
            correct=correct,
            looks=looks,
            estimate_used=bool(looks) and any(lk["ok"] for lk in looks),
            target_pos_error_mm=target_pos * 1e3,
            target_angle_error_deg=math.degrees(target_ang),
            dock_pos_error_mm=pos * 1e3,
            dock_angle_error_deg=math.degrees(ang),
            within_tolerance=bool(pos <= tol_pos and ang <= tol_ang),
            latchable=bool(pos < LATCH_POS_TOL and ang < LATCH_ANGLE_TOL),
        )

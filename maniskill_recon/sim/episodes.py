"""One simulated episode of a plan's execution: a carry or a walking swing, tracked and measured.

:func:`run_carry` plays one ``SpacecraftHandling-v1`` episode, :func:`swing_runner` gives
:func:`~maniskill_recon.motion.walking.walk` its ``run`` (one ``SpacecraftWalkStep-v1`` episode
per swing). Both start from a given :class:`~maniskill_recon.motion.walking.ArmState` (perturbed
by a :class:`Perturbation`), connect it to the planned trajectory (:func:`connected`) and
:func:`~maniskill_recon.sim.tracking.track` it (joint tracking, foot_b's deviation from its planned
path, every contact by class; :mod:`maniskill_recon.sim.tracking`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import maniskill_recon.sim  # noqa: F401  (registers walker5 and the two task envs)
from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk
from maniskill_recon.kinematics.constants import JOINT_VELOCITY_RAD_S
from maniskill_recon.model import Configuration, Task
from maniskill_recon.motion.handling import DOCK_WINDOW_M, PLATE_CORNERS, HandlingSetup, L, pose_matrix
from maniskill_recon.motion.quintic import quintic, quintic_eval, sample_times
from maniskill_recon.motion.swing_plan import Swing, WalkError
from maniskill_recon.motion.walking import ArmState, Run
from maniskill_recon.render.recorder import Recorder
from maniskill_recon.sim.bus import BusTracker
from maniskill_recon.sim.fast_reads import pose_of
from maniskill_recon.sim.fine_align import align as fine_align
from maniskill_recon.sim.fine_align import estimated_pose, join_tracks, latched_in_foot
from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv
from maniskill_recon.sim.tracking import module_under, motion_error, track

ENV_ID, WALK_ENV_ID = "SpacecraftHandling-v1", "SpacecraftWalkStep-v1"


class Perturbation:
    """Gaussian joint noise (std ``init_noise`` rad) on the start of every episode, each episode
    with its own seed drawn from ``seed``: the robustness runs (``--seed``, ``--init-noise``)."""

    def __init__(self, seed: int = 0, init_noise: float = 0.0) -> None:
        if init_noise < 0.0:
            raise ValueError(f"init_noise must be >= 0, got {init_noise}")
        self.seed, self.init_noise, self.episodes = seed, init_noise, 0

    def next_seed(self) -> int:
        self.episodes += 1
        return self.seed * 100_000 + self.episodes

    def start(
        self, q: np.ndarray, allowed: Callable[[np.ndarray], bool] | None = None
    ) -> tuple[np.ndarray, int]:
        """The next episode's start joints (``q`` plus the noise, within the limits) and seed.
        ``allowed``: whether a start is physically possible; where the noise gives one that is
        not (a foot that stands on a face pushed into its module), the noise is halved until it
        is (at most 6 times, then none): PhysX would otherwise start by shoving the plate out."""
        seed = self.next_seed()
        q = np.asarray(q, dtype=float)
        if self.init_noise == 0.0:
            return q, seed
        lo, hi = np.asarray(JOINT_LIMITS_RAD).T
        noise = np.random.default_rng(seed).normal(0.0, self.init_noise, 5)
        for _ in range(7):
            start = np.clip(q + noise, lo, hi)
            if allowed is None or allowed(start):
                return start, seed
            noise = noise / 2.0
        return q, seed


_NO_NOISE = Perturbation()
#: How far a perturbed start may put a foot plate into the face it stands on.
START_PENETRATION_M = 5e-4
#: Shortest move from an episode's start state onto its planned trajectory (:func:`connected`).
CONNECT_MIN_S = 0.25


def connected(q0: np.ndarray, targets: np.ndarray, dt: float) -> np.ndarray:
    """``targets`` (``pd_joint_pos_vel`` rows) preceded by a quintic from ``q0``, where the episode
    starts (the measured, perhaps perturbed, state), to their first posture: the arm follows a
    trajectory planned from where it is, so a start off the plan is no deviation from the path."""
    first = targets[0, :5].astype(float)
    if np.abs(q0 - first).max() <= 1e-9:
        return targets
    T = max(CONNECT_MIN_S, 1.2 * 1.875 * float(np.max(np.abs(first - q0) / np.asarray(JOINT_VELOCITY_RAD_S))))
    q, qd, _ = quintic_eval(quintic(q0, first, T), sample_times(T, dt)[1:])
    return np.vstack([np.hstack([q, qd]), targets])


def make_env(env_id: str, render: bool | None = None, **kwargs: Any) -> gym.Env:
    """An episode's env; ``render``: with ManiSkill's own render camera (an execution's video is
    drawn from recorded states instead: :mod:`maniskill_recon.render`)."""
    return gym.make(
        env_id,
        robot_init_qpos_noise=0.0,  # the perturbation is applied (and planned from) here
        control_mode="pd_joint_pos_vel",
        obs_mode="none",
        # an execution reads the info (success, errors), never a reward: none is computed
        reward_mode=kwargs.pop("reward_mode", "none"),
        render_mode="rgb_array" if render else None,
        render_backend="cpu",
        **kwargs,
    )


def run_carry(
    task: Task,
    config: Configuration,
    setup: HandlingSetup,
    recorder: Recorder | None = None,
    perturb: Perturbation = _NO_NOISE,
    state: ArmState | None = None,
    poses: dict[int, np.ndarray] | None = None,
    bus: BusTracker | None = None,
    believed: np.ndarray | None = None,
    align: bool = True,
) -> dict[str, Any]:
    """One physical handling episode from ``state`` (default: at rest at the carry's start pose)
    with the modules at ``poses`` (default: their lattice poses); returns its measurements and
    the modules' final poses (in the bus frame). On a free bus (``bus.free``) the carry is two
    episodes: the approach onto the grasp face (a walk step; the module is part of the bus), then,
    latched where foot_b measured it, the carry with the module welded to foot_b (momentum is
    conserved only within one articulation: no drive between bodies is used).

    On the fixed bus the arm also estimates the module from its encoders
    (:mod:`.fine_align`): ``believed`` is where the arm believes the module is before the carry
    (its own estimate where it left it; default its lattice pose in ``config``), and
    ``estimated_pose`` in the result where it estimates it at the end (None without a latch).
    When the scripted carry ends without a dock, the module is fine-aligned on that estimate
    (``align``; ``fine_alignment`` in the result says what each round corrected)."""
    bus = bus or BusTracker()
    q0, seed = perturb.start(setup.init_qpos if state is None else state.q)
    dt = 1.0 / SpacecraftStructureEnv.CONTROL_FREQ
    targets = connected(q0, setup.joint_targets(dt, velocities=True), dt)
    sub = Task(task.name, config, task.target)
    carried = f"module_{setup.move.module}"
    feet = {"foot_a": {module_under(config, setup.base_pose)}}
    qd0 = None if state is None else state.qd
    approach = None
    if bus.free:
        n = len(targets) - len(setup.joint_targets(dt)) + setup.latch_step(dt)
        grasp = setup.grasp_frames[setup.roll]
        env = make_env(
            WALK_ENV_ID, None, task=sub, base_pose=setup.base_pose, init_qpos=q0, init_qvel=qd0,
            foothold=grasp, dock=True, module_poses=poses, **bus.env_kwargs(),
        )  # fmt: skip
        try:
            u = env.unwrapped
            env.reset(seed=seed)
            if recorder is not None:
                recorder.begin(u, "carry", bus.pose)

            def on_face(env_u: Any) -> tuple[str | None, bool, dict[str, set[str]]]:
                p = env_u.in_bus(pose_of(env_u.agent.foot_b)).p[0].numpy()
                near = {carried} if float(np.linalg.norm(p - grasp[:3, 3])) <= DOCK_WINDOW_M else set()
                return None, False, {**feet, "foot_b": near}

            approach = track(env, targets[:n], recorder, on_face, until_success=False)
            F = u.in_bus(u.agent.foot_b.pose).to_transformation_matrix()[0].numpy().astype(float)
        finally:
            env.close()
        bus.advance(approach)
        M = (poses or {}).get(setup.move.module, pose_matrix(*_cell_of(config, setup.move.module)))
        held = np.linalg.inv(F) @ M  # the latch: where foot_b measured the module
        off = float(np.linalg.norm(F[:3, 3] - grasp[:3, 3]))
        if off > SpacecraftHandlingEnv.DYNAMIC_LATCH_POS_TOL:
            approach["latch_error"] = f"foot_b {off * 1e3:.2f} mm off the grasp face at the latch"
        q0, qd0, targets = approach["q_end"], approach["qd_end"], targets[n:]
    env = make_env(
        ENV_ID, None, task=sub, setup=setup, base_pose=setup.base_pose, init_qpos=q0, init_qvel=qd0,
        module_poses=poses, **(dict(bus.env_kwargs(), held=held) if bus.free else {}),
    )  # fmt: skip
    try:
        u = env.unwrapped
        env.reset(seed=seed)
        assert (u.setup.base, u.setup.grasp_face, u.setup.roll) == (setup.base, setup.grasp_face, setup.roll)
        if recorder is not None:
            recorder.begin(u, "carry", bus.pose)
        # the module's start (on a free bus held already: where it was in the bus) and its goal
        start = M[:3, 3] if approach is not None else u.in_bus(u.carried.pose).p[0].numpy().astype(float)
        ends = (start, setup.goal_pose[:3, 3])

        def context(env_u: Any) -> tuple[str | None, bool, dict[str, set[str]]]:
            p = env_u.in_bus(pose_of(env_u.carried)).p[0].numpy()
            # on the retreat or dock line (a slide along the neighbours' faces), with the window
            return carried, min(float(np.linalg.norm(p - e)) for e in ends) <= L + DOCK_WINDOW_M, feet

        res = track(env, targets, recorder, context)
        latch_q, in_foot = res.pop("latch_q", None), None
        if latch_q is not None and not bus.free:
            known = pose_matrix(*_cell_of(config, setup.move.module)) if believed is None else believed
            in_foot = latched_in_foot(setup.base_pose, latch_q, known)
            if align and not bool(res["info"]["is_docked"][0]):

                def play(rows: np.ndarray) -> dict[str, Any]:
                    return track(env, rows, recorder, context)

                def failed(r: dict[str, Any]) -> bool:
                    return motion_error(r) is not None

                res = fine_align(res, setup.base_pose, in_foot, setup.goal_pose, dt, play, failed)
        info = res.pop("info")
        res.pop("steps")
        res["estimated_pose"] = (
            None if in_foot is None else estimated_pose(setup.base_pose, res["q_end"], in_foot)
        )
        poses_end = u.structure_poses()
    finally:
        env.close()
    bus.advance(res)
    if approach is not None:
        res = _joined(approach, res)
    return dict(
        res,
        docked=bool(info["is_docked"][0]) and bool(info["success"][0]) and "latch_error" not in res,
        dock_pos_error_mm=float(info["dock_pos_error"][0]) * 1e3,
        dock_angle_error_deg=math.degrees(float(info["dock_angle_error"][0])),
        module_pos_error_m=float(info["module_to_goal_dist"][0]),
        module_angle_error_deg=math.degrees(float(info["module_to_goal_angle"][0])),
        poses=poses_end,
    )


def _cell_of(config: Configuration, module: int) -> tuple[tuple[int, int, int], int]:
    n = config.ids.index(module)
    return config.cells[n], config.orientations[n]


def _joined(first: dict[str, Any], second: dict[str, Any]) -> dict[str, Any]:
    """One carry's measurements from its two episodes on a free bus (the second's end state)."""
    summed = ("sim_time_s", "foot_b_path_m", "joint_travel_rad", "unexpected_contact_steps")
    maxed = (
        "max_tracking_error_rad",
        "max_path_deviation_mm",
        "momentum_drift",
        "momentum_ratio",
        "peak_link_momentum",
        "peak_body_momentum",
        "body_momentum_ratio",
    )
    return join_tracks(first, second, summed, maxed, ("latch_error",))


def swing_runner(
    task: Task,
    config: Configuration,
    recorder: Recorder | None = None,
    perturb: Perturbation = _NO_NOISE,
    poses: dict[int, np.ndarray] | None = None,
    bus: BusTracker | None = None,
) -> Run:
    """``walking.walk``'s ``run``: one ``SpacecraftWalkStep-v1`` episode per swing, from the given
    state, with the modules at ``poses``; a foot that ends off its foothold (2 mm / 0.5 deg)
    raises :class:`WalkError`."""

    tracker = bus or BusTracker()

    def run(state: ArmState, swing: Swing, target: np.ndarray, dock: bool) -> dict[str, Any]:
        root = state.root
        on_face = root @ fk(state.q)  # foot_b stands on this face at the swing's start

        def outside(q: np.ndarray) -> bool:
            plate = (root @ fk(q) @ PLATE_CORNERS[PLATE_CORNERS[:, 2] == 0.0].T)[:3].T
            return bool(((plate - on_face[:3, 3]) @ on_face[:3, 2] >= -START_PENETRATION_M).all())

        q0, seed = perturb.start(state.q, outside)
        env = make_env(
            WALK_ENV_ID,
            None,
            task=Task(task.name, config, task.target),
            base_pose=root,
            init_qpos=q0,
            init_qvel=state.qd,
            foothold=target,
            dock=dock,
            module_poses=poses,
            **tracker.env_kwargs(),
        )
        try:
            u = env.unwrapped
            env.reset(seed=seed)
            if recorder is not None:
                recorder.begin(u, "walk", tracker.pose)
            start = root @ fk(state.q)
            stand, lift_from = module_under(config, root), module_under(config, start)
            land_on = module_under(config, target) if dock else None

            def context(env_u: Any) -> tuple[str | None, bool, dict[str, set[str]]]:
                p = env_u.in_bus(pose_of(env_u.agent.foot_b)).p[0].numpy()
                near = {
                    m
                    for m, T in ((lift_from, start), (land_on, target))
                    if m is not None and float(np.linalg.norm(p - T[:3, 3])) <= DOCK_WINDOW_M
                }
                return None, False, {"foot_a": {stand}, "foot_b": near}

            # the whole swing and its settling; the next episode starts from the state it ends in
            dt = 1.0 / u.CONTROL_FREQ
            res = track(env, connected(q0, swing.targets(dt), dt), recorder, context, until_success=False)
        finally:
            env.close()
        tracker.advance(res)
        info = res.pop("info")
        res.update(
            foot_pos_error_m=float(info["foot_to_target_dist"][0]),
            foot_angle_error_deg=math.degrees(float(info["foot_to_target_angle"][0])),
        )
        why = motion_error(res)
        if why is not None:
            a, b, r = (np.round(T[:3, 3], 3).tolist() for T in (start, target, root))
            raise WalkError(f"{why}; foot_b's swing {a} -> {b} m, foot_a at {r} m")
        if not bool(info["success"][0]):
            raise WalkError(
                f"foot_b ended {res['foot_pos_error_m'] * 1e3:.2f} mm, "
                f"{res['foot_angle_error_deg']:.2f} deg off its {'foothold' if dock else 'carry start'}"
            )
        if recorder is not None:
            recorder.end(landed=dock)
        return res

    return run

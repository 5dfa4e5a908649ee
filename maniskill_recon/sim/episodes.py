"""One simulated episode of a plan's execution: a carry or a walking swing, tracked and measured.

:func:`run_carry` plays one ``SpacecraftHandling-v1`` episode, :func:`swing_runner` gives
:func:`~maniskill_recon.motion.walking.walk` its ``run`` (one ``SpacecraftWalkStep-v1`` episode
per swing). Both start from a given :class:`~maniskill_recon.motion.walking.ArmState` (perturbed
by a :class:`Perturbation`), connect it to the planned trajectory (:func:`connected`) and
:func:`track` it: joint tracking, foot_b's deviation from its planned path, every contact by class.
:func:`motion_error` says why a tracked motion fails its move.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import maniskill_recon.sim  # noqa: F401  (registers walker5 and the two task envs)
from maniskill_recon import contacts
from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk, fk_batch
from maniskill_recon.kinematics.constants import JOINT_VELOCITY_RAD_S
from maniskill_recon.model import Configuration, Task
from maniskill_recon.motion.collision import point_segment_distance
from maniskill_recon.motion.handling import DOCK_WINDOW_M, PLATE_CORNERS, HandlingSetup, L, pose_matrix
from maniskill_recon.motion.surface_map import PLANNING_CLEARANCE_M
from maniskill_recon.motion.trajectory import _sample_times, quintic, quintic_eval
from maniskill_recon.motion.walking import ArmState, Run, Swing, WalkError
from maniskill_recon.render.recorder import Recorder
from maniskill_recon.sim.bus import BusTracker
from maniskill_recon.sim.fast_reads import MatrixMemo, pose_of, raw_pose_of
from maniskill_recon.sim.fine_align import align as fine_align
from maniskill_recon.sim.fine_align import estimated_pose, join_tracks, latched_in_foot
from maniskill_recon.sim.handling_env import SpacecraftHandlingEnv
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv

ENV_ID, WALK_ENV_ID = "SpacecraftHandling-v1", "SpacecraftWalkStep-v1"
#: A tracked motion fails its move when foot_b leaves its planned path by more than the planner's
#: clearance (the margin every planned path keeps from the structure).
PATH_TOL_MM = PLANNING_CLEARANCE_M * 1e3


def module_under(config: Configuration, face: np.ndarray) -> str | None:
    """Name of the module whose face the foot frame ``face`` (4x4, world) sits on, if any."""
    cell = tuple(int(v) for v in np.round((face[:3, 3] - face[:3, 2] * (L / 2)) / L))
    n = config.occupant().get(cell)
    return None if n is None else f"module_{config.ids[n]}"


#: ``context(env) -> (carried name, carried window, feet_on)`` for :func:`step_contacts`.
Context = Callable[[Any], tuple[str | None, bool, dict[str, set[str]]]]


def track(
    env: gym.Env,
    targets: np.ndarray,
    recorder: Recorder | None,
    context: Context,
    until_success: bool = True,
) -> dict[str, Any]:
    """Send ``targets`` (``pd_joint_pos_vel`` rows) until they end (or, ``until_success``, the
    episode terminates); measure joint tracking, foot_b's deviation from its planned path (the
    forward kinematics of the targets), every contact by class and foot_b's path length; on a
    handling env whose latch closes during them, ``latch_q``: the measured joints at that step.
    ``recorder`` (optional) is told of every step (it keeps the states a video needs)."""
    u = env.unwrapped
    track = deviation = foot_path = 0.0
    tally = contacts.new_tally()
    steps = 0
    # foot_b's path in foot_a's frame: the same on a fixed structure, and on a free one the path
    # relative to the structure (foot_a is welded to it)
    planned = fk_batch(targets[:, :5].astype(float))[:, :3, 3]
    moving = np.linalg.norm(planned[1:] - planned[:-1], axis=1) > 1e-12  # the path's segments
    foot_b_in_foot_a = _FootReader(u)
    foot = foot_b_in_foot_a()
    module_at = u.module_at if u.free_bus else None
    momentum = _Momentum() if u.free_bus else None
    info: dict = {}
    first: dict[str, Any] | None = None  # the first unexpected contact, to name it in a failure
    # the joints when the latch reports it closed (the step it turns from open to closed)
    latched: bool | None = None
    latch_q: np.ndarray | None = None
    for steps, a in enumerate(targets.astype(np.float32), start=1):
        _, _, terminated, _, info = env.step(a)
        q = u.agent.robot.get_qpos()[0].numpy()
        track = max(track, float(np.abs(q - a[:5]).max()))
        if "is_grasped" in info:
            now = bool(info["is_grasped"][0])
            if now and latched is False:
                latch_q = q.astype(float)
            latched = now
        hits: list[dict[str, Any]] | None = [] if first is None else None
        contacts.add(
            tally, contacts.step_contacts(u.scene, *context(u), module_at=module_at, unexpected=hits)
        )
        if hits:
            first = dict(max(hits, key=lambda h: h["depth_mm"]), step=steps, of_steps=len(targets))
        p = foot_b_in_foot_a()
        deviation = max(deviation, _path_distance(p, planned, steps - 1, moving))
        foot_path, foot = foot_path + float(np.linalg.norm(p - foot)), p
        if momentum is not None:
            momentum.add(*u.momentum_check())
        if recorder is not None:
            recorder.step(u)
        if until_success and bool(terminated[0]):
            break
    bus = dict(
        bus_pose=u.bus_pose().to_transformation_matrix()[0].numpy().astype(float).tolist(),
        bus_twist=u.bus_twist_now().tolist(),
    )
    if momentum is not None:
        bus.update(momentum.summary())
    return dict(
        bus,
        steps=steps,
        sim_time_s=steps / u.CONTROL_FREQ,
        max_tracking_error_rad=track,
        max_path_deviation_mm=deviation * 1e3,
        contacts=tally,
        unexpected_contact_steps=contacts.unexpected_steps(tally),
        **({} if first is None else {"first_unexpected_contact": first}),
        **({} if latch_q is None else {"latch_q": latch_q}),
        foot_b_path_m=foot_path,
        joint_travel_rad=float(np.abs(np.diff(targets[:steps, :5], axis=0)).sum()),
        q_end=u.agent.robot.get_qpos()[0].numpy().astype(float),
        qd_end=u.agent.robot.get_qvel()[0].numpy().astype(float),
        info=info,
    )


class _FootReader:
    """foot_b's position in foot_a's frame now (env 0), read straight from the bodies; foot_a's
    transform is recomputed only when foot_a moved (never, on a world-fixed structure)."""

    def __init__(self, u: Any) -> None:
        self.foot_a, self.foot_b, self.matrix = u.agent.foot_a, u.agent.foot_b, MatrixMemo()

    def __call__(self) -> np.ndarray:
        a = self.matrix(raw_pose_of(self.foot_a))
        b = raw_pose_of(self.foot_b)[:3].astype(float)
        return a[:3, :3].T @ (b - a[:3, 3])


class _Momentum:
    """Total linear momentum over an episode: its drift from the first step (internal forces
    only: it should not move) against the arm's largest link momentum (``momentum_ratio``) and
    against the largest momentum of any one body but the bus (``body_momentum_ratio``: a held
    module's, in a carry, is some 30 times any link's; PhysX's float32 velocities of a body
    that heavy are what the drift of a carry is made of)."""

    def __init__(self) -> None:
        self.first: np.ndarray | None = None
        self.last = np.zeros(3)
        self.drift = self.peak = self.body_peak = 0.0

    def add(self, total: np.ndarray, peak: float, body_peak: float | None = None) -> None:
        if self.first is None:
            self.first = total
        self.last = total
        self.drift = max(self.drift, float(np.linalg.norm(total - self.first)))
        self.peak = max(self.peak, peak)
        self.body_peak = max(self.body_peak, peak if body_peak is None else body_peak)

    def summary(self) -> dict[str, Any]:
        return dict(
            momentum_first=None if self.first is None else self.first.tolist(),
            momentum_last=self.last.tolist(),
            momentum_drift=self.drift,
            peak_link_momentum=self.peak,
            momentum_ratio=self.drift / self.peak if self.peak > 0 else 0.0,
            peak_body_momentum=self.body_peak,
            body_momentum_ratio=self.drift / self.body_peak if self.body_peak > 0 else 0.0,
        )


#: Planned samples either side of the current one searched for the nearest point of the path.
PATH_WINDOW = 40


def _path_distance(p: np.ndarray, path: np.ndarray, k: int, moving: np.ndarray | None = None) -> float:
    """Distance from ``p`` to the planned polyline ``path`` (``(N, 3)``) near sample ``k``: how far
    the foot is off its path (a lag along the path is no deviation from it). ``moving``: which of
    the path's ``N - 1`` segments have a length (computed here when not given; a tracked path
    gives it once for all its steps)."""
    lo, hi = max(0, k - PATH_WINDOW), min(len(path), k + PATH_WINDOW + 1)
    a, b = path[lo : hi - 1], path[lo + 1 : hi]
    if len(a) == 0:
        return float(np.linalg.norm(p - path[k]))
    moving = np.linalg.norm(b - a, axis=1) > 1e-12 if moving is None else moving[lo : hi - 1]
    d = [np.linalg.norm(path[lo:hi] - p, axis=1).min()]
    if moving.any():
        d.append(point_segment_distance(p, a[moving], b[moving]).min())
    return float(min(d))


def motion_error(res: dict[str, Any]) -> str | None:
    """Why a tracked motion fails its move: an unexpected contact, or foot_b farther from its
    planned path than the planner's clearance."""
    if res["unexpected_contact_steps"] > 0:
        hit = {c: int(t["steps"]) for c, t in res["contacts"].items() if t["steps"]}
        out = "unexpected contact: " + ", ".join(f"contacts.{c} in {n} steps" for c, n in hit.items())
        first = res.get("first_unexpected_contact")
        if first is not None:
            out += (
                f" (first: {' / '.join(first['bodies'])}, {first['depth_mm']:.1f} mm deep, "
                f"step {first['step']} of {first['of_steps']}, at {np.round(first['point'], 3).tolist()} m)"
            )
        return out
    if res["max_path_deviation_mm"] > PATH_TOL_MM:
        return (
            f"tracking: foot_b left its planned path by {res['max_path_deviation_mm']:.1f} mm "
            f"(the planner's clearance is {PATH_TOL_MM:.0f} mm)"
        )
    return None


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
    q, qd, _ = quintic_eval(quintic(q0, first, T), _sample_times(T, dt)[1:])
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

"""Play a reconfiguration plan in SAPIEN: walk, grasp, carry, dock, release, move after move.

The carries are always simulated; the walks are simulated with the default
``walking="physical"`` and only planned (not played in physics) with ``"kinematic"``
(``report["walking"]`` says which):

* **Carries.** Each move runs in its own ``SpacecraftHandling-v1`` episode built on the current
  configuration, rooted at the base face chosen by
  :func:`~maniskill_recon.motion.feasibility.executable`: PhysX simulates the arm under
  ``pd_joint_pos_vel`` control tracking the scripted handling trajectory (approach, latch,
  retreat, swing, dock) and carrying the module, a dynamic body held by a spring latch; the env
  latches and releases it. Joint tracking, foot_b's distance from its planned path, every contact
  by class (:mod:`maniskill_recon.contacts`) and the docking error before the release are measured
  in the simulation. A move fails on any unexpected contact, on a path deviation beyond the
  planner's 1 cm clearance (:data:`PATH_TOL_MM`), or when the module does not dock.
* **Walking** (physical mode). Between carries the arm walks along the surface map's A* footholds
  (:mod:`maniskill_recon.motion.walking` plans each swing: lift, quintic swing, lower, free of the arm
  model's collisions with the structure and itself; a step with no such swing is detoured around,
  and when no detour helps the run stops before the arm moves). Every swing is one
  ``SpacecraftWalkStep-v1`` episode rooted at the foot that stands, PD-tracking the swing; a foot
  that ends more than 2 mm / 0.5 deg off its foothold stops the run. Then the role swap: the next
  episode is rooted at the foot that just docked (the same URDF: walker5 is symmetric), at the joint
  vector :func:`~maniskill_recon.motion.walking.reroot` gives. A last swing brings the free foot to
  the carry's start pose.
* **One continuous state.** Every episode starts from the measured end state of the one before:
  the joints and joint rates (carried through a role swap as the same relative motion), the root
  where the foot that stands really is (the swap happens where foot_b landed, a few micrometres
  off the face; the next steps and the carry are planned from there, by the nearest poses the
  5-DOF arm reaches: :meth:`~maniskill_recon.motion.handling.HandlingSetup.rebased`), and every
  module where its carry docked it. Nothing is re-placed on its lattice pose between episodes;
  ``base_offset_mm`` / ``base_offset_deg`` give how far each carry's root was off its face. With
  ``walking="kinematic"`` the walks are not simulated: each carry then starts at rest at its
  planned start, on its face (the modules still stay where they docked).

The arm starts on the first move's base face at that carry's start pose. A move that the arm
cannot do (illegal, or not executable from a walkable base) stops the run before anything moves,
with its reason; the modules stay exactly where they were. A carry that does not dock in the
simulation also stops the run (the other modules are untouched; the carried one is reported where
the simulation left it). The report JSON is written atomically.
"""

from __future__ import annotations

import gc
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import maniskill_recon.sim  # noqa: F401  (registers walker5 and the two task envs)
from maniskill_recon import contacts
from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk, fk_batch
from maniskill_recon.kinematics.constants import JOINT_VELOCITY_RAD_S
from maniskill_recon.model import Configuration, Plan, Task
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.model.orientation import ROTATION_MATRICES
from maniskill_recon.motion.collision import point_segment_distance
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.handling import DOCK_WINDOW_M, HandlingSetup, L, pose_matrix
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.motion.surface_map import PLANNING_CLEARANCE_M, SurfaceMap
from maniskill_recon.motion.trajectory import _sample_times, quintic, quintic_eval
from maniskill_recon.motion.walking import (
    ArmState,
    Run,
    Swing,
    WalkError,
    account,
    new_stats,
    plan_swing,
    walk,
)
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv

ENV_ID, WALK_ENV_ID = "SpacecraftHandling-v1", "SpacecraftWalkStep-v1"
POS_TOL_M = SpacecraftStructureEnv.SUCCESS_POS_TOL
ANGLE_TOL_DEG = math.degrees(SpacecraftStructureEnv.SUCCESS_ANGLE_TOL)
#: A tracked motion fails its move when foot_b leaves its planned path by more than the planner's
#: clearance (the margin every planned path keeps from the structure).
PATH_TOL_MM = PLANNING_CLEARANCE_M * 1e3
#: Render every this many control steps (20 Hz -> 4 video frames per simulated second).
VIDEO_EVERY = 5


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The rotation angle between ``Ra`` and ``Rb``: ``|Ra - Rb|_F = 2 sqrt(2) sin(angle / 2)``,
    well conditioned at small angles (acos of the trace loses them below float precision)."""
    d = float(np.linalg.norm(np.asarray(Ra, dtype=float) - np.asarray(Rb, dtype=float)))
    return math.degrees(2.0 * math.asin(min(1.0, d / math.sqrt(8.0))))


def module_under(config: Configuration, face: np.ndarray) -> str | None:
    """Name of the module whose face the foot frame ``face`` (4x4, world) sits on, if any."""
    cell = tuple(int(v) for v in np.round((face[:3, 3] - face[:3, 2] * (L / 2)) / L))
    n = config.occupant().get(cell)
    return None if n is None else f"module_{config.ids[n]}"


#: ``context(env) -> (carried name, carried window, feet_on)`` for :func:`step_contacts`.
Context = Callable[[Any], tuple[str | None, bool, dict[str, set[str]]]]


def _track(
    env: gym.Env, targets: np.ndarray, frames: list | None, context: Context, until_success: bool = True
) -> dict[str, Any]:
    """Send ``targets`` (``pd_joint_pos_vel`` rows) until they end (or, ``until_success``, the
    episode terminates); measure joint tracking, foot_b's deviation from its planned path (the
    forward kinematics of the targets), every contact by class and foot_b's path length."""
    u = env.unwrapped
    track = deviation = foot_path = 0.0
    tally = contacts.new_tally()
    steps = 0
    root = u.agent.foot_a.pose.to_transformation_matrix()[0].numpy().astype(float)
    planned = root @ fk_batch(targets[:, :5].astype(float))
    foot = u.agent.foot_b.pose.p[0].numpy().astype(float)
    info: dict = {}
    for steps, a in enumerate(targets.astype(np.float32), start=1):
        _, _, terminated, _, info = env.step(a)
        track = max(track, float(np.abs(u.agent.robot.get_qpos()[0].numpy() - a[:5]).max()))
        contacts.add(tally, contacts.step_contacts(u.scene, *context(u)))
        p = u.agent.foot_b.pose.p[0].numpy().astype(float)
        deviation = max(deviation, _path_distance(p, planned[:, :3, 3], steps - 1))
        foot_path, foot = foot_path + float(np.linalg.norm(p - foot)), p
        if frames is not None and steps % VIDEO_EVERY == 1:
            frames.append(np.asarray(env.render()[0].cpu().numpy(), dtype=np.uint8))
        if until_success and bool(terminated[0]):
            break
    return dict(
        steps=steps,
        sim_time_s=steps / u.CONTROL_FREQ,
        max_tracking_error_rad=track,
        max_path_deviation_mm=deviation * 1e3,
        contacts=tally,
        unexpected_contact_steps=contacts.unexpected_steps(tally),
        foot_b_path_m=foot_path,
        joint_travel_rad=float(np.abs(np.diff(targets[:steps, :5], axis=0)).sum()),
        q_end=u.agent.robot.get_qpos()[0].numpy().astype(float),
        qd_end=u.agent.robot.get_qvel()[0].numpy().astype(float),
        info=info,
    )


#: Planned samples either side of the current one searched for the nearest point of the path.
PATH_WINDOW = 40


def _path_distance(p: np.ndarray, path: np.ndarray, k: int) -> float:
    """Distance from ``p`` to the planned polyline ``path`` (``(N, 3)``) near sample ``k``: how far
    the foot is off its path (a lag along the path is no deviation from it)."""
    lo, hi = max(0, k - PATH_WINDOW), min(len(path), k + PATH_WINDOW + 1)
    a, b = path[lo : hi - 1], path[lo + 1 : hi]
    if len(a) == 0:
        return float(np.linalg.norm(p - path[k]))
    moving = np.linalg.norm(b - a, axis=1) > 1e-12
    d = [np.linalg.norm(path[lo:hi] - p, axis=1).min()]
    if moving.any():
        d.append(point_segment_distance(p, a[moving], b[moving]).min())
    return float(min(d))


def _motion_error(res: dict[str, Any]) -> str | None:
    """Why a tracked motion fails its move: an unexpected contact, or foot_b farther from its
    planned path than the planner's clearance."""
    if res["unexpected_contact_steps"] > 0:
        hit = {c: int(t["steps"]) for c, t in res["contacts"].items() if t["steps"]}
        return "unexpected contact: " + ", ".join(f"contacts.{c} in {n} steps" for c, n in hit.items())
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

    def start(self, q: np.ndarray) -> tuple[np.ndarray, int]:
        """The next episode's start joints (``q`` plus the noise, within the limits) and seed."""
        seed = self.next_seed()
        if self.init_noise == 0.0:
            return np.asarray(q, dtype=float), seed
        lo, hi = np.asarray(JOINT_LIMITS_RAD).T
        noise = np.random.default_rng(seed).normal(0.0, self.init_noise, 5)
        return np.clip(np.asarray(q, dtype=float) + noise, lo, hi), seed


_NO_NOISE = Perturbation()
#: Carries from the walk's base tried (in the planner's order) for a free swing to their start.
MAX_CARRY_OPTIONS = 8
#: Shortest move from an episode's start state onto its planned trajectory (:func:`_connected`).
CONNECT_MIN_S = 0.25


def _connected(q0: np.ndarray, targets: np.ndarray, dt: float) -> np.ndarray:
    """``targets`` (``pd_joint_pos_vel`` rows) preceded by a quintic from ``q0``, where the episode
    starts (the measured, perhaps perturbed, state), to their first posture: the arm follows a
    trajectory planned from where it is, so a start off the plan is no deviation from the path."""
    first = targets[0, :5].astype(float)
    if np.abs(q0 - first).max() <= 1e-9:
        return targets
    T = max(CONNECT_MIN_S, 1.2 * 1.875 * float(np.max(np.abs(first - q0) / np.asarray(JOINT_VELOCITY_RAD_S))))
    q, qd, _ = quintic_eval(quintic(q0, first, T), _sample_times(T, dt)[1:])
    return np.vstack([np.hstack([q, qd]), targets])


def _make(env_id: str, frames: list | None, **kwargs: Any) -> gym.Env:
    return gym.make(
        env_id,
        robot_init_qpos_noise=0.0,  # the perturbation is applied (and planned from) here
        control_mode="pd_joint_pos_vel",
        obs_mode="none",
        render_mode="rgb_array" if frames is not None else None,
        render_backend="cpu",
        **kwargs,
    )


def _carry(
    task: Task,
    config: Configuration,
    setup: HandlingSetup,
    frames: list | None,
    perturb: Perturbation = _NO_NOISE,
    state: ArmState | None = None,
    poses: dict[int, np.ndarray] | None = None,
) -> dict[str, Any]:
    """One physical handling episode from ``state`` (default: at rest at the carry's start pose)
    with the modules at ``poses`` (default: their lattice poses); returns its measurements and
    the modules' final poses."""
    q0, seed = perturb.start(setup.init_qpos if state is None else state.q)
    env = _make(
        ENV_ID,
        frames,
        task=Task(task.name, config, task.target),
        setup=setup,
        base_pose=setup.base_pose,
        init_qpos=q0,
        init_qvel=None if state is None else state.qd,
        module_poses=poses,
    )
    try:
        u = env.unwrapped
        env.reset(seed=seed)
        assert (u.setup.base, u.setup.grasp_face, u.setup.roll) == (setup.base, setup.grasp_face, setup.roll)
        carried = f"module_{setup.move.module}"
        ends = (u.carried.pose.p[0].numpy().astype(float), setup.goal_pose[:3, 3])
        feet = {"foot_a": {module_under(config, setup.base_pose)}}

        def context(env_u: Any) -> tuple[str | None, bool, dict[str, set[str]]]:
            p = env_u.carried.pose.p[0].numpy()
            # on the retreat or dock line (a slide along the neighbours' faces), with the window
            return carried, min(float(np.linalg.norm(p - e)) for e in ends) <= L + DOCK_WINDOW_M, feet

        dt = 1.0 / u.CONTROL_FREQ
        res = _track(env, _connected(q0, setup.joint_targets(dt, velocities=True), dt), frames, context)
        info = res.pop("info")
        res.pop("steps")
        return dict(
            res,
            docked=bool(info["is_docked"][0]) and bool(info["success"][0]),
            dock_pos_error_mm=float(info["dock_pos_error"][0]) * 1e3,
            dock_angle_error_deg=math.degrees(float(info["dock_angle_error"][0])),
            module_pos_error_m=float(info["module_to_goal_dist"][0]),
            module_angle_error_deg=math.degrees(float(info["module_to_goal_angle"][0])),
            poses=[a.pose.to_transformation_matrix()[0].numpy().astype(float) for a in u.modules],
        )
    finally:
        env.close()


def _swing_runner(
    task: Task,
    config: Configuration,
    frames: list | None,
    perturb: Perturbation = _NO_NOISE,
    poses: dict[int, np.ndarray] | None = None,
) -> Run:
    """``walking.walk``'s ``run``: one ``SpacecraftWalkStep-v1`` episode per swing, from the given
    state, with the modules at ``poses``; a foot that ends off its foothold (2 mm / 0.5 deg)
    raises :class:`WalkError`."""

    def run(state: ArmState, swing: Swing, target: np.ndarray, dock: bool) -> dict[str, Any]:
        root = state.root
        q0, seed = perturb.start(state.q)
        env = _make(
            WALK_ENV_ID,
            frames,
            task=Task(task.name, config, task.target),
            base_pose=root,
            init_qpos=q0,
            init_qvel=state.qd,
            foothold=target,
            dock=dock,
            module_poses=poses,
        )
        try:
            u = env.unwrapped
            env.reset(seed=seed)
            start = root @ fk(state.q)
            stand, lift_from = module_under(config, root), module_under(config, start)
            land_on = module_under(config, target) if dock else None

            def context(env_u: Any) -> tuple[str | None, bool, dict[str, set[str]]]:
                p = env_u.agent.foot_b.pose.p[0].numpy()
                near = {
                    m
                    for m, T in ((lift_from, start), (land_on, target))
                    if m is not None and float(np.linalg.norm(p - T[:3, 3])) <= DOCK_WINDOW_M
                }
                return None, False, {"foot_a": {stand}, "foot_b": near}

            # the whole swing and its settling; the next episode starts from the state it ends in
            dt = 1.0 / u.CONTROL_FREQ
            res = _track(env, _connected(q0, swing.targets(dt), dt), frames, context, until_success=False)
        finally:
            env.close()
        info = res.pop("info")
        res.update(
            foot_pos_error_m=float(info["foot_to_target_dist"][0]),
            foot_angle_error_deg=math.degrees(float(info["foot_to_target_angle"][0])),
        )
        why = _motion_error(res)
        if why is not None:
            raise WalkError(why)
        if not bool(info["success"][0]):
            raise WalkError(
                f"foot_b ended {res['foot_pos_error_m'] * 1e3:.2f} mm, "
                f"{res['foot_angle_error_deg']:.2f} deg off its {'foothold' if dock else 'carry start'}"
            )
        return res

    return run


def _summarise_walk(stats: dict[str, Any]) -> None:
    """Totals of a walk's simulated swings, in place."""
    ph = stats["physics"]
    tally = contacts.merge([p["contacts"] for p in ph])
    stats.update(
        sim_time_s=sum(p["sim_time_s"] for p in ph),
        contacts=tally,
        unexpected_contact_steps=contacts.unexpected_steps(tally),
        max_path_deviation_mm=max((p["max_path_deviation_mm"] for p in ph), default=0.0),
        max_tracking_error_rad=max((p["max_tracking_error_rad"] for p in ph), default=0.0),
        max_foot_error_mm=max((p["foot_pos_error_m"] * 1e3 for p in ph), default=0.0),
        max_foot_angle_error_deg=max((p["foot_angle_error_deg"] for p in ph), default=0.0),
    )


def _final_errors(task: Task, config: Configuration, poses: dict[int, np.ndarray]) -> dict[str, Any]:
    """Pose error of every target module (``modules``) and of every module (``structure``) against
    its lattice pose in ``config`` (the configuration reached: after the last executed move)."""
    occ, rows = config.occupant(), []
    for entry in task.target.entries:
        n = occ.get(entry.cell)
        if n is None:
            rows.append(dict(cell=list(entry.cell), id=None, pos_error_m=None, angle_error_deg=None))
            continue
        T, ref = poses[config.ids[n]], pose_matrix(config.cells[n], config.orientations[n])
        rows.append(
            dict(
                cell=list(entry.cell),
                id=config.ids[n],
                pos_error_m=float(np.linalg.norm(T[:3, 3] - ref[:3, 3])),
                angle_error_deg=_angle_deg(T[:3, :3], ROTATION_MATRICES[config.orientations[n]]),
            )
        )
    ok = task.target.is_reached(config) and all(
        r["id"] is not None and r["pos_error_m"] <= POS_TOL_M and r["angle_error_deg"] <= ANGLE_TOL_DEG
        for r in rows
    )
    pos = [r["pos_error_m"] for r in rows if r["pos_error_m"] is not None]
    ang = [r["angle_error_deg"] for r in rows if r["angle_error_deg"] is not None]
    structure = []
    for mid, cell, o in zip(config.ids, config.cells, config.orientations, strict=True):
        T = poses[mid]
        err = float(np.linalg.norm(T[:3, 3] - np.asarray(cell, dtype=float) * L))
        structure.append(
            dict(
                id=mid,
                cell=list(cell),
                pos_error_m=err,
                angle_error_deg=_angle_deg(T[:3, :3], ROTATION_MATRICES[o]),
            )
        )
    return dict(
        target_reached=task.target.is_reached(config),
        within_tolerance=ok,
        max_pos_error_m=max(pos, default=0.0),
        max_angle_error_deg=max(ang, default=0.0),
        modules=rows,
        structure=structure,
    )


def _spread(values: list[float]) -> dict[str, float | None]:
    """Median and maximum (None when empty)."""
    if not values:
        return dict(median=None, max=None)
    return dict(median=float(np.median(values)), max=float(np.max(values)))


def _write_video(path: str | os.PathLike[str], frames: list[np.ndarray]) -> None:
    import imageio.v2 as imageio

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    # Written next to the target and renamed, like the report: no half-written video is left.
    fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=p.suffix or ".mp4", dir=p.parent)
    os.close(fd)
    try:
        imageio.mimwrite(tmp, frames, fps=20 // VIDEO_EVERY * 2, macro_block_size=1)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a video is for sharing
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def execute_plan(
    task: Task,
    plan: Plan,
    video: str | os.PathLike[str] | None = None,
    report: str | os.PathLike[str] | None = None,
    walking: str = "physical",
    seed: int = 0,
    init_noise: float = 0.0,
) -> dict[str, Any]:
    """Execute ``plan`` move by move (see the module docstring) and return the report dict.

    ``init_noise`` (rad, default 0): Gaussian noise on the joints at the start of every episode
    (carries and swings), drawn per episode from ``seed``: what the robustness table measures.

    ``report["success"]``: every move executed and every target module within 2 mm and 0.5 deg of
    its lattice pose. On the first failing move the run stops: ``failed_move``/``reason`` say which
    and why, ``moves[-1]`` holds it. ``video``: an mp4 of what is simulated (optional, slow).
    ``walking="physical"`` (the default) simulates every swing; ``"kinematic"`` plans the walks but
    does not simulate them (the carries always are). The report says which.
    """
    if walking not in ("physical", "kinematic"):
        raise ValueError(f"walking must be 'physical' or 'kinematic', not {walking!r}")
    # ManiSkill runs a full gc.collect() twice per carry env; freezing what exists now (planner
    # caches, the task) keeps those collections from walking it again for every move
    gc.freeze()
    try:
        return _execute_plan(task, plan, video, report, walking == "physical", Perturbation(seed, init_noise))
    finally:
        gc.unfreeze()


def _execute_plan(
    task: Task,
    plan: Plan,
    video: str | os.PathLike[str] | None,
    report: str | os.PathLike[str] | None,
    physical: bool,
    perturb: Perturbation,
) -> dict[str, Any]:
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))  # SAPIEN wants one
    config = task.initial
    poses = {
        mid: pose_matrix(c, o)
        for mid, c, o in zip(config.ids, config.cells, config.orientations, strict=True)
    }
    frames: list[np.ndarray] | None = [] if video is not None else None
    base: int | None = None
    state: ArmState | None = None  # the arm as the last episode left it (None: not yet placed)
    moves: list[dict[str, Any]] = []
    failed: tuple[int, str] | None = None
    wall0 = time.perf_counter()
    for n, move in enumerate(plan.moves):
        t0 = time.perf_counter()
        row: dict[str, Any] = dict(index=n, move=move.to_dict(), success=False)
        moves.append(row)
        smap = SurfaceMap.build(config) if base is not None else None
        ok, reason, det = executable(config, move, base, smap)
        if not ok:
            failed, row["reason"] = (n, reason), reason
            break
        setup: HandlingSetup = det["setup"]
        row.update(base=list(setup.base), grasp_face=setup.grasp_face, roll=setup.roll)
        walk_stats = new_stats(det["walk"])
        start_state = None  # kinematic walking: the carry starts at rest at its planned start
        if state is not None and smap is not None:
            run = _swing_runner(task, config, frames, perturb, poses) if physical else None
            try:
                state, walk_stats = walk(config, smap, det["walk"], state, run)
                off = np.linalg.norm(state.root[:3, 3] - setup.base_pose[:3, 3])
                turn = _angle_deg(state.root[:3, :3], setup.base_pose[:3, :3])
                assert off <= POS_TOL_M + 1e-6 and turn <= ANGLE_TOL_DEG + 1e-6, "the walk ends on the base"
                row["base_offset_mm"], row["base_offset_deg"] = off * 1e3, turn
                # The free foot swings from where it is to the carry's start pose P1 (seen from
                # where foot_a really stands, a hair off the face); when no swing reaches it
                # free, the next carries from the same base in the planner's order are tried.
                cubes = np.asarray(config.cells, dtype=float) * L
                tried = 0
                for option in ORACLE.setups(config, move, setup.base):
                    tried += 1
                    moved = option.rebased(state.root)
                    hits, _, sw = plan_swing(state.root, state.q, [(0, moved.init_qpos)], cubes, land=False)
                    if hits == 0 or tried >= MAX_CARRY_OPTIONS:
                        break
                if hits:
                    raise WalkError(f"no collision-free swing to the start pose of {tried} carries")
                setup = moved
                row.update(base=list(setup.base), grasp_face=setup.grasp_face, roll=setup.roll)
                row["carry_option"] = tried - 1
                start = state.root @ fk(setup.init_qpos)
                physics = run(state, sw, start, False) if run else None
                account(walk_stats, state.root, cubes, sw, physics)
                if physics is not None:
                    start_state = ArmState(state.root, physics["q_end"], physics["qd_end"], state.measured)
            except WalkError as err:
                failed, row["reason"] = (n, f"walking: {err}"), f"walking: {err}"
                _summarise_walk(walk_stats)
                row["walk"] = walk_stats
                break
        _summarise_walk(walk_stats)
        row["walk"] = walk_stats
        res = _carry(task, config, setup, frames, perturb, start_state, poses)
        row.update({k: v for k, v in res.items() if k not in ("poses", "q_end", "qd_end", "docked")})
        row["wall_time_s"] = time.perf_counter() - t0
        for mid, T in zip(config.ids, res["poses"], strict=True):
            poses[mid] = T
        why = _motion_error(res)
        if why is not None:
            failed, row["reason"] = (n, why), why
            break
        if not res["docked"]:
            reason = (
                f"module {move.module} not docked: {res['module_pos_error_m'] * 1e3:.2f} mm, "
                f"{res['module_angle_error_deg']:.2f} deg from its target"
            )
            failed, row["reason"] = (n, reason), reason
            break
        row.update(success=True, reason="ok")
        config, base = config.apply(move), det["base_node"]
        measured = state is not None and state.measured  # the root a walk left a hair off its face
        state = ArmState(setup.base_pose, res["q_end"], res["qd_end"], measured)
    final = _final_errors(task, config, poses)
    walks = [m["walk"] for m in moves if "walk" in m]
    carry_time = sum(m.get("sim_time_s", 0.0) for m in moves)
    sim_time = carry_time + sum(w["sim_time_s"] for w in walks)
    wall = time.perf_counter() - wall0
    out: dict[str, Any] = dict(
        format="recon-execution/1",
        task=task.name,
        walking="physical" if physical else "kinematic",
        seed=perturb.seed,
        init_noise_rad=perturb.init_noise,
        success=failed is None and final["within_tolerance"],
        moves_total=len(plan.moves),
        moves_done=sum(m["success"] for m in moves),
        failed_move=None if failed is None else failed[0],
        reason=None if failed is None else failed[1],
        moves=moves,
        final=final,
        totals=dict(
            sim_time_s=sim_time,
            carry_sim_time_s=carry_time,
            wall_time_s=wall,
            sim_to_wall=sim_time / wall if wall > 0 else None,
            walking_steps=sum(w["steps"] for w in walks),
            walking_time_s=sum(w["sim_time_s"] for w in walks),
            walking_contact_steps=sum(w["unexpected_contact_steps"] for w in walks),
            carry_contact_steps=sum(m.get("unexpected_contact_steps", 0) for m in moves),
            contacts=contacts.merge(
                [m["contacts"] for m in moves if "contacts" in m] + [w["contacts"] for w in walks]
            ),
            max_path_deviation_mm=max(
                [m.get("max_path_deviation_mm", 0.0) for m in moves]
                + [w.get("max_path_deviation_mm", 0.0) for w in walks],
                default=0.0,
            ),
            dock_pos_error_mm=_spread([m["dock_pos_error_mm"] for m in moves if m.get("success")]),
            dock_angle_error_deg=_spread([m["dock_angle_error_deg"] for m in moves if m.get("success")]),
            walking_collision_samples=sum(w["collision_samples"] for w in walks),
            walking_self_collision_samples=sum(w["self_collision_samples"] for w in walks),
            walking_max_tracking_error_rad=max((w["max_tracking_error_rad"] for w in walks), default=0.0),
            walking_max_foot_error_mm=max((w["max_foot_error_mm"] for w in walks), default=0.0),
        ),
    )
    if video is not None and frames:
        _write_video(video, frames)
    if report is not None:
        write_json_atomic(report, out)
    return out

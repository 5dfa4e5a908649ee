"""Play a reconfiguration plan in SAPIEN: walk, grasp, carry, dock, release, move after move.

The carries are always simulated; the walks are simulated with the default
``walking="physical"`` and only planned (not played in physics) with ``"kinematic"``
(``report["walking"]`` says which):

* **Carries.** Each move runs in its own ``SpacecraftHandling-v1`` episode built on the current
  configuration, rooted at the base face chosen by
  :func:`~maniskill_recon.motion.feasibility.executable`: PhysX simulates the arm under
  ``pd_joint_pos_vel`` control tracking the scripted handling trajectory (approach, latch,
  retreat, swing, dock); the links collide with the structure, the env latches and releases the
  module. Joint tracking, contacts and the module's final pose are measured in the simulation.
* **Walking** (physical mode). Between carries the arm walks along the surface map's A* footholds
  (:mod:`maniskill_recon.motion.walking` plans each swing: lift, quintic swing, lower, free of the arm
  model's collisions with the structure and itself; a step with no such swing is detoured around,
  and when no detour helps the run stops before the arm moves). Every swing is one
  ``SpacecraftWalkStep-v1`` episode rooted at the foot that stands, PD-tracking the swing; a foot
  that ends more than 2 mm / 0.5 deg off its foothold stops the run. Then the role swap: the next
  episode is rooted at the foot that just docked (the same URDF: walker5 is symmetric), at the joint
  vector :func:`~maniskill_recon.motion.walking.reroot` gives. A last swing brings the free foot to
  the carry's start pose. Each episode starts from the planned joint vector; the previous episode
  ended within the foot error the report gives (``max_foot_error_mm``) of it.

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
import re
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import maniskill_recon.sim  # noqa: F401  (registers walker5 and the two task envs)
from maniskill_recon.kinematics import fk
from maniskill_recon.model import Configuration, Plan, Task
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.model.orientation import ROTATION_MATRICES
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.handling import HandlingSetup, L, pose_matrix
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.walking import Run, Swing, WalkError, account, new_stats, plan_swing, walk
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv

ENV_ID, WALK_ENV_ID = "SpacecraftHandling-v1", "SpacecraftWalkStep-v1"
POS_TOL_M = SpacecraftStructureEnv.SUCCESS_POS_TOL
ANGLE_TOL_DEG = math.degrees(SpacecraftStructureEnv.SUCCESS_ANGLE_TOL)
#: Render every this many control steps (20 Hz -> 4 video frames per simulated second).
VIDEO_EVERY = 5


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _is_module(name: str) -> bool:
    # ManiSkill prefixes the actors of sub-scene i with "scene-i_"; the arm's links keep their names
    return re.fullmatch(r"(scene-\d+_)?module_\d+", name) is not None


def _contact_impulse(scene: Any) -> float:
    """Largest contact impulse between an arm link and a structure module this step."""
    worst = 0.0
    for c in scene.px.get_contacts():
        names = [b.entity.name for b in c.bodies]
        if sum(_is_module(n) for n in names) == 1:
            worst = max(worst, max((float(np.linalg.norm(p.impulse)) for p in c.points), default=0.0))
    return worst


def _track(
    env: gym.Env, targets: np.ndarray, frames: list | None, until_success: bool = True
) -> dict[str, Any]:
    """Send ``targets`` (``pd_joint_pos_vel`` rows) until they end (or, ``until_success``, the
    episode terminates); measure joint tracking, contacts of the links with the structure and
    foot_b's path."""
    u = env.unwrapped
    track = impulse = foot_path = 0.0
    contact_steps = steps = 0
    foot = u.agent.foot_b.pose.p[0].numpy().astype(float)
    info: dict = {}
    for steps, a in enumerate(targets.astype(np.float32), start=1):
        _, _, terminated, _, info = env.step(a)
        track = max(track, float(np.abs(u.agent.robot.get_qpos()[0].numpy() - a[:5]).max()))
        hit = _contact_impulse(u.scene)
        impulse, contact_steps = max(impulse, hit), contact_steps + (hit > 0.0)
        p = u.agent.foot_b.pose.p[0].numpy().astype(float)
        foot_path, foot = foot_path + float(np.linalg.norm(p - foot)), p
        if frames is not None and steps % VIDEO_EVERY == 1:
            frames.append(np.asarray(env.render()[0].cpu().numpy(), dtype=np.uint8))
        if until_success and bool(terminated[0]):
            break
    return dict(
        steps=steps,
        sim_time_s=steps / u.CONTROL_FREQ,
        max_tracking_error_rad=track,
        structure_contacts=dict(steps=contact_steps, max_impulse=impulse),
        foot_b_path_m=foot_path,
        joint_travel_rad=float(np.abs(np.diff(targets[:steps, :5], axis=0)).sum()),
        q_end=u.agent.robot.get_qpos()[0].numpy().astype(float),
        info=info,
    )


def _make(env_id: str, frames: list | None, **kwargs: Any) -> gym.Env:
    return gym.make(
        env_id,
        robot_init_qpos_noise=0.0,
        control_mode="pd_joint_pos_vel",
        obs_mode="none",
        render_mode="rgb_array" if frames is not None else None,
        render_backend="cpu",
        **kwargs,
    )


def _carry(task: Task, config: Configuration, setup: HandlingSetup, frames: list | None) -> dict[str, Any]:
    """One physical handling episode; returns its measurements and the modules' final poses."""
    env = _make(
        ENV_ID, frames, task=Task(task.name, config, task.target), move=setup.move, base_face=setup.base
    )
    try:
        u = env.unwrapped
        env.reset(seed=0)
        assert (u.setup.base, u.setup.grasp_face, u.setup.roll) == (setup.base, setup.grasp_face, setup.roll)
        res = _track(env, setup.joint_targets(1.0 / u.CONTROL_FREQ, velocities=True), frames)
        info = res.pop("info")
        res.pop("steps")
        return dict(
            res,
            docked=bool(info["is_docked"][0]) and bool(info["success"][0]),
            module_pos_error_m=float(info["module_to_goal_dist"][0]),
            module_angle_error_deg=math.degrees(float(info["module_to_goal_angle"][0])),
            poses=[a.pose.to_transformation_matrix()[0].numpy().astype(float) for a in u.modules],
        )
    finally:
        env.close()


def _swing_runner(task: Task, config: Configuration, frames: list | None) -> Run:
    """``walking.walk``'s ``run``: one ``SpacecraftWalkStep-v1`` episode per swing; a foot that
    ends off its foothold (2 mm / 0.5 deg) raises :class:`WalkError`."""

    def run(root: np.ndarray, q0: np.ndarray, swing: Swing, target: np.ndarray, dock: bool) -> dict[str, Any]:
        env = _make(
            WALK_ENV_ID,
            frames,
            task=Task(task.name, config, task.target),
            base_pose=root,
            init_qpos=q0,
            foothold=target,
            dock=dock,
        )
        try:
            u = env.unwrapped
            env.reset(seed=0)
            # the whole swing and its settling: the next episode starts where this one planned to end
            res = _track(env, swing.targets(1.0 / u.CONTROL_FREQ), frames, until_success=False)
        finally:
            env.close()
        info = res.pop("info")
        res.pop("q_end")
        res.update(
            foot_pos_error_m=float(info["foot_to_target_dist"][0]),
            foot_angle_error_deg=math.degrees(float(info["foot_to_target_angle"][0])),
        )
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
    stats.update(
        sim_time_s=sum(p["sim_time_s"] for p in ph),
        contact_steps=sum(p["structure_contacts"]["steps"] for p in ph),
        max_impulse=max((p["structure_contacts"]["max_impulse"] for p in ph), default=0.0),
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
) -> dict[str, Any]:
    """Execute ``plan`` move by move (see the module docstring) and return the report dict.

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
        return _execute_plan(task, plan, video, report, walking == "physical")
    finally:
        gc.unfreeze()


def _execute_plan(
    task: Task,
    plan: Plan,
    video: str | os.PathLike[str] | None,
    report: str | os.PathLike[str] | None,
    physical: bool,
) -> dict[str, Any]:
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))  # SAPIEN wants one
    config = task.initial
    poses = {
        mid: pose_matrix(c, o)
        for mid, c, o in zip(config.ids, config.cells, config.orientations, strict=True)
    }
    frames: list[np.ndarray] | None = [] if video is not None else None
    base: int | None = None
    q = root = None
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
        if q is not None and smap is not None:
            run = _swing_runner(task, config, frames) if physical else None
            try:
                q, root, walk_stats = walk(config, smap, det["walk"], q, root, run)
                assert np.allclose(root, setup.base_pose), "the walk must end on the carry's base frame"
                # The free foot swings from where it is to the carry's start pose P1.
                cubes = np.asarray(config.cells, dtype=float) * L
                hits, _, sw = plan_swing(root, q, [(0, setup.init_qpos)], cubes, land=False)
                if hits:
                    raise WalkError("no collision-free swing to the carry's start pose")
                start = root @ fk(setup.init_qpos)
                account(walk_stats, root, cubes, sw, run(root, q, sw, start, False) if run else None)
            except WalkError as err:
                failed, row["reason"] = (n, f"walking: {err}"), f"walking: {err}"
                _summarise_walk(walk_stats)
                row["walk"] = walk_stats
                break
        _summarise_walk(walk_stats)
        row["walk"] = walk_stats
        res = _carry(task, config, setup, frames)
        row.update({k: v for k, v in res.items() if k not in ("poses", "q_end", "docked")})
        row["wall_time_s"] = time.perf_counter() - t0
        for mid, T in zip(config.ids, res["poses"], strict=True):
            poses[mid] = T
        if not res["docked"]:
            reason = (
                f"module {move.module} not docked: {res['module_pos_error_m'] * 1e3:.2f} mm, "
                f"{res['module_angle_error_deg']:.2f} deg from its target"
            )
            failed, row["reason"] = (n, reason), reason
            break
        row.update(success=True, reason="ok")
        config, base, q, root = config.apply(move), det["base_node"], res["q_end"], setup.base_pose
    final = _final_errors(task, config, poses)
    walks = [m["walk"] for m in moves if "walk" in m]
    carry_time = sum(m.get("sim_time_s", 0.0) for m in moves)
    sim_time = carry_time + sum(w["sim_time_s"] for w in walks)
    wall = time.perf_counter() - wall0
    out: dict[str, Any] = dict(
        format="recon-execution/1",
        task=task.name,
        walking="physical" if physical else "kinematic",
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
            walking_contact_steps=sum(w["contact_steps"] for w in walks),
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

"""Play a reconfiguration plan in SAPIEN: walk, grasp, carry, dock, release, move after move.

What is physical and what is kinematic (``report["walking"] == "kinematic"``):

* **Carries are physical.** Each move runs in its own ``SpacecraftHandling-v1`` episode built on
  the current configuration, rooted at the base face chosen by
  :func:`~maniskill_recon.motion.feasibility.executable`: PhysX simulates the arm under
  ``pd_joint_pos_vel`` control tracking the scripted handling trajectory (approach, latch,
  retreat, swing, dock); the links collide with the structure, the env latches and releases the
  module. Joint tracking, contacts and the module's final pose are measured in the simulation.
* **Walking is kinematic.** Between moves the arm walks along the surface map's A* footholds
  without physics: each step lifts the free foot off its face along the normal (by ``L``), swings
  it on a quintic joint trajectory (eq. 6) and lowers it along the next face's normal onto a
  collision-free closed-form IK solution there; the swing with the fewest colliding samples
  (chain-collision model) is chosen, and what collides is counted in the report, not avoided by a
  planner (the chain model has no foot plates and no self-collision). Then the **role swap**: the
  arm is re-rooted at the foot that just docked. Because walker5 is symmetric (a1 = a4, a2 = a3),
  the same physical arm seen from its other end is again a walker5 chain; its joint vector is the
  closed-form IK solution of the old root's pose relative to the new root whose joint positions are
  the current ones in reverse order (checked to 1e-6 m; the docked foot's roll about the face normal
  is absorbed into j1, the plates being square). A final lift and swing bring the free foot to the
  carry's start pose. Walking steps, time, joint travel and colliding samples go into the report.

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
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import maniskill_recon.sim  # noqa: F401  (registers walker5 and SpacecraftHandling-v1)
from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk, ik
from maniskill_recon.model import Configuration, Plan, Task
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.model.orientation import ROTATION_MATRICES
from maniskill_recon.motion import chain_collides, joint_positions, quintic, quintic_eval
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.trajectory import cartesian_line, translated
from maniskill_recon.sim.handling_plan import HandlingSetup, L, _duration, _inv, pose_matrix

ENV_ID = "SpacecraftHandling-v1"
POS_TOL_M, ANGLE_TOL_DEG = 2e-3, 0.5
#: Render every this many control steps (20 Hz -> 4 video frames per simulated second).
VIDEO_EVERY = 5
#: Lift heights of a walking step's free foot, tried in turn until a swing clears the structure.
LIFTS_M = (L, 2 * L, 3 * L)
#: Joint-position match required by the role swap (the reversed chain must be the same arm).
REROOT_TOL_M = 1e-6


class _WalkError(RuntimeError):
    """The kinematic walk found no collision-free step (cannot happen on a map edge)."""


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _world_joints(root: np.ndarray, q: np.ndarray) -> np.ndarray:
    return joint_positions(q) @ root[:3, :3].T + root[:3, 3]


def reroot(q: np.ndarray, root: np.ndarray, new_root: np.ndarray) -> np.ndarray:
    """The role swap: joint vector of the same arm rooted at its other foot, frame ``new_root``.

    ``root``: world frame of the current root foot; ``new_root``: world frame of the face the other
    foot is docked on (any roll). Raises ``_WalkError`` when no IK branch reproduces the arm's shape.
    """
    target = _world_joints(root, q)[::-1]
    sols = ik(_inv(new_root) @ root, q_ref=[q[-1]])
    errs = [float(np.abs(_world_joints(new_root, s) - target).max()) for s in sols]
    if not errs or min(errs) > REROOT_TOL_M:
        raise _WalkError(f"re-rooting failed (joint mismatch {min(errs, default=math.inf):.2e} m)")
    return sols[int(np.argmin(errs))]


def _lift(q: np.ndarray, height: float = L) -> np.ndarray:
    """Joint samples lifting foot_b (at ``fk(q)``) straight off its face by ``height`` along its
    normal, on ``q``'s IK branch; just ``q`` when the line leaves the reachable set."""
    T = fk(q)
    try:
        return cartesian_line(T, translated(T, height * T[:3, 2]), 10, q)
    except ValueError:
        return q[None]


def _quintic_samples(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    T = _duration(np.stack([a, b]))
    t = np.linspace(0.0, T, max(2, int(math.ceil(T * 20)) + 1))
    return quintic_eval(quintic(a, b, T), t)[0], T


def _swing_samples(
    q0: np.ndarray, q1: np.ndarray, lift: float = L, via: np.ndarray | None = None, land: bool = True
) -> tuple[np.ndarray, float]:
    """Lift off at ``q0`` by ``lift``, joint-space quintic swing (20 Hz samples; two quintics, at
    rest at ``via``, when given), approach ``q1`` along its face normal (``land``; otherwise end at
    ``q1`` itself): ``(samples, duration)``. The lines keep the plates clear of the faces."""
    up = _lift(q0, lift)
    down = _lift(q1, lift)[::-1] if land else q1[None]
    knots = [up[-1], down[0]] if via is None else [up[-1], via, down[0]]
    swing = [_quintic_samples(a, b) for a, b in zip(knots[:-1], knots[1:], strict=True)]
    lines = sum(_duration(x) for x in (up, down) if len(x) > 1)
    return np.concatenate([up, *(qs for qs, _ in swing), down]), sum(T for _, T in swing) + lines


def _best_swing(
    root: np.ndarray, q0: np.ndarray, ends: list[tuple[int, np.ndarray]], cubes: np.ndarray, land: bool
) -> tuple[int, float, int, np.ndarray, np.ndarray, float]:
    """The swing from ``q0`` to one of ``ends`` (``(roll, q)``) with the fewest colliding samples,
    then the least joint travel: ``(hits, travel, roll, q_end, samples, duration)``. Higher lifts and
    then via postures are tried only while every simpler swing touches the structure."""
    options = []

    def add(r: int, q1: np.ndarray, lift: float, via: np.ndarray | None = None) -> None:
        qs, T = _swing_samples(q0, q1, lift, via, land)
        hits = int(chain_collides(root, qs[1:-1], cubes).sum())
        options.append((hits, float(np.abs(np.diff(qs, axis=0)).sum()), r, q1, qs, T))

    for lift in LIFTS_M:
        for r, q1 in ends:
            add(r, q1, lift)
        if min(o[0] for o in options) == 0:
            break
    if min(o[0] for o in options) > 0:  # every direct swing touches: rest at a via posture
        for _, _, r, q1, _, _ in sorted(options, key=lambda o: o[:3])[:3]:
            for via in _via_points(_lift(q0)[-1], _lift(q1)[-1] if land else q1):
                add(r, q1, L, via)
    return min(options, key=lambda o: o[:3])


def _via_points(a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Candidate rest postures between two swing ends: the mid posture with the pitch joints
    folded or stretched (the foot passes farther from the structure), a fixed deterministic set."""
    mid = (a + b) / 2
    out = []
    for d2 in (-0.6, -0.3, 0.0, 0.3, 0.6):
        for d3 in (-1.2, -0.6, 0.6, 1.2):
            v = mid.copy()
            v[1] += d2
            v[2] += d3
            v[3] -= d2 + d3  # keep the foot's pitch roughly where the mid posture had it
            out.append(np.clip(v, *np.asarray(JOINT_LIMITS_RAD).T))
    return out


def _account(root: np.ndarray, qs: np.ndarray, T: float, cubes: np.ndarray, stats: dict) -> None:
    stats["time_s"] += T
    stats["joint_travel_rad"] += float(np.abs(np.diff(qs, axis=0)).sum())
    stats["collision_samples"] += int(chain_collides(root, qs[1:-1], cubes).sum())


def walk(
    config: Configuration, smap: SurfaceMap, nodes: list[int], q: np.ndarray, root: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Walk the footholds ``nodes`` (``nodes[0]``: the root's face) kinematically.

    Each step tries every roll and IK branch of the docked pose on the next face that is
    collision-free, and takes the one whose swing (:func:`_swing_samples`) has the fewest colliding
    samples, then the least joint travel. Returns the final joint vector, the final root frame
    (the last node's canonical face frame) and the walk statistics (``steps``, ``nodes``,
    ``time_s``, ``joint_travel_rad``, ``collision_samples``).
    """
    cubes = np.asarray(config.cells, dtype=float) * L
    stats: dict[str, Any] = dict(steps=0, nodes=list(nodes), time_s=0.0, joint_travel_rad=0.0)
    stats["collision_samples"] = 0
    for b in nodes[1:]:
        steps = [
            (r, q_step)
            for r in range(4)
            for q_step in ik(_inv(root) @ smap.foothold(b, r))
            if not chain_collides(root, q_step, cubes)
        ]
        if not steps:
            raise _WalkError(f"no collision-free step onto surface node {b}")
        _, _, _, q_step, qs, T = _best_swing(root, q, steps, cubes, land=True)
        _account(root, qs, T, cubes, stats)
        new_root = smap.foothold(b, 0)
        q, root = reroot(q_step, root, new_root), new_root
        stats["steps"] += 1
    return q, root, stats


def _contact_impulse(scene: Any) -> float:
    """Largest contact impulse between an arm link and a structure module this step."""
    worst = 0.0
    for c in scene.px.get_contacts():
        names = [b.entity.name for b in c.bodies]
        if sum(n.startswith("module_") for n in names) == 1:
            worst = max(worst, max((float(np.linalg.norm(p.impulse)) for p in c.points), default=0.0))
    return worst


def _carry(task: Task, config: Configuration, setup: HandlingSetup, frames: list | None) -> dict[str, Any]:
    """One physical handling episode; returns its measurements and the modules' final poses."""
    env = gym.make(
        ENV_ID,
        task=Task(task.name, config, task.target),
        move=setup.move,
        base_face=setup.base,
        robot_init_qpos_noise=0.0,
        control_mode="pd_joint_pos_vel",
        obs_mode="state",
        render_mode="rgb_array" if frames is not None else None,
        render_backend="cpu",
    )
    try:
        u = env.unwrapped
        env.reset(seed=0)
        assert (u.setup.base, u.setup.grasp_face, u.setup.roll) == (setup.base, setup.grasp_face, setup.roll)
        dt = 1.0 / u.CONTROL_FREQ
        targets = setup.joint_targets(dt, velocities=True).astype(np.float32)
        track = impulse = foot_path = 0.0
        contact_steps = steps = 0
        foot = u.agent.foot_b.pose.p[0].numpy().astype(float)
        info: dict = {}
        for steps, a in enumerate(targets, start=1):
            _, _, terminated, _, info = env.step(a)
            track = max(track, float(np.abs(u.agent.robot.get_qpos()[0].numpy() - a[:5]).max()))
            hit = _contact_impulse(u.scene)
            impulse, contact_steps = max(impulse, hit), contact_steps + (hit > 0.0)
            p = u.agent.foot_b.pose.p[0].numpy().astype(float)
            foot_path, foot = foot_path + float(np.linalg.norm(p - foot)), p
            if frames is not None and steps % VIDEO_EVERY == 1:
                frames.append(np.asarray(env.render()[0].cpu().numpy(), dtype=np.uint8))
            if bool(terminated[0]):
                break
        poses = [a.pose.to_transformation_matrix()[0].numpy().astype(float) for a in u.modules]
        return dict(
            docked=bool(info["is_docked"][0]) and bool(info["success"][0]),
            sim_time_s=steps * dt,
            max_tracking_error_rad=track,
            structure_contacts=dict(steps=contact_steps, max_impulse=impulse),
            foot_b_path_m=foot_path,
            joint_travel_rad=float(np.abs(np.diff(targets[:steps, :5], axis=0)).sum()),
            module_pos_error_m=float(info["module_to_goal_dist"][0]),
            module_angle_error_deg=math.degrees(float(info["module_to_goal_angle"][0])),
            q_end=u.agent.robot.get_qpos()[0].numpy().astype(float),
            poses=poses,
        )
    finally:
        env.close()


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
) -> dict[str, Any]:
    """Execute ``plan`` move by move (see the module docstring) and return the report dict.

    ``report["success"]``: every move executed and every target module within 2 mm and 0.5 deg of
    its lattice pose. On the first failing move the run stops: ``failed_move``/``reason`` say which
    and why, ``moves[-1]`` holds it. ``video``: an mp4 of the physical carries (optional, slow).
    """
    # ManiSkill runs a full gc.collect() twice per carry env; freezing what exists now (planner
    # caches, the task) keeps those collections from walking it again for every move
    gc.freeze()
    try:
        return _execute_plan(task, plan, video, report)
    finally:
        gc.unfreeze()


def _execute_plan(
    task: Task,
    plan: Plan,
    video: str | os.PathLike[str] | None,
    report: str | os.PathLike[str] | None,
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
        walk_stats: dict[str, Any] = dict(steps=0, nodes=det["walk"], time_s=0.0, joint_travel_rad=0.0)
        walk_stats["collision_samples"] = 0
        if q is not None and smap is not None:
            try:
                q, root, walk_stats = walk(config, smap, det["walk"], q, root)
            except _WalkError as err:
                failed, row["reason"] = (n, f"walking: {err}"), f"walking: {err}"
                break
            assert np.allclose(root, setup.base_pose), "the walk must end on the carry's base frame"
            # The free foot swings from where it is to the carry's start pose P1.
            cubes = np.asarray(config.cells, dtype=float) * L
            _, _, _, _, qs, T = _best_swing(root, q, [(0, setup.init_qpos)], cubes, land=False)
            _account(root, qs, T, cubes, walk_stats)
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
    sim_time = sum(m.get("sim_time_s", 0.0) for m in moves)
    wall = time.perf_counter() - wall0
    out: dict[str, Any] = dict(
        format="recon-execution/1",
        task=task.name,
        walking="kinematic",
        success=failed is None and final["within_tolerance"],
        moves_total=len(plan.moves),
        moves_done=sum(m["success"] for m in moves),
        failed_move=None if failed is None else failed[0],
        reason=None if failed is None else failed[1],
        moves=moves,
        final=final,
        totals=dict(
            sim_time_s=sim_time,
            wall_time_s=wall,
            sim_to_wall=sim_time / wall if wall > 0 else None,
            walking_steps=sum(m.get("walk", {}).get("steps", 0) for m in moves),
            walking_time_s=sum(m.get("walk", {}).get("time_s", 0.0) for m in moves),
        ),
    )
    if video is not None and frames:
        _write_video(video, frames)
    if report is not None:
        write_json_atomic(report, out)
    return out

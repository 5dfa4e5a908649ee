"""Geometry of one handling episode, solved in numpy before any simulation.

Where the arm stands (a free face that stays free after the move), which face of the module foot_b
grasps, the roll and IK branch, and the joint path along the handling path of the paper's Fig. 11
(retreat along the grasped interface normal, swing, dock along the target normal): every candidate is
checked for IK along the whole path and for collisions (links against the other modules and the
carried module, the arm against itself, the carried module against the structure); the candidate
with the least joint travel wins, so the choice is deterministic.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cache

import numpy as np

from maniskill_recon.assets import ASSETS_DIR, bundled_task, default_task
from maniskill_recon.kinematics import MODULE_EDGE_M, fk_batch, ik
from maniskill_recon.kinematics.constants import JOINT_VELOCITY_RAD_S
from maniskill_recon.model import Configuration, Move, Task
from maniskill_recon.model.files import load_task
from maniskill_recon.model.orientation import DIRECTION_TUPLES, ROTATION_FACES, ROTATION_MATRICES
from maniskill_recon.motion import HandlingPath, chain_collides, face_frame, handling_path, self_collides
from maniskill_recon.motion.surface_map import COLLISION_MARGIN_M, chain_samples

L = MODULE_EDGE_M
MESH_DIR = ASSETS_DIR / "modules"
#: Largest joint step between the collision-checked samples of the swing (a straight joint line).
SWING_STEP_RAD = 0.02
#: Points 2 mm inside the surface of a module (a 5 x 5 x 5 grid's outer shell), module frame.
_g = np.stack(np.meshgrid(*[np.linspace(-1.0, 1.0, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
_SHELL = _g[np.abs(_g).max(axis=1) == 1.0] * (L / 2 - 2e-3)


def pose_matrix(cell: tuple[int, int, int], orientation: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = ROTATION_MATRICES[orientation]
    T[:3, 3] = np.asarray(cell, dtype=float) * L
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _neighbour(cell: tuple[int, int, int], direction: int) -> tuple[int, int, int]:
    dx, dy, dz = DIRECTION_TUPLES[direction]
    return (cell[0] + dx, cell[1] + dy, cell[2] + dz)


@dataclass(frozen=True)
class HandlingSetup:
    """One solved handling episode; poses are 4x4 world transforms unless said otherwise.

    ``base``: ``(module id, local face)`` foot_a stands on. ``grasp_face``: the moved module's
    local face foot_b docks on (free before and after the move). ``grasp_frames``: the 4 foot
    frames on it at the pick (one per 90-degree roll); ``module_in_foot[r]``: the module's pose in
    foot_b's frame when latched with roll ``r``. ``path``: the Fig. 11 handling path (foot_a frame)
    with roll ``roll``; ``durations``: its (retreat, swing, dock) times in seconds.
    """

    move: Move
    module_index: int
    base: tuple[int, int]
    grasp_face: int
    roll: int
    base_pose: np.ndarray
    goal_pose: np.ndarray
    grasp_frames: np.ndarray
    module_in_foot: np.ndarray
    path: HandlingPath
    durations: tuple[float, float, float]

    @property
    def init_qpos(self) -> np.ndarray:
        """Episode start: foot_b retreated from the grasp face along its normal (pose P1)."""
        return self.path.q_key[1]

    def joint_targets(self, dt: float, settle_steps: int = 20, velocities: bool = False) -> np.ndarray:
        """Scripted episode, one row per control step: ``(N, 5)`` ``pd_joint_pos`` targets, or
        with ``velocities`` ``(N, 10)`` ``pd_joint_pos_vel`` targets (no damping lag).

        The retreat line played backwards (approach), a pause for the latch, the handling path
        (retreat, swing, dock), then ``settle_steps`` holding the docking pose.
        """
        full = self.path.trajectory(dt, self.durations)
        n = int(np.count_nonzero(full.t <= self.durations[0] + 1e-9))
        hold, settle = np.zeros((settle_steps // 2, 5)), np.zeros((settle_steps, 5))
        q = np.concatenate([full.q[:n][::-1], hold + full.q[0], full.q, settle + full.q[-1]])
        qd = np.concatenate([-full.qd[:n][::-1], hold, full.qd, settle])
        return np.hstack([q, qd]) if velocities else q


def _duration(q: np.ndarray) -> float:
    """Quintic segment time keeping the peak joint speed (15/8 of the mean) under the limit."""
    travel = np.maximum(np.abs(q[-1] - q[0]), np.abs(np.diff(q, axis=0)).sum(axis=0))
    return max(1.0, 1.2 * 1.875 * float(np.max(travel / np.asarray(JOINT_VELOCITY_RAD_S))))


def _collides(q: np.ndarray, P_base: np.ndarray, obstacles: np.ndarray, in_foot: np.ndarray) -> bool:
    """Whether any configuration ``q`` (``(N, 5)``) collides: links with the other modules
    (:func:`chain_collides`), links and feet with each other, links with the carried module (held
    at ``in_foot`` in foot_b's frame), or the carried module with the other modules (shell points
    inside a cube; a cheap approximation that misses grazing corner contacts)."""
    if chain_collides(P_base, q, obstacles).any() or self_collides(q).any():
        return True
    M = fk_batch(q) @ in_foot  # carried module in foot_a's frame, (N, 4, 4)
    local = np.einsum("nji,nsj->nsi", M[:, :3, :3], chain_samples(q) - M[:, None, :3, 3])
    gap = np.maximum(np.abs(local) - L / 2, 0.0)
    if (np.einsum("nsi,nsi->ns", gap, gap) < COLLISION_MARGIN_M**2).any():
        return True
    W = P_base @ M
    shell = np.einsum("nij,sj->nsi", W[:, :3, :3], _SHELL) + W[:, None, :3, 3]
    inside = np.abs(shell[:, :, None] - obstacles[None, None]).max(axis=-1) < L / 2
    return bool(inside.any())


def _paths(
    T_pick: np.ndarray, T_place: np.ndarray
) -> list[tuple[float, np.ndarray, HandlingPath, np.ndarray]]:
    """``(joint travel, all samples, path, swing samples)`` of the Fig. 11 path from every IK
    branch at the pick (none when the place pose is out of reach or IK fails along the lines)."""
    out = []
    if len(ik(T_place)) == 0:
        return out
    for q0 in ik(T_pick):
        try:
            path = handling_path(T_pick, T_place, d=L, q_start=q0)
        except ValueError:
            continue
        n = int(np.ceil(np.abs(path.q_key[2] - path.q_key[1]).max() / SWING_STEP_RAD)) + 2
        swing = np.linspace(path.q_key[1], path.q_key[2], n)
        qs = np.concatenate([path.retreat, swing, path.dock])
        out.append((float(np.abs(np.diff(qs, axis=0)).sum()), qs, path, swing))
    return out


def plan_handling(
    config: Configuration, move: Move, base_face: tuple[int, int] | None = None
) -> HandlingSetup:
    """Choose the base face, grasp face and roll, and plan the joint path of one handling move.

    Every free face of the structure that stays free after the move (or only ``base_face``) is
    tried with every grasp face, foot_b roll and IK branch at the pick; a candidate needs a Fig. 11
    path whose IK never fails and that is collision-free (:func:`_collides`). The arm does not
    walk: a move that no single base face serves is refused. The least joint travel wins (ties:
    id/face/roll/branch order), so the choice is deterministic. Raises ``ValueError`` when the
    move is illegal or no candidate works.
    """
    after = config.apply(move)  # raises ValueError for an illegal move
    i = config.ids.index(move.module)
    start, dest, o_s, o_t = config.cells[i], after.cells[i], config.orientations[i], after.orientations[i]
    grasps = [
        g
        for g in range(6)
        if _neighbour(start, ROTATION_FACES[o_s][g]) not in config.cells
        and _neighbour(dest, ROTATION_FACES[o_t][g]) not in after.cells
    ]
    M_s, M_t = pose_matrix(start, o_s), pose_matrix(dest, o_t)
    obstacles = np.array([c for n, c in enumerate(config.cells) if n != i], dtype=float) * L
    occupied = set(config.cells) | set(after.cells)
    bases = [
        (p, f)
        for p in range(len(config))
        for f in range(6)
        if p != i
        and _neighbour(config.cells[p], ROTATION_FACES[config.orientations[p]][f]) not in occupied
        and (base_face is None or (config.ids[p], f) == tuple(base_face))
    ]
    if not bases:
        raise ValueError(f"base face {base_face} is not a free face of a module that stays put")
    candidates = []
    for p, f in bases:
        P_base = face_frame(config.cells[p], ROTATION_FACES[config.orientations[p]][f])
        for g in grasps:
            frames = np.stack([face_frame(start, ROTATION_FACES[o_s][g], r) for r in range(4)])
            for r in range(4):
                T_pick, T_place = _inv(P_base) @ frames[r], _inv(P_base) @ M_t @ _inv(M_s) @ frames[r]
                for cost, qs, path, swing in _paths(T_pick, T_place):
                    meta = ((config.ids[p], f), P_base, g, frames, r)
                    candidates.append((cost, len(candidates), qs, path, swing, meta))
    # Cheapest first; the (costly) collision test runs only until one candidate passes it.
    candidates.sort(key=lambda c: c[:2])

    def clear(c: tuple) -> bool:
        qs, path, (_, P_base, _, frames, r) = c[2], c[3], c[5]
        # The approach (the retreat line played backwards) happens with the module still in place.
        approach_hits = chain_collides(P_base, path.retreat, M_s[None, :3, 3]).any()
        return not approach_hits and not _collides(qs, P_base, obstacles, _inv(frames[r]) @ M_s)

    chosen = next(filter(clear, candidates), None)
    if chosen is None:
        raise ValueError(f"no base face from which walker5 can carry out {move} without collisions")
    _, _, _, path, swing, (base, P_base, g, frames, r) = chosen
    in_foot = np.stack([_inv(F) @ M_s for F in frames])
    durations = (_duration(path.retreat), _duration(swing), _duration(path.dock))
    return HandlingSetup(move, i, base, g, r, P_base, M_t, frames, in_foot, path, durations)


@cache
def best_first_move(task: Task) -> Move:
    """First move of the ``best`` plan (cached: planning the default task takes seconds)."""
    from maniskill_recon.planners import plan

    result = plan(task, "best")
    if result.plan is None or not result.plan.moves:
        raise ValueError(f"the best planner found no move for task {task.name!r}")
    return result.plan.moves[0]


def resolve_task(task: Task | str | os.PathLike[str] | None) -> Task:
    """A Task, a bundled task name (``"default16"``), a recon-task/1 file, or the default task."""
    if task is None:
        return default_task()
    if isinstance(task, Task):
        return task
    if isinstance(task, str) and os.sep not in task and not task.endswith(".json"):
        return bundled_task(task)
    return load_task(task)

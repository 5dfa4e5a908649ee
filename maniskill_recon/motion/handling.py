"""Geometry of one handling episode, solved in numpy before any simulation.

Where the arm stands (a free face that stays free after the move), which face of the module foot_b
grasps, the roll and IK branch, and the joint path along the handling path of the paper's Fig. 11
(retreat along the grasped interface normal, swing, dock along the target normal): every candidate is
checked for IK along the whole path and for collisions (links against the other modules and the
carried module, the arm against itself, the carried module against the structure); the candidate
with the least joint travel wins, so the choice is deterministic. When every straight joint-space
swing collides, the swing may pass through via postures (raised at both ends, or through the upright
arm): :func:`detours`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from maniskill_recon.assets import module_mass
from maniskill_recon.kinematics import LINK_LENGTHS_M, MODULE_EDGE_M, fk_batch, ik
from maniskill_recon.kinematics.constants import FOOT_PLATE_SIZE_M, LINK_RADIUS_M
from maniskill_recon.model import Configuration, Move
from maniskill_recon.model.orientation import DIRECTION_TUPLES, ROTATION_FACES, ROTATION_MATRICES
from maniskill_recon.motion.arm_geometry import (
    COLLISION_MARGIN_M,
    PLANNING_CLEARANCE_M,
    chain_collides,
    chain_segments,
    joint_positions,
)
from maniskill_recon.motion.collision import (
    box_box_distance,
    box_box_gap,
    segment_box_distance,
    swept_samples,
)
from maniskill_recon.motion.self_collision import self_collides
from maniskill_recon.motion.surface_map import face_frame
from maniskill_recon.motion.timing import durations_of
from maniskill_recon.motion.trajectory import HandlingPath, cartesian_line, handling_path, translated

L = MODULE_EDGE_M
_HALF = L / 2
#: Largest distance any point of the arm, its hubs, foot_b's plate or a carried module can travel
#: between two collision-checked samples of a handling path: at most twice the clearance, so a
#: sample clear by :data:`PLANNING_CLEARANCE_M` keeps every point between it and its neighbours
#: out of contact (each point is within half a step of a sample).
SWEEP_STEP_M = 2 * PLANNING_CLEARANCE_M
#: A carried module's farthest point from foot_b's frame origin (the grasp face centre): a far
#: corner, ``sqrt((L/2)^2 + (L/2)^2 + L^2)``, plus a tube radius for the link at the plate.
_LOAD_M = math.sqrt(1.5) * L + LINK_RADIUS_M
#: ``R_k``: largest distance from joint k's axis of a point that joint k moves (the links beyond
#: it, and the load), bounding every point's speed by ``sum_k R_k |dq_k|``.
PAYLOAD_REACH_M = (
    np.array(
        [sum(LINK_LENGTHS_M[1:]), sum(LINK_LENGTHS_M[1:]), sum(LINK_LENGTHS_M[2:]), LINK_LENGTHS_M[3], 0.0]
    )
    + _LOAD_M
)
#: ``R_k`` of the bare arm: the links beyond joint k and foot_b's plate (half-diagonal 0.21 m).
ARM_REACH_M = PAYLOAD_REACH_M - _LOAD_M + 0.25
#: How far from the retreated pose P1 and the pose P2 above the target the swing's carried module
#: may touch (not penetrate) its neighbours, as on the lines: one sweep step plus the clearance.
DOCK_WINDOW_M = SWEEP_STEP_M + PLANNING_CLEARANCE_M
#: On the retreat and dock lines a carried module may sink this far into a neighbour's face in
#: the planning model (numerical slack of an exact slide along it).
DOCK_PENETRATION_M = 1e-4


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
    with roll ``roll``; ``load``: ``(module pose in foot_b's frame, mass kg, inertia)`` of the
    carried module (what the durations are timed for); ``durations``: the path's retreat, swing
    segment(s) and dock times in seconds, computed on first use (the planners ask for many setups
    and time none of them).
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
    load: tuple[np.ndarray, float, np.ndarray]
    _durations: tuple[float, ...] | None = field(default=None, repr=False, compare=False)

    @property
    def durations(self) -> tuple[float, ...]:
        if self._durations is None:
            object.__setattr__(self, "_durations", durations_of(self.path, self.load))
        assert self._durations is not None
        return self._durations

    @property
    def init_qpos(self) -> np.ndarray:
        """Episode start: foot_b retreated from the grasp face along its normal (pose P1)."""
        return self.path.q_key[1]

    def rebased(self, root: np.ndarray) -> HandlingSetup:
        """The same carry with foot_a at ``root`` (a world frame) instead of ``base_pose``: the
        measured root of a walking arm, within millimetres of the face. foot_b's world path is
        unchanged (its joints re-solved: :meth:`HandlingPath.rebased`); so are the durations."""
        root = np.asarray(root, dtype=float)
        moved = self.path.rebased(_inv(root) @ self.base_pose)
        return replace(self, base_pose=root, path=moved, _durations=self.durations)

    def latch_step(self, dt: float, settle_steps: int = 20) -> int:
        """The row of :meth:`joint_targets` where the carry begins: after the approach and the
        pause for the latch."""
        full = self.path.trajectory(dt, self.durations)
        return int(np.count_nonzero(full.t <= self.durations[0] + 1e-9)) + settle_steps // 2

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


def _carried_clear(M: np.ndarray, obstacles: np.ndarray, clearance: float) -> bool:
    """Whether the carried module at world poses ``M`` (``(N, 4, 4)``) stays ``clearance`` from
    every obstacle cube (axis-aligned in the world), exactly: a negative ``clearance`` allows that
    much penetration depth. The separating-axis gap decides wherever it is conclusive; the exact
    box-box distance the rest."""
    if len(obstacles) == 0 or len(M) == 0:
        return True
    centres = M[:, :3, 3]
    near = np.linalg.norm(centres[:, None] - obstacles[None], axis=-1) < math.sqrt(3) * L + clearance + 1e-9
    n, k = np.nonzero(near)
    if len(n) == 0:
        return True
    gap = box_box_gap(M[n, :3, :3], centres[n], _HALF, np.eye(3), obstacles[k], _HALF)
    if clearance <= 0.0 or (gap < 0.0).any():
        return bool((gap >= clearance).all())
    unsure = gap < clearance  # apart, but the gap only bounds the distance from below
    d = box_box_distance(
        M[n[unsure], :3, :3], centres[n[unsure]], _HALF, np.eye(3), obstacles[k[unsure]], _HALF
    )
    return bool((d >= clearance).all())


def _links_clear_of(M_local: np.ndarray, q: np.ndarray, margin: float) -> bool:
    """Whether the arm's checked segments stay ``margin`` from the carried module's box, given
    in foot_a's frame at each posture (``M_local``, ``(N, 4, 4)``)."""
    a, b = chain_segments(q)  # (N, 7, 3)
    R, t = M_local[:, None, :3, :3], M_local[:, None, :3, 3]
    a_l = np.einsum("nsji,nsj->nsi", R, a - t)
    b_l = np.einsum("nsji,nsj->nsi", R, b - t)
    return bool((segment_box_distance(a_l, b_l, L / 2) >= margin).all())


def contact_window(centres: np.ndarray, n_retreat: int, n_swing: int) -> np.ndarray:
    """``(N,)`` where the carried module (centres along retreat, swing, dock samples) may touch,
    not penetrate, its neighbours: on the lines, and on the swing within :data:`DOCK_WINDOW_M` of
    the lines' ends (it leaves P1 and reaches P2 next to the lattice cells of the lines)."""
    n0, n1 = n_retreat, n_retreat + n_swing
    near_end = np.minimum(
        np.linalg.norm(centres - centres[n0 - 1], axis=-1), np.linalg.norm(centres - centres[n1], axis=-1)
    )
    window = np.ones(len(centres), dtype=bool)
    window[n0:n1] = near_end[n0:n1] < DOCK_WINDOW_M
    return window


def _collides(
    qs: tuple[np.ndarray, np.ndarray, np.ndarray],
    P_base: np.ndarray,
    obstacles: np.ndarray,
    in_foot: np.ndarray,
) -> bool:
    """Whether the handling path (its retreat, swing and dock samples) collides in the exact model:
    links with the other modules (:func:`chain_collides`), the arm with itself, the links with the
    carried module (held at ``in_foot`` in foot_b's frame), and the carried module with the other
    modules (box-box). On the swing every distance must exceed :data:`PLANNING_CLEARANCE_M`; on
    the retreat and dock lines the carried module slides along the faces of its neighbours by
    design (a translation into a free cell), so there, and on the swing within
    :data:`DOCK_WINDOW_M` of the lines' ends, it only must not penetrate them by more than
    :data:`DOCK_PENETRATION_M` (the expected-contact window)."""
    retreat, swing, dock = qs
    q = np.concatenate(qs)
    if chain_collides(P_base, q, obstacles).any() or self_collides(q).any():
        return True
    M_local = fk_batch(q) @ in_foot  # carried module in foot_a's frame, (N, 4, 4)
    if not _links_clear_of(M_local, q, COLLISION_MARGIN_M):
        return True
    W = P_base @ M_local
    window = contact_window(W[:, :3, 3], len(retreat), len(swing))
    return not (
        _carried_clear(W[~window], obstacles, PLANNING_CLEARANCE_M)
        and _carried_clear(W[window], obstacles, -DOCK_PENETRATION_M)
    )


#: Corners of the space a load held at foot_b can occupy (foot_b frame: the module lies on the
#: plate's face side, z in [-L, 0]); a bare foot plate lies inside it too.
LOAD_CORNERS = np.array([[x, y, z, 1.0] for x in (-L / 2, L / 2) for y in (-L / 2, L / 2) for z in (-L, 0.0)])
#: Corners of foot_b's bare plate (foot_b frame, z in [0, thickness]): what walking moves.
_PX, _PY, _PZ = (s / 2 for s in FOOT_PLATE_SIZE_M)
PLATE_CORNERS = np.array([[x, y, z, 1.0] for x in (-_PX, _PX) for y in (-_PY, _PY) for z in (0.0, 2 * _PZ)])


def max_point_step(qs: np.ndarray, corners: np.ndarray = LOAD_CORNERS) -> float:
    """Largest displacement between consecutive postures ``qs`` of any point of the links' axes
    and of the box with ``corners`` at foot_b (a load by default; :data:`PLATE_CORNERS` for a
    bare foot). A rigid body's displacement is affine in the point, so its largest is at a
    vertex: the joints and the box corners. Plus the tube radius times the largest joint step
    (the tubes' surface turns about their axes)."""
    J = joint_positions(qs)
    C = (fk_batch(qs) @ corners.T)[:, :3].swapaxes(1, 2)
    pts = np.concatenate([J, C], axis=1)
    moved = np.linalg.norm(np.diff(pts, axis=0), axis=-1).max()
    dq = np.abs((np.diff(qs, axis=0) + np.pi) % (2 * np.pi) - np.pi)  # roll joints wrap at +-pi
    return float(moved + LINK_RADIUS_M * dq.sum(axis=1).max())


#: The most samples :func:`dense_line` tries (a 2.5 m line at 1 cm steps needs about 250).
MAX_LINE_SAMPLES = 2000


def dense_line(
    T0: np.ndarray,
    T1: np.ndarray,
    q0: np.ndarray,
    corners: np.ndarray = LOAD_CORNERS,
    guide: np.ndarray | None = None,
    roll_stops: bool = False,
    step_m: float = SWEEP_STEP_M,
) -> np.ndarray:
    """The Cartesian line ``T0 -> T1`` (from IK branch ``q0``, on the branches of the ``guide``
    line when given: a handling path's own coarse line, which its executed line follows too),
    sampled until no point of the arm or of the box with ``corners`` at foot_b (a load by
    default) moves more than ``step_m`` between two samples (:func:`max_point_step`).
    Raises ``ValueError`` where IK fails on the line, and where no sampling up to
    :data:`MAX_LINE_SAMPLES` meets the step: the IK branch jumps on the way (a joint limit or a
    singularity), so the line is no continuous motion of the arm."""
    n = 11
    while True:
        line = cartesian_line(T0, T1, n, q0, guide, roll_stops)
        step = max_point_step(line, corners)
        if step <= step_m:
            return line
        if n >= MAX_LINE_SAMPLES:
            raise ValueError(f"the line leaves its IK branch ({step * 1e3:.0f} mm jump at {n} samples)")
        n = min(MAX_LINE_SAMPLES, int(np.ceil((n - 1) * 1.2 * step / step_m)) + 1)


def swing_samples(path: HandlingPath) -> np.ndarray:
    """The swing's collision samples: each straight joint-space segment between its knots sampled
    by :func:`swept_samples` so that nothing passes between two samples."""
    knots = path.swing_knots
    parts = [
        swept_samples(a, b, PAYLOAD_REACH_M, SWEEP_STEP_M) for a, b in zip(knots[:-1], knots[1:], strict=True)
    ]
    return np.concatenate([parts[0], *[p[1:] for p in parts[1:]]])


def _travel(path: HandlingPath, swing: np.ndarray) -> float:
    return float(np.abs(np.diff(np.concatenate([path.retreat, swing, path.dock]), axis=0)).sum())


def _paths(T_pick: np.ndarray, T_place: np.ndarray) -> list[tuple[float, HandlingPath, np.ndarray]]:
    """``(joint travel, path, swing samples)`` of the Fig. 11 path from every IK branch at the
    pick (none when the place pose is out of reach or IK fails along the lines), with the
    straight joint-space swing."""
    out = []
    if len(ik(T_place)) == 0:
        return out
    for q0 in ik(T_pick):
        try:
            path = handling_path(T_pick, T_place, d=L, q_start=q0)
        except ValueError:
            continue
        swing = swing_samples(path)
        out.append((_travel(path, swing), path, swing))
    return out


#: How far beyond P1 / P2 a detour raises the carried module along the interface normals.
DETOUR_LIFTS_M = (L, 2 * L)


def detours(path: HandlingPath) -> list[tuple[float, HandlingPath, np.ndarray]]:
    """The via-posture variants of a straight handling path, for when its swing collides: the
    swing raised by each of :data:`DETOUR_LIFTS_M` at both ends (vias: IK of P1 and P2 moved out
    along their normals, on the path's branch), and the swing through the upright arm (pitch
    joints at zero, the roll joints half-way). ``(joint travel, path, swing samples)`` each, for
    the lifts whose IK holds."""
    out = []
    P1, P2 = path.poses[1], path.poses[2]
    for h in DETOUR_LIFTS_M:
        try:
            up = cartesian_line(P1, translated(P1, h * P1[:3, 2]), 11, path.q_key[1])[-1]
            down = cartesian_line(P2, translated(P2, h * P2[:3, 2]), 11, path.q_key[2])[-1]
        except ValueError:
            continue
        out.append(replace(path, vias=np.stack([up, down])))
    mid = (path.q_key[1] + path.q_key[2]) / 2
    out.append(replace(path, vias=np.array([[mid[0], 0.0, 0.0, 0.0, mid[4]]])))
    return [(_travel(p, sw), p, sw) for p in out for sw in [swing_samples(p)]]


def move_options(
    config: Configuration, move: Move, base_face: tuple[int, int] | None = None
) -> tuple[int, tuple[int, int, int], list[int], np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """What a carry of ``move`` may use: ``(module position, its cell, grasp faces free before and
    after, its pose before, its pose after, base faces (position, local face))``; the bases are the
    free faces of the other modules that stay free after the move (or only ``base_face``). Raises
    ``ValueError`` for an illegal move or a ``base_face`` that is not such a face."""
    after = config.apply(move)  # raises ValueError for an illegal move
    i = config.ids.index(move.module)
    start, dest, o_s, o_t = config.cells[i], after.cells[i], config.orientations[i], after.orientations[i]
    grasps = [
        g
        for g in range(6)
        if _neighbour(start, ROTATION_FACES[o_s][g]) not in config.cells
        and _neighbour(dest, ROTATION_FACES[o_t][g]) not in after.cells
    ]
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
    return i, start, grasps, pose_matrix(start, o_s), pose_matrix(dest, o_t), bases


def plan_handling(
    config: Configuration, move: Move, base_face: tuple[int, int] | None = None
) -> HandlingSetup:
    """Choose the base face, grasp face and roll, and plan the joint path of one handling move.

    Every free face of the structure that stays free after the move (or only ``base_face``) is
    tried with every grasp face, foot_b roll and IK branch at the pick; a candidate needs a Fig. 11
    path whose IK never fails and that is collision-free (:func:`_collides`). When no candidate's
    straight swing is free, a second pass tries the same candidates with their via-posture
    detours (:func:`detours`). The arm does not walk: a move that no single base face serves is
    refused. The least joint travel wins (ties:
    id/face/roll/branch order), so the choice is deterministic. Raises ``ValueError`` when the
    move is illegal or no candidate works.
    """
    i, start, grasps, M_s, M_t, bases = move_options(config, move, base_face)
    obstacles = np.array([c for n, c in enumerate(config.cells) if n != i], dtype=float) * L
    candidates = []
    for p, f in bases:
        P_base = face_frame(config.cells[p], ROTATION_FACES[config.orientations[p]][f])
        for g in grasps:
            frames = np.stack(
                [face_frame(start, ROTATION_FACES[config.orientations[i]][g], r) for r in range(4)]
            )
            for r in range(4):
                T_pick, T_place = _inv(P_base) @ frames[r], _inv(P_base) @ M_t @ _inv(M_s) @ frames[r]
                for cost, path, swing in _paths(T_pick, T_place):
                    meta = ((config.ids[p], f), P_base, g, frames, r)
                    candidates.append((cost, len(candidates), path, swing, meta))
    # Cheapest first; the (costly) collision test runs only until one candidate passes it.
    candidates.sort(key=lambda c: c[:2])

    def clear(c: tuple) -> bool:
        path, swing, (_, P_base, _, frames, r) = c[2], c[3], c[4]
        in_foot = _inv(frames[r]) @ M_s
        # A cheap first pass on a subset of the samples rejects most candidates (a collision
        # there is a collision of the path); only a survivor gets the dense lines and every sample.
        coarse = (path.retreat, swing[:: max(1, len(swing) // 40)], path.dock)
        if chain_collides(P_base, path.retreat, M_s[None, :3, 3]).any() or _collides(
            coarse, P_base, obstacles, in_foot
        ):
            return False
        retreat = dense_line(path.poses[0], path.poses[1], path.q_key[0], guide=path.retreat)
        dock = dense_line(path.poses[2], path.poses[3], path.q_key[2], guide=path.dock)
        # The approach (the retreat line played backwards) happens with the module still in place.
        approach_hits = chain_collides(P_base, retreat, M_s[None, :3, 3]).any()
        return not approach_hits and not _collides((retreat, swing, dock), P_base, obstacles, in_foot)

    chosen = next(filter(clear, candidates), None)
    if chosen is None:
        # every straight swing collides: the same candidates with their via-posture detours
        rerouted: list[tuple] = []
        for c in candidates:
            for cost, p, sw in detours(c[2]):
                rerouted.append((cost, len(rerouted), p, sw, c[4]))
        rerouted.sort(key=lambda c: c[:2])
        chosen = next(filter(clear, rerouted), None)
    if chosen is None:
        raise ValueError(f"no base face from which walker5 can carry out {move} without collisions")
    _, _, path, swing, (base, P_base, g, frames, r) = chosen
    in_foot = np.stack([_inv(F) @ M_s for F in frames])
    load = (in_foot[r], *module_mass(config.types[i]))
    return HandlingSetup(move, i, base, g, r, P_base, M_t, frames, in_foot, path, load)

"""Cartesian trajectories of the walking arm (paper section IV.B.2, eq. 6 and Fig. 11).

* the quintic joint trajectories of eq. (6) are in :mod:`.quintic`;
* :func:`cartesian_line`: a straight line of foot_b poses solved with the closed-form IK.
* :func:`handling_path`: the Fig. 11 handling motion (retreat, swing, dock).

All poses are foot_b in foot_a's frame, as taken by :func:`~maniskill_recon.kinematics.ik`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, MODULE_EDGE_M, fk_batch, ik, ik_batch
from maniskill_recon.kinematics.closed_form import A4, SINGULAR_TOL_M
from maniskill_recon.motion.quintic import (
    JointTrajectory,
    joint_trajectory,
    quintic,
    quintic_eval,
    sample_times,
)


# -- rotations ---------------------------------------------------------------------------------
def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rot_log(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector ``w`` with ``exp(hat(w)) = R`` (``|w| <= pi``), robust near 0 and pi."""
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-9:
        return vee / 2.0
    if np.pi - angle < 1e-6:
        # sin(angle) ~ 0: read the axis from R + I = 2 a a^T (+ O(pi - angle)) instead.
        M = (R + np.eye(3)) / 2.0
        col = int(np.argmax(np.diag(M)))
        axis = M[:, col] / np.sqrt(M[col, col])
        return angle * (axis if axis @ vee >= 0 else -axis)
    return angle / (2.0 * np.sin(angle)) * vee


def rot_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3) + _hat(w)
    K = _hat(w / angle)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Pose at fraction ``s``: linear in position, geodesic (axis-angle, = slerp) in rotation."""
    T = np.eye(4)
    T[:3, :3] = T0[:3, :3] @ rot_exp(s * rot_log(T0[:3, :3].T @ T1[:3, :3]))
    T[:3, 3] = (1.0 - s) * T0[:3, 3] + s * T1[:3, 3]
    return T


#: Two IK slots whose joint distances to the reference differ by less than this are a tie (the
#: stretched arm, q3 = 0, leaves a lattice pose on both elbow branches equally near): the first
#: slot in ik's order wins, not the last bit of the trigonometry (which differs between CPUs).
TIE_RAD = 1e-6


def nearest_slot(d: np.ndarray, axis: int = -1) -> np.ndarray:
    """``argmin(d, axis)``, ties within :data:`TIE_RAD` to the lowest index (``inf``: invalid)."""
    return np.argmax(d <= d.min(axis=axis, keepdims=True) + TIE_RAD, axis=axis)


def _singular(T: np.ndarray) -> np.ndarray:
    """``(B,)`` whether j1 is free at the poses ``T`` (``(B, 4, 4)``): the wrist centre and
    foot_b's axis both on foot_a's axis, where IK takes j1 from the reference posture."""
    w = T[:, :3, 3] + A4 * T[:, :3, 2]
    u = A4 * T[:, :2, 2]
    return (w[:, :2] ** 2 + u**2).sum(axis=1) <= SINGULAR_TOL_M * SINGULAR_TOL_M


def solve_poses(
    poses: Sequence[np.ndarray] | np.ndarray,
    q_ref: ArrayLike,
    what: str = "pose",
    refs: np.ndarray | None = None,
    roll_stops: bool = False,
) -> np.ndarray:
    """IK of each pose, taking the branch nearest the previous solution (``(n, 5)``), or nearest
    ``refs[k]`` for pose ``k`` when per-pose references are given (:func:`guide_refs`).
    ``roll_stops``: a roll joint may stay at its +-pi stop (:func:`_at_roll_stops`): for motions
    that start from a measured or re-rooted posture standing there.

    The distance is the plain (unwrapped) joint difference: every joint is limited to at most
    ``[-pi, pi]``, so a joint cannot pass through +-pi and the wrapped distance would be wrong.
    All poses are solved in one batch; only singular ones (j1 free, taken from the previous
    solution) are solved one by one.
    """
    P = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    sols, valid = ik_batch(P)
    singular = _singular(P)
    prev = np.asarray(q_ref, dtype=float).reshape(5)
    n = len(P)
    out = np.empty((n, 5))
    # Most steps are "plain": the batch's solutions are the candidates, whatever the reference (no
    # roll joint near its stop). Their choices come from one batched table: against refs[k], or,
    # chained, the slot nearest each slot of the step before. The others (singular, or a
    # candidate by a roll stop with roll_stops) are solved one by one as below. Same answers
    # (same arithmetic per candidate) as solving every step one by one.
    plain = ~singular
    if roll_stops:
        near_stop = np.abs(sols[:, :, list(_ROLLS)]) >= np.pi - _PLAIN_ROLL_MARGIN_RAD  # NaN: False
        plain &= ~near_stop.any(axis=(1, 2))
    if refs is not None:
        d = np.linalg.norm(sols - np.asarray(refs, dtype=float)[:, None, :], axis=-1)
        ref_choice = nearest_slot(np.where(valid, d, np.inf), axis=1).tolist()
    elif n > 1:
        d = np.linalg.norm(sols[1:, :, None, :] - sols[:-1, None, :, :], axis=-1)  # (n-1, i at k, j at k-1)
        chain = nearest_slot(np.where(valid[1:, :, None], d, np.inf), axis=1).tolist()
    has = valid.any(axis=1).tolist()
    plain_l = plain.tolist()
    slot: int | None = None  # the slot taken at the step before, when it was plain
    for k in range(n):
        if plain_l[k]:
            if not has[k]:
                raise ValueError(f"{what} unreachable at step {k}")
            if refs is not None:
                slot = ref_choice[k]
            elif slot is not None:
                slot = chain[k - 1][slot]
            else:
                cand = sols[k][valid[k]]
                slot = int(nearest_slot(np.linalg.norm(cand - prev, axis=1)))
            prev = out[k] = sols[k, slot]
            continue
        slot = None
        ref = prev if refs is None else refs[k]
        cand = ik(P[k], q_ref=ref) if singular[k] else sols[k][valid[k]]
        if len(cand) == 0:
            raise ValueError(f"{what} unreachable at step {k}")
        if roll_stops:
            cand = _at_roll_stops(cand, ref)
        prev = out[k] = cand[int(nearest_slot(np.linalg.norm(cand - ref, axis=1)))]
    return out


#: A roll joint standing at its +-pi stop: IK reports the angle in ``[-pi, pi)``, so a hair past
#: -pi reads as +pi - hair, 2 pi away. Within this of the stop it is the stop itself.
ROLL_STOP_SLACK_RAD = 1e-6
_ROLLS = (0, 4)
#: solve_poses solves a step one by one when a candidate's roll is this near its stop (a wide
#: margin around the slack: only there can :func:`_at_roll_stops` add a solution)
_PLAIN_ROLL_MARGIN_RAD = 1e-4


def _at_roll_stops(cand: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``cand`` plus, for each solution with a roll joint read on the far side of the +-pi wrap
    from ``ref`` but within :data:`ROLL_STOP_SLACK_RAD` of the stop on ``ref``'s side, that
    solution at the stop (the same pose: without it the nearest branch would be another one)."""
    alt = cand.copy()
    changed = np.zeros(len(cand), dtype=bool)
    for j in _ROLLS:
        lo, hi = JOINT_LIMITS_RAD[j]
        shifted = alt[:, j] - 2.0 * np.pi * np.round((alt[:, j] - ref[j]) / (2.0 * np.pi))
        near = (
            (shifted != alt[:, j])
            & (shifted >= lo - ROLL_STOP_SLACK_RAD)
            & (shifted <= hi + ROLL_STOP_SLACK_RAD)
        )
        alt[near, j] = np.clip(shifted[near], lo, hi)
        changed |= near
    return np.vstack([cand, alt[changed]]) if changed.any() else cand


def guide_refs(guide: np.ndarray, s: ArrayLike) -> np.ndarray:
    """The joints of ``guide`` (samples of a line, uniform in its parameter on ``[0, 1]``)
    interpolated at ``s``: per-pose IK references that keep a resampled line on the guide's
    branches.

    Nearest-to-the-previous-sample alone is not enough where a line starts at a singular posture
    (the arm stretched, q3 = 0): there both elbow branches leave the start equally near it, and
    which one a line takes depends on its first step, so the checked line and the executed one
    (other sample counts, quintic timing) could fold the arm different ways.
    """
    g = np.asarray(guide, dtype=float)
    x = np.clip(np.asarray(s, dtype=float), 0.0, 1.0) * (len(g) - 1)
    k = np.minimum(x.astype(int), len(g) - 2)
    w = (x - k)[:, None]
    return (1.0 - w) * g[k] + w * g[k + 1]


def cartesian_line(
    T0: np.ndarray,
    T1: np.ndarray,
    n: int,
    q_ref: ArrayLike,
    guide: np.ndarray | None = None,
    roll_stops: bool = False,
) -> np.ndarray:
    """Joint vectors (``(n, 5)``) along the straight foot_b line from ``T0`` to ``T1`` (both included),
    on the branches of the ``guide`` line (:func:`guide_refs`) when one is given (``roll_stops``:
    :func:`solve_poses`).

    Raises ``ValueError("cartesian line unreachable at step k")`` when pose ``k`` has no IK solution.
    """
    if n < 2:
        raise ValueError(f"cartesian_line: need n >= 2 poses, got {n}")
    s = np.linspace(0.0, 1.0, n)
    if np.allclose(T0[:3, :3], T1[:3, :3], atol=1e-12):  # a translation (every line of a carry or walk)
        poses = np.broadcast_to(np.asarray(T0, dtype=float), (n, 4, 4)).copy()
        poses[:, :3, 3] = (1.0 - s)[:, None] * T0[:3, 3] + s[:, None] * T1[:3, 3]
    else:
        poses = np.stack([interpolate_pose(T0, T1, x) for x in s])
    refs = None if guide is None else guide_refs(guide, s)
    return solve_poses(poses, q_ref, "cartesian line", refs, roll_stops)


def translated(T: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``T`` moved by ``offset`` (foot_a frame), orientation unchanged."""
    out = np.array(T, dtype=float)
    out[:3, 3] += offset
    return out


def _pose_error(T: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """``(N, 6)`` small displacement from ``T`` to ``goal`` (both ``(N, 4, 4)``): translation,
    then the rotation vector (first order)."""
    dR = goal[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2)
    w = 0.5 * np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1)
    return np.concatenate([goal[:, :3, 3] - T[:, :3, 3], w], -1)


def follow_frame(qs: np.ndarray, D: np.ndarray, iterations: int = 3, damping: float = 1e-3) -> np.ndarray:
    """Joints ``(N, 5)`` moved so that foot_b at each is where ``qs`` put it, seen from a root
    moved by ``D`` (``fk(q') ~ D @ fk(q)``), by damped least squares (``damping``: metres of
    pose error per radian): a 5-DOF arm reaches such a pose only to within the displacement's
    out-of-plane part, and near a singular posture the damping keeps the step small."""
    q = np.array(qs, dtype=float).reshape(-1, 5)
    goal = np.asarray(D, dtype=float) @ fk_batch(q)
    lo, hi = np.asarray(JOINT_LIMITS_RAD).T
    h = 1e-7
    for _ in range(iterations):
        T = fk_batch(q)
        e = _pose_error(T, goal)
        J = np.stack([_pose_error(T, fk_batch(q + h * np.eye(5)[j])) / h for j in range(5)], -1)
        JJt = J @ np.swapaxes(J, 1, 2) + damping**2 * np.eye(6)
        q = np.clip(q + np.einsum("nji,nj->ni", J, np.linalg.solve(JJt, e[..., None])[..., 0]), lo, hi)
    return q


# -- Fig. 11 handling path --------------------------------------------------------------------
@dataclass(frozen=True)
class HandlingPath:
    """Key foot_b poses ``P0`` (grasp), ``P1`` (retreated), ``P2`` (above target), ``P3`` (docked),
    their joint vectors ``q_key`` (``(4, 5)``, one continuous IK branch) and the retreat/dock lines
    as joint arrays. Not collision-checked: the carried module is not part of the arm model."""

    poses: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    q_key: np.ndarray
    retreat: np.ndarray
    dock: np.ndarray
    #: ``(k, 5)`` via postures of the swing ``P1 -> P2`` (none: the straight joint-space swing).
    vias: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    #: For a path seen from a measured root (:meth:`rebased`): the path as planned and the
    #: transform ``D`` from the planned root frame to the measured one.
    planned: HandlingPath | None = None
    correction: np.ndarray | None = None

    @property
    def swing_knots(self) -> np.ndarray:
        """The swing's joint waypoints: P1, the vias, P2 (straight in joint space between them)."""
        return np.concatenate([self.q_key[1:2], self.vias, self.q_key[2:3]])

    def waypoints(self) -> np.ndarray:
        """All joint waypoints in order: the retreat line, then the dock line (the swing joins them)."""
        return np.concatenate([self.retreat, self.dock])

    def rebased(self, D: np.ndarray) -> HandlingPath:
        """The same foot_b motion seen from a root frame moved by ``D`` (the old root frame in the
        new one: ``D @ pose_old = pose_new``; a measured root a hair off the planned face): every
        joint sample moved by :func:`follow_frame`, which keeps each posture on its branch and
        near singular postures moves the joints a little rather than jump (exact IK of a
        5-DOF arm there turns j1 and j5 by tenths of a radian for a micrometre). ``vias`` keep
        their planned values; :meth:`trajectory` corrects every executed sample, the swing's
        included."""
        planned = self.planned or self
        D = np.asarray(D, dtype=float) @ (np.eye(4) if self.correction is None else self.correction)
        return HandlingPath(
            tuple(D @ P for P in planned.poses),  # type: ignore[arg-type]
            follow_frame(planned.q_key, D),
            follow_frame(planned.retreat, D),
            follow_frame(planned.dock, D),
            planned.vias,
            planned,
            D,
        )

    def _line(self, a: int, b: int, duration: float, dt: float, guide: np.ndarray) -> JointTrajectory:
        # Quintic time scaling s(t) of the straight line: it starts and ends at rest in Cartesian
        # space, and IK of the poses at s(t) keeps the foot exactly on the line. The branches
        # follow ``guide`` (the path's own line), which the collision checks follow too.
        t = sample_times(duration, dt)
        s, sd, sdd = quintic_eval(quintic(0.0, 1.0, duration), t)
        q = solve_poses(
            [interpolate_pose(self.poses[a], self.poses[b], float(x)) for x in s],
            guide[0],
            "handling line",
            guide_refs(guide, s),
        )
        # Chain rule through the path parameter: qd = q'(s) sd, qdd = q''(s) sd^2 + q'(s) sdd, with
        # q'(s), q''(s) by second-order finite differences; exact rest at both ends (sd = sdd = 0).
        order = 2 if len(s) > 2 else 1
        dqds = np.gradient(q, s, axis=0, edge_order=order)
        d2qds2 = np.gradient(dqds, s, axis=0, edge_order=order)
        qd = dqds * sd[:, None]
        qdd = d2qds2 * sd[:, None] ** 2 + dqds * sdd[:, None]
        return JointTrajectory(t, q, qd, qdd)

    def trajectory(self, dt: float = 0.05, durations: Sequence[float] = (2.0, 4.0, 2.0)) -> JointTrajectory:
        """Full joint trajectory: retreat line, joint-space quintic swing ``P1 -> P2`` (one segment
        per via, at rest at each), dock line. ``durations``: retreat, each swing segment, dock."""
        if len(durations) != len(self.vias) + 3:
            raise ValueError(
                f"{len(self.vias)} vias need {len(self.vias) + 3} durations, got {len(durations)}"
            )
        if self.planned is not None and self.correction is not None:
            # the planned trajectory, each posture moved onto the measured root's frame (the
            # rates are the planned ones: the correction is micro-radians and smooth)
            full = self.planned.trajectory(dt, durations)
            return JointTrajectory(full.t, follow_frame(full.q, self.correction), full.qd, full.qdd)
        retreat = self._line(0, 1, durations[0], dt, self.retreat)
        swing = joint_trajectory(self.swing_knots, list(durations[1:-1]), dt)
        dock = self._line(2, 3, durations[-1], dt, self.dock)
        return retreat.then(swing).then(dock)


#: The lines of handling paths between lattice poses (on the half-cell grid, with quarter-turn
#: rotations), keyed on the poses and the start's joints: a carry's retreat depends on its pick
#: alone and its dock on its place alone, and the oracle meets each in many (pick, place)
#: situations. A failure is kept as its message.
_LINES: dict[bytes, np.ndarray | str] = {}
_GRID = 2.0 / MODULE_EDGE_M
_LINES_MAX = 400_000


def _lattice_line(T0: np.ndarray, T1: np.ndarray, n: int, q0: np.ndarray) -> np.ndarray:
    """:func:`cartesian_line`, memoised in :data:`_LINES` when both poses lie on the lattice grid."""
    A = np.concatenate([T0[:3], T1[:3]]) * _GRID
    grid = np.rint(A)
    if np.abs(A - grid).max() > 1e-9:
        return cartesian_line(T0, T1, n, q0)
    key = grid.astype(np.int8).tobytes() + (np.round(q0, 9) + 0.0).tobytes() + n.to_bytes(2, "little")
    got = _LINES.get(key)
    if got is None:
        try:
            got = cartesian_line(T0, T1, n, q0)
        except ValueError as err:
            got = str(err)
        if len(_LINES) >= _LINES_MAX:  # a bound on memory (about 0.5 kB a line)
            _LINES.clear()
        _LINES[key] = got
    if isinstance(got, str):
        raise ValueError(got)
    return got.copy()


def handling_path(
    T_pick: np.ndarray,
    T_place: np.ndarray,
    d: float = 0.5 * MODULE_EDGE_M,
    *,
    q_start: ArrayLike | None = None,
    n_pick: ArrayLike | None = None,
    n_place: ArrayLike | None = None,
    n_line: int = 10,
) -> HandlingPath:
    """Fig. 11: retreat from ``T_pick`` along the grasped interface normal ``n_pick`` by ``d`` to P1,
    swing to P2 = ``T_place`` moved ``d`` out along the target interface normal ``n_place``, then dock
    along ``-n_place``.

    The normals default to foot_b's z axis at the two poses: foot_b's z points from the plate into
    the arm, so for a module held by its face opposite the interface this is the direction out of
    the structure. ``q_start`` picks the IK branch at ``T_pick`` (default: its first solution).
    Raises ``ValueError`` when a pose along either line has no IK solution.
    """
    T_pick, T_place = np.asarray(T_pick, dtype=float), np.asarray(T_place, dtype=float)
    n1 = T_pick[:3, 2] if n_pick is None else np.asarray(n_pick, dtype=float)
    n2 = T_place[:3, 2] if n_place is None else np.asarray(n_place, dtype=float)
    P1 = translated(T_pick, d * n1 / np.linalg.norm(n1))
    P2 = translated(T_place, d * n2 / np.linalg.norm(n2))
    if q_start is None:
        sols = ik(T_pick)
        if len(sols) == 0:
            raise ValueError("handling path unreachable at step 0 (the grasp pose)")
        q_start = sols[0]
    retreat = _lattice_line(T_pick, P1, n_line, np.asarray(q_start, dtype=float))
    (q2,) = solve_poses([P2], retreat[-1], "handling swing target")
    dock = _lattice_line(P2, T_place, n_line, q2)
    q_key = np.stack([retreat[0], retreat[-1], dock[0], dock[-1]])
    return HandlingPath((T_pick, P1, P2, T_place), q_key, retreat, dock)

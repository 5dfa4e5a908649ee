"""The Fig. 11 handling paths of all rolls of one relative situation, with one IK batch.

:func:`~maniskill_recon.motion.handling._paths` builds each IK branch's path on its own: two
Cartesian lines and the swing target, each a call of
:func:`~maniskill_recon.motion.trajectory.solve_poses` (a small ``ik_batch`` each; per-call overhead
was most of a cold oracle check). The poses of a roll's lines do not depend on the branch, only
the slot a line starts from does, so here the lines' and swing targets' poses of every roll are
solved in one ``ik_batch`` call, the nearest-slot tables of the lines are built once per line, and
each branch only follows them. The arithmetic per pose and per candidate is solve_poses' own, so the
answers are :func:`_paths`'s (``tests/test_oracle_fast.py`` compares them); a roll with a singular
pose on its lines (j1 free: solve_poses solves those one by one) is left to :func:`_paths` itself.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.kinematics import ik_batch
from maniskill_recon.motion.handling import L, _paths, _travel, swing_samples
from maniskill_recon.motion.trajectory import HandlingPath, _singular, nearest_slot, translated

#: Samples of each line (handling_path's ``n_line``).
N_LINE = 10
#: Rows of one roll in the batch: the retreat line, the swing target P2, the dock line.
_ROWS = 2 * N_LINE + 1


def _line_poses(T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """The poses of :func:`~maniskill_recon.motion.trajectory.cartesian_line` for a translation."""
    s = np.linspace(0.0, 1.0, N_LINE)
    poses = np.broadcast_to(np.asarray(T0, dtype=float), (N_LINE, 4, 4)).copy()
    poses[:, :3, 3] = (1.0 - s)[:, None] * T0[:3, 3] + s[:, None] * T1[:3, 3]
    return poses


class _Line:
    """One line's IK solutions and solve_poses' chained nearest-slot table (every pose plain)."""

    def __init__(self, sols: np.ndarray, valid: np.ndarray) -> None:
        self.sols = sols
        self.valid = valid
        d = np.linalg.norm(sols[1:, :, None, :] - sols[:-1, None, :, :], axis=-1)
        self.chain = nearest_slot(np.where(valid[1:, :, None], d, np.inf), axis=1).tolist()
        self.has = valid.any(axis=1).tolist()

    def follow(self, q_ref: np.ndarray) -> np.ndarray | None:
        """The line from the slot nearest ``q_ref`` (``None`` where a pose has no IK)."""
        if not all(self.has):
            return None
        cand = self.sols[0][self.valid[0]]
        slot = int(nearest_slot(np.linalg.norm(cand - q_ref, axis=1)))
        out = np.empty((N_LINE, 5))
        out[0] = self.sols[0, slot]
        for k in range(1, N_LINE):
            slot = self.chain[k - 1][slot]
            out[k] = self.sols[k, slot]
        return out


def roll_paths(T_pick: np.ndarray, T_place: np.ndarray) -> list[list[tuple[float, np.ndarray, np.ndarray]]]:
    """``[_paths(T_pick[r], T_place[r]) for r in range(R)]`` (``(R, 4, 4)`` each): per roll, the
    ``(joint travel, path, swing samples)`` of every IK branch at the pick, straight swing."""
    R = len(T_pick)
    poses = np.empty((R, _ROWS, 4, 4))
    ends = []
    for r in range(R):
        P1 = translated(T_pick[r], L * T_pick[r, :3, 2] / np.linalg.norm(T_pick[r, :3, 2]))
        P2 = translated(T_place[r], L * T_place[r, :3, 2] / np.linalg.norm(T_place[r, :3, 2]))
        ends.append((P1, P2))
        poses[r, :N_LINE] = _line_poses(T_pick[r], P1)
        poses[r, N_LINE] = P2
        poses[r, N_LINE + 1 :] = _line_poses(P2, T_place[r])
    flat = poses.reshape(-1, 4, 4)
    sols, valid = ik_batch(flat)
    sols, valid = sols.reshape(R, _ROWS, 4, 5), valid.reshape(R, _ROWS, 4)
    singular = _singular(flat).reshape(R, _ROWS).any(axis=1).tolist()
    out = []
    for r in range(R):
        if singular[r]:
            out.append(_paths(T_pick[r], T_place[r]))
            continue
        # the lines' first and last poses are the pick and the place themselves, and a batch's
        # valid slots are ik()'s solutions (kinematics.batch)
        if not valid[r, -1].any():
            out.append([])
            continue
        retreat_line = _Line(sols[r, :N_LINE], valid[r, :N_LINE])
        dock_line = _Line(sols[r, N_LINE + 1 :], valid[r, N_LINE + 1 :])
        target, target_ok = sols[r, N_LINE][valid[r, N_LINE]], valid[r, N_LINE].any()
        P1, P2 = ends[r]
        paths = []
        for q0 in sols[r, 0][valid[r, 0]]:
            retreat = retreat_line.follow(q0)
            if retreat is None or not target_ok:
                continue
            q2 = target[int(nearest_slot(np.linalg.norm(target - retreat[-1], axis=1)))]
            dock = dock_line.follow(q2)
            if dock is None:
                continue
            q_key = np.stack([retreat[0], retreat[-1], dock[0], dock[-1]])
            path = HandlingPath((T_pick[r], P1, P2, T_place[r]), q_key, retreat, dock)
            swing = swing_samples(path)
            paths.append((_travel(path, swing), path, swing))
        out.append(paths)
    return out

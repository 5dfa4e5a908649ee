"""Vectorised (numpy, no Python loop over the batch) versions of :func:`fk` and :func:`ik`.

Same formulas and conventions as :mod:`maniskill_recon.kinematics.closed_form` (read its module
docstring for the derivation); the per-pose branching there becomes masks here. Solution slot
``k`` of the ``K = 4`` slots holds, after sorting, the same row as ``ik(T)[k]``; slots without a
solution are ``valid == False`` and filled with NaN so that accidental use is loud.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .closed_form import A1, A2, A3, A4, LIMIT_SLACK_RAD, SINGULAR_TOL_M
from .constants import JOINT_LIMITS_RAD

#: Maximum number of IK branches: two j1 branches x two elbow branches.
MAX_BRANCHES = 4

_LO = np.array([lo for lo, _ in JOINT_LIMITS_RAD])
_HI = np.array([hi for _, hi in JOINT_LIMITS_RAD])


def wrap_angle_np(a: np.ndarray) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)`` elementwise."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def fk_batch(q: ArrayLike) -> np.ndarray:
    """Batched forward kinematics.

    Args:
        q: ``(B, 5)`` joint angles.

    Returns:
        ``(B, 4, 4)`` poses of foot_b in foot_a's frame.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 5:
        raise ValueError(f"q must have shape (B, 5), got {q.shape}")
    q1, q2, q3, q4, q5 = q.T
    p3 = q2 + q3
    p4 = p3 + q4
    r = A2 * np.sin(q2) + A3 * np.sin(p3) + A4 * np.sin(p4)
    h = A1 + A2 * np.cos(q2) + A3 * np.cos(p3) + A4 * np.cos(p4)
    c1, s1 = np.cos(q1), np.sin(q1)
    c4, s4 = np.cos(p4), np.sin(p4)
    c5, s5 = np.cos(q5), np.sin(q5)
    zero = np.zeros_like(q1)
    # Columns of Rz(q1) Ry(phi4), each (B, 3); then Rz(q5) Rx(pi) mixes/negates them.
    ax = np.stack([c1 * c4, s1 * c4, -s4], axis=-1)
    ay = np.stack([-s1, c1, zero], axis=-1)
    az = np.stack([c1 * s4, s1 * s4, c4], axis=-1)
    out = np.zeros((q.shape[0], 4, 4))
    out[:, :3, 0] = c5[:, None] * ax + s5[:, None] * ay
    out[:, :3, 1] = s5[:, None] * ax - c5[:, None] * ay
    out[:, :3, 2] = -az
    out[:, 0, 3] = c1 * r
    out[:, 1, 3] = s1 * r
    out[:, 2, 3] = h
    out[:, 3, 3] = 1.0
    return out


def ik_batch(
    T: ArrayLike, *, tol: float = 1e-9, q_ref: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Batched closed-form IK.

    Args:
        T: ``(B, 4, 4)`` target poses of foot_b in foot_a's frame.
        tol: reachability tolerance, as in :func:`ik`.
        q_ref: ``(5,)`` or ``(B, 5)``; column 0 is j1 where j1 is free (singular pose). Default 0.

    Returns:
        ``solutions (B, 4, 5)`` (NaN where invalid) and ``valid (B, 4)``; valid slots come first,
        sorted like :func:`ik`, so ``solutions[b][valid[b]]`` equals ``ik(T[b])``.
    """
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T must have shape (B, 4, 4), got {T.shape}")
    n = T.shape[0]
    xb = T[:, :3, 0]
    zb = T[:, :3, 2]
    w = T[:, :3, 3] + A4 * zb

    # Step 2 (j1): principal horizontal direction of w and a4*z_b.
    ux, uy = A4 * zb[:, 0], A4 * zb[:, 1]
    sxx = w[:, 0] ** 2 + ux**2
    syy = w[:, 1] ** 2 + uy**2
    sxy = w[:, 0] * w[:, 1] + ux * uy
    free = sxx + syy <= SINGULAR_TOL_M * SINGULAR_TOL_M
    ref = np.zeros(n) if q_ref is None else np.broadcast_to(np.asarray(q_ref, dtype=float), (n, 5))[:, 0]
    theta = np.where(free, ref, 0.5 * np.arctan2(2.0 * sxy, sxx - syy))
    c1, s1 = np.cos(theta), np.sin(theta)
    in_plane = (np.abs(c1 * w[:, 1] - s1 * w[:, 0]) <= tol) & (np.abs(c1 * zb[:, 1] - s1 * zb[:, 0]) <= tol)

    # Step 3 (elbow): j2 -> j4 distance, identical for both j1 branches.
    dh = w[:, 2] - A1
    r0 = c1 * w[:, 0] + s1 * w[:, 1]
    c3 = (r0**2 + dh**2 - A2 * A2 - A3 * A3) / (2.0 * A2 * A3)
    reach = in_plane & (np.abs(c3) <= 1.0 + tol)
    q3_abs = np.arccos(np.clip(c3, -1.0, 1.0))

    # Slots: (j1 branch, elbow) = (+,+), (+,-), (-,+), (-,-); shape (B, 4) after broadcasting.
    sg = np.array([1.0, 1.0, -1.0, -1.0])
    el = np.array([1.0, -1.0, 1.0, -1.0])
    q1 = wrap_angle_np(theta[:, None] + np.where(sg < 0, np.pi, 0.0))
    r = sg * r0[:, None]
    zb_u = sg * (c1 * zb[:, 0] + s1 * zb[:, 1])[:, None]
    xb_u = sg * (c1 * xb[:, 0] + s1 * xb[:, 1])[:, None]
    xb_v = sg * (c1 * xb[:, 1] - s1 * xb[:, 0])[:, None]
    phi4 = np.arctan2(-zb_u, -zb[:, 2:3])
    q5 = np.arctan2(xb_v, np.cos(phi4) * xb_u - np.sin(phi4) * xb[:, 2:3])
    q3 = el * q3_abs[:, None]
    q2 = np.arctan2(r, dh[:, None]) - np.arctan2(A3 * np.sin(q3), A2 + A3 * np.cos(q3))
    q4 = phi4 - q2 - q3
    sol = np.stack([q1, wrap_angle_np(q2), q3, wrap_angle_np(q4), wrap_angle_np(q5)], axis=-1)

    # A straight elbow gives one solution, not two: drop the duplicate "elbow -" slots.
    valid = reach[:, None] & ~((el < 0) & (q3_abs == 0.0)[:, None])
    valid &= np.all((sol >= _LO - LIMIT_SLACK_RAD) & (sol <= _HI + LIMIT_SLACK_RAD), axis=-1)
    sol = np.clip(sol, _LO, _HI)

    # Sort like ik(): valid first, then lexicographically by (q1, ..., q5).
    keys = np.where(valid[..., None], sol, 0.0)
    order = np.lexsort((*(keys[..., j] for j in range(4, -1, -1)), ~valid), axis=-1)
    sol = np.take_along_axis(sol, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    sol[~valid] = np.nan
    return sol, valid

r"""Closed-form forward and inverse kinematics of the 5-DOF R-P-P-P-R walking arm (walker5).

Frames and sign conventions
---------------------------
* Each foot frame sits at the centre of the docking surface of its plate; its z axis points from
  the plate into the arm. Docked on a face with outward normal ``n`` at centre ``c`` the foot frame
  is at ``c`` with ``z = n``.
* ``Rz``/``Ry``/``Rx`` are right-handed rotations about the current (moving) axis, ``Tz(d)`` a
  translation along it. With link lengths ``a1..a4 = (1, 1.5, 1.5, 1) L``::

      fk(q) = Rz(q1) Tz(a1) Ry(q2) Tz(a2) Ry(q3) Tz(a3) Ry(q4) Tz(a4) Rz(q5) Rx(pi)

  - j1 (roll): axis +z of foot_a, at foot_a's origin.
  - j2, j3, j4 (pitch): axis +y of the j1-rotated frame (all parallel); a positive pitch tips the
    next link from +z towards +x of that frame.
  - j5 (roll): axis along the last link, pointing *from j4 towards foot_b* (= -z of foot_b). In the
    URDF this is ``axis="0 0 -1"`` in foot_b's frame.
  - ``Rx(pi)`` turns foot_b's z back into the arm, hence ``fk(0) = Tz(5L) @ Rx(pi)``.
* Symmetry: both roll axes point along the chain from foot_a to foot_b and the link lengths are
  palindromic, so swapping the feet is *exactly* the reversed joint vector, no sign flips::

      inv(fk(q)) == fk(q[::-1])

  (Proof: push ``Rx(pi)`` through the inverted chain using ``Rx(pi) Rz(t) = Rz(-t) Rx(pi)``,
  ``Rx(pi) Ry(t) = Ry(-t) Rx(pi)``, ``Rx(pi) Tz(d) = Tz(-d) Rx(pi)``.)
* Joint angles are returned wrapped to ``[-pi, pi)``.

Inverse kinematics derivation
-----------------------------
Let ``T = (R, p)`` be the target pose of foot_b, ``x_b, z_b`` the columns of ``R``.

1. *Wrist centre.* The last link runs from j4 to j5 (= p) along ``-z_b``, so j4 is at
   ``w = p + a4 z_b``.
2. *Arm plane / j1.* After j1 every remaining point and direction of the chain lies in the plane
   spanned by ``z_a`` and ``u = (cos q1, sin q1, 0)``; its normal is ``v = (-sin q1, cos q1, 0)``.
   Hence both the horizontal part of ``w`` and that of ``z_b`` must be parallel to ``u``. This is
   the whole reachability condition of a 5-DOF arm: foot_b's z axis must lie in the plane through
   ``z_a`` and ``w``. We fit the line direction to both vectors at once (principal axis of the
   2x2 scatter matrix ``S = w w^T + (a4 z_b)(a4 z_b)^T`` of their xy parts)::

      theta = 1/2 atan2(2 S_xy, S_xx - S_yy),      q1 in {theta, theta + pi}

   which is well conditioned whichever vector dominates. The pose is rejected if
   ``|w . v| > tol`` (metres) or ``|z_b . v| > tol``. If both xy parts vanish (j4 on the j1 axis
   *and* ``z_b = +-z_a``) j1 is free: we take ``q_ref[0]`` (or 0) and let j5 absorb the rest.
3. *Planar 3R part.* In plane coordinates ``(r, h) = (w . u, w_z)`` the elbow pair j2-j3 must
   carry j2 = (0, a1) to j4 = (r, h). With ``d = (r, h - a1)``::

      cos q3 = (|d|^2 - a2^2 - a3^2) / (2 a2 a3),   q3 = +-acos(.)          (elbow up / down)
      q2 = atan2(d_r, d_h) - atan2(a3 sin q3, a2 + a3 cos q3)

   (angles are measured from +z towards +u, matching ``Ry``). The last link's absolute pitch is
   fixed by the orientation, ``phi4 = atan2(-z_b . u, -z_b,z)``, so ``q4 = phi4 - q2 - q3``.
4. *Wrist roll j5.* ``R = Rz(q1) Ry(phi4) Rz(q5) Rx(pi)``, so ``Rz(q5) = Ry(-phi4) Rz(-q1) R Rx(pi)``
   and its first column gives ``q5 = atan2(x_b . v, cos(phi4) x_b . u - sin(phi4) x_b,z)``.

Two j1 branches times two elbow branches give at most four solutions; they are filtered by the
joint limits (tolerance ``LIMIT_SLACK_RAD``, then clipped) and sorted lexicographically. ``q3 = 0``
(straight elbow) yields one solution instead of two.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .constants import JOINT_LIMITS_RAD, LINK_LENGTHS_M

A1, A2, A3, A4 = LINK_LENGTHS_M
#: Below this horizontal extent (metres) of j4 and of foot_b's axis, j1 is treated as free.
SINGULAR_TOL_M = 1e-12
#: Joint values this far outside a limit (rounding of a pose exactly at the limit) are clipped
#: back instead of rejected.
LIMIT_SLACK_RAD = 1e-10
_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to ``[-pi, pi)`` (same arithmetic as the numpy version, so both agree)."""
    return (a + math.pi) % _TWO_PI - math.pi


def fk(q: ArrayLike) -> np.ndarray:
    """Pose of foot_b in foot_a's frame.

    Args:
        q: joint angles ``(j1..j5)`` in radians, shape ``(5,)``.

    Returns:
        ``(4, 4)`` homogeneous transform, metres.
    """
    q1, q2, q3, q4, q5 = (float(v) for v in np.asarray(q, dtype=float).reshape(5))
    # Pitch joints are parallel, so the chain is planar with absolute pitch angles phi_k.
    p3 = q2 + q3
    p4 = p3 + q4
    r = A2 * math.sin(q2) + A3 * math.sin(p3) + A4 * math.sin(p4)
    h = A1 + A2 * math.cos(q2) + A3 * math.cos(p3) + A4 * math.cos(p4)
    c1, s1 = math.cos(q1), math.sin(q1)
    c4, s4 = math.cos(p4), math.sin(p4)
    c5, s5 = math.cos(q5), math.sin(q5)
    # Columns of Rz(q1) Ry(phi4); then Rz(q5) Rx(pi) mixes/negates them.
    ax = (c1 * c4, s1 * c4, -s4)
    ay = (-s1, c1, 0.0)
    az = (c1 * s4, s1 * s4, c4)
    return np.array(
        [
            [c5 * ax[0] + s5 * ay[0], s5 * ax[0] - c5 * ay[0], -az[0], c1 * r],
            [c5 * ax[1] + s5 * ay[1], s5 * ax[1] - c5 * ay[1], -az[1], s1 * r],
            [c5 * ax[2] + s5 * ay[2], s5 * ax[2] - c5 * ay[2], -az[2], h],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _within_limits(q: list[float]) -> bool:
    """Check (with slack) and clip ``q`` in place to the joint limits."""
    for i, (lo, hi) in enumerate(JOINT_LIMITS_RAD):
        if q[i] < lo - LIMIT_SLACK_RAD or q[i] > hi + LIMIT_SLACK_RAD:
            return False
        q[i] = min(max(q[i], lo), hi)
    return True


def ik(T: ArrayLike, *, tol: float = 1e-9, q_ref: Sequence[float] | None = None) -> np.ndarray:
    """All closed-form joint solutions that put foot_b at pose ``T`` (see module docstring).

    Args:
        T: ``(4, 4)`` target pose of foot_b in foot_a's frame (rotation assumed orthonormal).
        tol: reachability tolerance: allowed out-of-plane distance of j4 (metres), out-of-plane
            component of foot_b's z axis, and excess of ``|cos q3|`` over 1.
        q_ref: only ``q_ref[0]`` is used, as the j1 value when j1 is free (singular pose);
            defaults to 0.

    Returns:
        ``(n, 5)`` array, ``0 <= n <= 4``, rows sorted lexicographically, angles in ``[-pi, pi)``.
        ``n == 0`` means unreachable (or reachable only outside the joint limits).
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T must have shape (4, 4), got {T.shape}")
    xb0, xb1, xb2 = (float(v) for v in T[:3, 0])
    zb0, zb1, zb2 = (float(v) for v in T[:3, 2])
    wx = float(T[0, 3]) + A4 * zb0
    wy = float(T[1, 3]) + A4 * zb1
    wz = float(T[2, 3]) + A4 * zb2

    # Step 2: common horizontal direction of w and a4*z_b (scaled so both are lengths).
    ux, uy = A4 * zb0, A4 * zb1
    sxx = wx * wx + ux * ux
    syy = wy * wy + uy * uy
    sxy = wx * wy + ux * uy
    if sxx + syy <= SINGULAR_TOL_M * SINGULAR_TOL_M:
        theta = float(q_ref[0]) if q_ref is not None else 0.0
    else:
        theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    c1, s1 = math.cos(theta), math.sin(theta)
    # The out-of-plane residuals only change sign between the two j1 branches: test once.
    if abs(c1 * wy - s1 * wx) > tol or abs(c1 * zb1 - s1 * zb0) > tol:
        return np.empty((0, 5))

    # Step 3: the distance j2 -> j4 is the same for both j1 branches.
    dh = wz - A1
    r0 = c1 * wx + s1 * wy
    c3 = (r0 * r0 + dh * dh - A2 * A2 - A3 * A3) / (2.0 * A2 * A3)
    if abs(c3) > 1.0 + tol:
        return np.empty((0, 5))
    q3_abs = math.acos(min(1.0, max(-1.0, c3)))
    elbows = (q3_abs, -q3_abs) if q3_abs > 0.0 else (0.0,)

    sols: list[list[float]] = []
    for flip in (False, True):
        # Branch theta + pi: u, v and every in-plane coordinate along u change sign.
        sg = -1.0 if flip else 1.0
        q1 = wrap_angle(theta + math.pi) if flip else wrap_angle(theta)
        r = sg * r0
        zb_u = sg * (c1 * zb0 + s1 * zb1)
        xb_u = sg * (c1 * xb0 + s1 * xb1)
        xb_v = sg * (c1 * xb1 - s1 * xb0)
        phi4 = math.atan2(-zb_u, -zb2)
        # Step 4: the wrist does not depend on the elbow branch.
        q5 = math.atan2(xb_v, math.cos(phi4) * xb_u - math.sin(phi4) * xb2)
        for q3 in elbows:
            q2 = math.atan2(r, dh) - math.atan2(A3 * math.sin(q3), A2 + A3 * math.cos(q3))
            q4 = phi4 - q2 - q3
            q = [q1, wrap_angle(q2), q3, wrap_angle(q4), wrap_angle(q5)]
            if _within_limits(q):
                sols.append(q)
    sols.sort()
    return np.array(sols, dtype=float).reshape(-1, 5)

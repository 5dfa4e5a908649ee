"""Quintic joint trajectories (paper section IV.B.2, eq. 6).

* :func:`quintic` / :func:`quintic_eval`: eq. (6), ``theta(t) = sum_k alpha_k t^k`` with the six
  boundary conditions (position, velocity, acceleration at both ends), per joint, vectorised.
* :func:`joint_trajectory`: quintic segments chained through waypoints, at rest at each waypoint.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

_K = np.arange(6)


def quintic(
    q0: ArrayLike,
    q1: ArrayLike,
    T: float,
    v0: ArrayLike = 0.0,
    v1: ArrayLike = 0.0,
    a0: ArrayLike = 0.0,
    a1: ArrayLike = 0.0,
) -> np.ndarray:
    """Coefficients ``alpha_0..alpha_5`` (shape ``(6, *joints)``) of eq. (6) over ``[0, T]``.

    Closed-form solution of the 6x6 boundary-value system: the first three coefficients come from
    the conditions at ``t = 0``, the last three from the conditions at ``t = T``.
    """
    if T <= 0:
        raise ValueError(f"quintic: duration must be positive, got {T}")
    q0, q1, v0, v1, a0, a1 = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (q0, q1, v0, v1, a0, a1))
    )
    dq = q1 - q0
    c3 = (20 * dq - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * dq + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * dq - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5)
    return np.stack([q0, v0, a0 / 2, c3, c4, c5])


def _basis(t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``t^k``, ``d/dt t^k`` and ``d2/dt2 t^k`` for ``k = 0..5`` (shape ``(*t.shape, 6)``)."""
    t = np.asarray(t, dtype=float)[..., None]
    pos = t**_K
    vel = _K * t ** np.maximum(_K - 1, 0)
    acc = _K * (_K - 1) * t ** np.maximum(_K - 2, 0)
    return pos, vel, acc


def quintic_eval(coeffs: np.ndarray, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration (each ``(*t.shape, *joints)``) of a quintic at times ``t``."""
    coeffs = np.asarray(coeffs, dtype=float)
    flat = coeffs.reshape(6, -1)
    out = tuple(b @ flat for b in _basis(t))
    shape = np.shape(t) + coeffs.shape[1:]
    return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape)


@dataclass(frozen=True)
class JointTrajectory:
    """Samples of a joint trajectory: times ``t`` ``(N,)`` and ``q, qd, qdd`` ``(N, 5)``."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def then(self, other: JointTrajectory) -> JointTrajectory:
        """This trajectory followed by ``other`` (whose first sample, the junction, is dropped)."""
        t = np.concatenate([self.t, self.t[-1] + other.t[1:] - other.t[0]])
        return JointTrajectory(
            t,
            *(
                np.concatenate([a, b[1:]])
                for a, b in ((self.q, other.q), (self.qd, other.qd), (self.qdd, other.qdd))
            ),
        )


def sample_times(total: float, dt: float) -> np.ndarray:
    """``0, dt, 2 dt, ...`` with the end time ``total`` always included as the last sample."""
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    # A last gap shorter than 1e-6 dt is merged into the end sample (no near-duplicate times).
    n = max(1, int(np.ceil(total / dt - 1e-6)))
    return np.append(np.arange(n) * dt, total)


def joint_trajectory(waypoints: ArrayLike, durations: Sequence[float], dt: float) -> JointTrajectory:
    """Chain quintic segments through ``waypoints`` (``(m, n)``), resting (v = a = 0) at each one."""
    W = np.asarray(waypoints, dtype=float)
    durations = np.asarray(durations, dtype=float)
    if W.ndim != 2 or len(W) < 2 or durations.shape != (len(W) - 1,):
        raise ValueError("joint_trajectory: need (m, n) waypoints, m >= 2, and m - 1 durations")
    coeffs = np.stack([quintic(W[s], W[s + 1], float(durations[s])) for s in range(len(durations))])
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    t = sample_times(float(starts[-1]), dt)
    seg = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(durations) - 1)
    pos, vel, acc = _basis(t - starts[seg])
    # Each sample uses its own segment's coefficients: (N, 6) x (N, 6, n) -> (N, n).
    q, qd, qdd = (np.einsum("tk,tkn->tn", b, coeffs[seg]) for b in (pos, vel, acc))
    return JointTrajectory(t, q, qd, qdd)

"""The self-collision prefilter: its bounds never exceed the exact parts, so a capped clearance
never calls a colliding posture free, and it is the exact value bit for bit below its cap."""

from __future__ import annotations

import numpy as np
import pytest

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk_batch
from maniskill_recon.motion import joint_positions, self_clearance, self_collides
from maniskill_recon.motion import self_collision as sc
from maniskill_recon.motion.self_collision import FOOT_TILE_REACH_M, SELF_GAP_M, part_bounds

LIMITS = np.asarray(JOINT_LIMITS_RAD)


def _near_contact(rng: np.random.Generator, level: float, n: int = 400) -> np.ndarray:
    """Postures within a few nanometres of ``self_clearance == level`` on both sides: bisection
    between random postures clear of ``level`` and below it."""
    q = rng.uniform(*LIMITS.T, size=(20 * n, 5))
    d = self_clearance(q)
    lo, hi = q[d >= level][:n], q[d < level][:n]
    m = min(len(lo), len(hi))
    lo, hi = lo[:m], hi[:m]
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        free = self_clearance(mid) >= level
        lo = np.where(free[:, None], mid, lo)
        hi = np.where(free[:, None], hi, mid)
    return np.vstack([lo, hi])


def _postures(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    folded = rng.uniform(*LIMITS.T, size=(3000, 5))
    folded[:, 1:4] = rng.uniform(1.5, 2.9, (3000, 3)) * rng.choice([-1.0, 1.0], (3000, 3))
    return np.vstack(
        [
            rng.uniform(*LIMITS.T, size=(6000, 5)),
            folded,
            _near_contact(rng, 0.0),
            _near_contact(rng, SELF_GAP_M),
            _near_contact(rng, 0.04),
        ]
    )


@pytest.fixture(scope="module")
def postures() -> np.ndarray:
    return _postures(0)


def test_the_bounds_never_exceed_the_exact_parts(postures: np.ndarray) -> None:
    J = joint_positions(postures)
    bounds = part_bounds(J)
    exact = sc._parts(postures, J, (True,) * 4)
    for g in range(4):
        assert (bounds[g] <= exact[g] + 1e-12).all(), g
        # and they do prune: most postures have each part's bound well above contact
        assert (bounds[g] > 0.04).mean() > 0.5
    np.testing.assert_array_equal(np.min(np.stack(list(exact.values())), axis=0), self_clearance(postures))


def test_a_loosened_bound_is_caught(monkeypatch: pytest.MonkeyPatch, postures: np.ndarray) -> None:
    """Positive control of the test above: the drawn postures reach where the bounds are tight,
    so a bound that forgot a foot's reach or a hub's half length would be seen to overshoot."""
    J = joint_positions(postures)
    exact = sc._parts(postures, J, (True,) * 4)
    for name, shrink in (("_SEGMENT_OFFSETS", 0.03), ("_POINT_OFFSETS", 0.03)):
        with monkeypatch.context() as m:
            m.setattr(sc, name, getattr(sc, name) - shrink)
            bounds = part_bounds(J)
        assert any((bounds[g] > exact[g]).any() for g in range(4)), name


@pytest.mark.parametrize("exact_m", [0.0, SELF_GAP_M, 0.04, 0.2])
def test_capped_clearance_is_exact_below_its_cap(postures: np.ndarray, exact_m: float) -> None:
    exact = self_clearance(postures)
    capped = self_clearance(postures, exact_m=exact_m)
    below = exact < exact_m
    assert below.any() and (~below).any()
    np.testing.assert_array_equal(capped[below], exact[below])  # bit for bit
    assert (capped[~below] >= exact_m).all()
    assert (capped <= exact).all()  # a lower bound everywhere
    if exact_m <= 0.04:
        assert not np.array_equal(capped, exact)  # it does skip work (values differ above the cap)
    # evaluated in small batches (as RRT-Connect's edges are) the same
    parts = np.concatenate([self_clearance(postures[i : i + 7], exact_m=exact_m) for i in range(0, 700, 7)])
    np.testing.assert_array_equal(parts, capped[:700])


def test_self_collides_never_calls_a_colliding_posture_free(postures: np.ndarray) -> None:
    exact = self_clearance(postures)
    for gap in (0.0, SELF_GAP_M, SELF_GAP_M + 0.03):
        got = self_collides(postures, gap)
        np.testing.assert_array_equal(got, exact < gap)
        assert got.sum() > 100 and (~got).sum() > 100  # both outcomes, near contact included
    # the default gap: the folded arm collides, the straight arm does not
    assert self_collides(np.array([[0.0, 0.0, 2.87, 2.87, 0.0]]))[0]
    assert not self_collides(np.zeros((1, 5)))[0]


def test_a_far_posture_skips_the_exact_parts() -> None:
    """The straight arm is far from touching itself: its capped clearance comes from the bounds
    alone (no forward kinematics), below the exact value and still above the cap."""
    q = np.zeros((1, 5))
    bounds = part_bounds(joint_positions(q))
    assert (bounds > 0.04).all()
    capped, exact = self_clearance(q, exact_m=0.04)[0], self_clearance(q)[0]
    assert capped == bounds.min() and 0.04 < capped < exact


def test_the_feet_sit_at_the_chain_ends() -> None:
    """The bounds centre foot_a at j1 and foot_b at j5: the origins of their frames."""
    q = np.random.default_rng(1).uniform(*LIMITS.T, size=(200, 5))
    J = joint_positions(q)
    np.testing.assert_allclose(fk_batch(q)[:, :3, 3], J[:, 4], atol=1e-12)
    np.testing.assert_array_equal(J[:, 0], 0.0)
    assert pytest.approx(np.hypot(np.hypot(0.1, 0.1), 0.015)) == FOOT_TILE_REACH_M

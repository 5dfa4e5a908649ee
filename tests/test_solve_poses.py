"""The batched branch choice of ``solve_poses`` against the step-by-step rule it replaces, and the
memoised and broad-phase pieces of the walk planner against their plain versions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk, fk_batch, ik, ik_batch
from maniskill_recon.kinematics.constants import LINK_RADIUS_M
from maniskill_recon.motion import trajectory
from maniskill_recon.motion.arm_geometry import (
    _FOOT_B_AXIS,
    FOOT_B_EXACT_M,
    FOOT_TILE_RADIUS_M,
    FOOT_TILES,
    foot_b_clearance,
)
from maniskill_recon.motion.collision import point_box_distance, segment_box_distance
from maniskill_recon.motion.surface_map import L
from maniskill_recon.motion.swing_plan import lift
from maniskill_recon.motion.trajectory import (
    TIE_RAD,
    _at_roll_stops,
    _singular,
    cartesian_line,
    nearest_slot,
    solve_poses,
)

LIMITS = np.asarray(JOINT_LIMITS_RAD)


def one_by_one(P: np.ndarray, q_ref: np.ndarray, refs: np.ndarray | None, roll_stops: bool) -> np.ndarray:
    """The rule: IK of each pose (the batch's solutions; a singular pose's from the reference),
    the solution nearest the previous one (or ``refs[k]``; a tie to the first in IK's order)."""
    prev, out = np.asarray(q_ref, dtype=float), np.empty((len(P), 5))
    sols, valid = ik_batch(P)
    singular = _singular(P)
    for k in range(len(P)):
        ref = prev if refs is None else refs[k]
        cand = ik(P[k], q_ref=ref) if singular[k] else sols[k][valid[k]]
        if len(cand) == 0:
            raise ValueError(f"pose unreachable at step {k}")
        if roll_stops:
            cand = _at_roll_stops(cand, ref)
        prev = out[k] = cand[int(nearest_slot(np.linalg.norm(cand - ref, axis=1)))]
    return out


def _line(seed: int, n: int, stop: bool) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q0, q1 = rng.uniform(*LIMITS.T, size=(2, 5))
    if stop:  # start at a roll stop, as a re-rooted posture does
        q0[0], q1[0] = np.pi, np.pi
    s = np.linspace(0.0, 1.0, n)[:, None]
    return fk_batch((1 - s) * q0 + s * q1), q0


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 60), stop=st.booleans(), roll_stops=st.booleans())
def test_batched_choice_equals_one_by_one(seed: int, n: int, stop: bool, roll_stops: bool) -> None:
    P, q0 = _line(seed, n, stop)
    want = one_by_one(P, q0, None, roll_stops)
    assert np.array_equal(solve_poses(P, q0, roll_stops=roll_stops), want)
    refs = want + np.random.default_rng(seed).normal(0.0, 0.3, want.shape)
    assert np.array_equal(
        solve_poses(P, q0, refs=refs, roll_stops=roll_stops), one_by_one(P, q0, refs, roll_stops)
    )


def test_nearest_slot_breaks_ties_by_ik_order_not_by_rounding() -> None:
    d = np.array([[0.7, 0.3 + 1e-12, 0.3, np.inf], [np.inf, 0.5, 0.5 - 2 * TIE_RAD, 0.1 + 1e-9]])
    assert np.argmin(d, axis=1).tolist() == [2, 3]  # the positive control: the last bit decides
    assert nearest_slot(d, axis=1).tolist() == [1, 3]  # a tie goes to the first; a real gap still wins
    assert nearest_slot(d.T, axis=0).tolist() == [1, 3]
    assert int(nearest_slot(np.full(3, np.inf))) == 0  # nothing valid: as argmin


def test_the_stretched_elbow_tie_is_decided_the_same_on_every_machine(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """default16's fifth carry: a line from the stretched arm (q3 = 0) leaves it on both elbow
    branches equally near. IK's last bits differ between CPUs; nudging the start's solutions by
    1e-13 rad either way (that size) flips which elbow is nearer by a hair, and the branch taken
    must not follow it (the positive control: without the tie rule, it does)."""
    T2 = np.array([[-1.0, 0, 0, 2 * L], [0, -1, 0, L], [0, 0, 1, 2 * L], [0, 0, 0, 1]])
    P = np.array([T2.copy() for _ in range(10)])
    P[:, 2, 3] -= np.linspace(0.0, 1.0, 10) * L
    q2 = ik(T2)[0]
    assert q2[2] == 0.0

    def elbows(tie: float) -> set[bool]:
        monkeypatch.setattr(trajectory, "TIE_RAD", tie)
        out = set()
        for nudge in (-1e-13, 1e-13):

            def nudged(T: np.ndarray, nudge: float = nudge) -> tuple[np.ndarray, np.ndarray]:
                sols, valid = ik_batch(T)
                sols = sols.copy()
                sols[0, :, 1] += nudge  # the start's solutions, a hair along j2
                return sols, valid

            monkeypatch.setattr(trajectory, "ik_batch", nudged)
            out.add(bool(solve_poses(P, q2)[-1][2] > 0))
        return out

    assert elbows(0.0) == {True, False}  # argmin alone: the last bit picks the elbow
    assert len(elbows(TIE_RAD)) == 1


def test_singular_poses_are_solved_from_the_reference() -> None:
    # the arm straight out along foot_a's axis: j1 is free and comes from the reference
    q = np.array([[0.3, 0.0, 0.0, 0.0, 0.2], [-1.1, 0.0, 0.0, 0.0, 0.2]])
    P = fk_batch(q)
    assert _singular(P).all()
    for ref in q:
        out = solve_poses(P, ref)
        assert np.array_equal(out, one_by_one(P, ref, None, False))
        assert out[0, 0] == pytest.approx(ref[0])


def test_an_unreachable_step_is_named() -> None:
    T0 = fk(np.zeros(5))
    T1 = T0.copy()
    T1[:3, 3] += [0.0, 0.0, 5.0]  # far beyond the arm's reach
    with pytest.raises(ValueError, match=r"cartesian line unreachable at step \d+"):
        cartesian_line(T0, T1, 11, np.zeros(5))


def _foot_b_exact(P_a: np.ndarray, q: np.ndarray, cubes: np.ndarray) -> np.ndarray:
    F = P_a @ fk_batch(q)
    tiles = (F @ FOOT_TILES.T)[:, :3].swapaxes(1, 2)
    axis = (F @ _FOOT_B_AXIS.T)[:, :3].swapaxes(1, 2)
    d_tiles = point_box_distance(tiles[:, :, None] - cubes, L / 2).min(axis=(1, 2)) - FOOT_TILE_RADIUS_M
    d_axis = segment_box_distance(axis[:, None, 0] - cubes, axis[:, None, 1] - cubes, L / 2).min(axis=1)
    return np.minimum(d_tiles, d_axis - LINK_RADIUS_M)


def test_foot_b_clearance_is_exact_below_its_range() -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(*LIMITS.T, size=(400, 5))
    cubes = rng.integers(-3, 4, size=(20, 3)) * L
    got, want = foot_b_clearance(np.eye(4), q, cubes), _foot_b_exact(np.eye(4), q, cubes)
    close = want < FOOT_B_EXACT_M
    assert close.sum() > 50 and (~close).sum() > 50  # both sides of the range are exercised
    assert np.array_equal(got[close], want[close])
    assert (got[~close] >= FOOT_B_EXACT_M).all()  # beyond: a lower bound of the range (inf)
    assert (got < 0).sum() == (want < 0).sum() > 0  # collisions (positive control) are all found


def test_lift_is_memoised_and_read_only() -> None:
    q = np.array([0.2, 0.6, -1.2, 0.6, 0.1])
    a, b = lift(q), lift(q.copy())
    assert a is b and not a.flags.writeable
    assert np.allclose(a[0], q) and np.isclose(np.linalg.norm(fk(a[-1])[:3, 3] - fk(q)[:3, 3]), L)

"""The walk planner's arm model checks against their straightforward forms: foot_b's clearance
in one batch per set of checked cubes, and RRT-Connect's blocked test on capped distances,
decide exactly as the exact distances do."""

from __future__ import annotations

import numpy as np
import pytest

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, MODULE_EDGE_M, fk_batch, ik
from maniskill_recon.motion import chain_clearance, chain_collides, face_frame, self_clearance
from maniskill_recon.motion.arm_geometry import COLLISION_MARGIN_M, foot_b_clearance
from maniskill_recon.motion.self_collision import SELF_GAP_M
from maniskill_recon.motion.swing_plan import make_swing
from maniskill_recon.motion.walk_model import FOOT_B_MARGIN_M, FOOT_END_WINDOW_M, SWING_CLEARANCE_M, ArmModel

L = MODULE_EDGE_M


def _reference_foot_clearance(model: ArmModel, qs: np.ndarray) -> np.ndarray:
    """foot_b's clearance cube set by cube set, as the planner computed it before batching."""
    d = foot_b_clearance(model.root, qs, model.foot_cubes)
    feet = (model.root @ fk_batch(qs))[:, :3, 3]
    for cube in {c.tobytes(): c for c, _ in model.ends}.values():
        places = [f for c, f in model.ends if np.array_equal(c, cube)]
        away = np.all([np.linalg.norm(feet - f, axis=1) > FOOT_END_WINDOW_M for f in places], axis=0)
        if away.any():
            d[away] = np.minimum(d[away], foot_b_clearance(model.root, qs[away], cube[None]))
    return d


def _cases() -> list[tuple[ArmModel, np.ndarray]]:
    """(model, postures): a step along a row of modules with one beside it (with and without the
    module foot_a stands on, which every posture comes within the swing clearance of), and a
    step between two faces of one module (foot_b stands on the same cube at both ends), each
    with samples of its swings and postures scattered about them."""
    rng = np.random.default_rng(0)
    out = []
    row = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [2, 1, 1]]) * L
    one = np.zeros((1, 3))
    for cubes, root, start, goal in (
        (row, face_frame((0, 0, 0), 4), face_frame((1, 0, 0), 4), face_frame((3, 0, 0), 4)),
        (one, face_frame((0, 0, 0), 0), face_frame((0, 0, 0), 3), face_frame((0, 0, 0), 1, 1)),
    ):
        inv = np.linalg.inv(root)
        q0 = next(q for q in ik(inv @ start) if not chain_collides(root, q, cubes))
        q1 = next(q for q in ik(inv @ goal) if not chain_collides(root, q, cubes))
        qs = np.vstack([make_swing(q0, q1, h).samples for h in (L, 2 * L)])[::3]
        qs = np.vstack([qs, qs[rng.integers(0, len(qs), 300)] + rng.normal(0.0, 0.4, (300, 5))])
        qs = np.vstack([qs, rng.uniform(*np.asarray(JOINT_LIMITS_RAD).T, size=(200, 5))])
        for some in (cubes, cubes[1:]) if len(cubes) > 1 else (cubes,):
            out.append((ArmModel.for_swing(root, some, [q0, q1]), qs))
    return out


@pytest.fixture(scope="module")
def cases() -> list[tuple[ArmModel, np.ndarray]]:
    return _cases()


def test_foot_clearance_is_the_cube_by_cube_one_bit_for_bit(cases: list[tuple[ArmModel, np.ndarray]]) -> None:
    for model, qs in cases:
        assert model.ends
        got, want = model.foot_clearance(qs), _reference_foot_clearance(model, qs)
        np.testing.assert_array_equal(got, want)
        for i in range(0, 300, 13):  # small batches (as in RRT-Connect's edges) the same
            np.testing.assert_array_equal(model.foot_clearance(qs[i : i + 13]), want[i : i + 13])
        # positive control: the cubes stood on count away from their faces (the plate inside its
        # own module) and not near them, so both kinds of posture were drawn
        alone = foot_b_clearance(model.root, qs, model.foot_cubes)
        assert (got < alone).any() and (got < 0.0).any()
        feet = (model.root @ fk_batch(qs))[:, :3, 3]
        near = np.min([np.linalg.norm(feet - f, axis=1) for _, f in model.ends], axis=0) <= FOOT_END_WINDOW_M
        assert near.any() and (~near).any()


def _exact_blocked(model: ArmModel, qs: np.ndarray, clearance: float) -> np.ndarray:
    """Per posture: the blocked test from the exact (uncapped) distances."""
    return (
        (chain_clearance(model.root, qs, model.cubes) < COLLISION_MARGIN_M + clearance)
        | (model.foot_clearance(qs) < FOOT_B_MARGIN_M + clearance)
        | (self_clearance(qs) < SELF_GAP_M + clearance)
    )


@pytest.mark.parametrize("clearance", [0.0, SWING_CLEARANCE_M])
def test_blocked_decides_like_the_exact_distances(
    cases: list[tuple[ArmModel, np.ndarray]], clearance: float
) -> None:
    for model, qs in cases:
        blocked = model.blocked(clearance)
        want = _exact_blocked(model, qs, clearance)
        got = np.array([blocked(q[None]) for q in qs[::2]])
        np.testing.assert_array_equal(got, want[::2])
        assert want.any() and (clearance > 0.0 and model.always_near or (~want).any())
        # whole edges: blocked exactly when one of their postures is
        edges = [qs[i : i + 5] for i in range(0, len(qs) - 5, 5)]
        assert [blocked(e) for e in edges] == [bool(want[i : i + 5].any()) for i in range(0, len(qs) - 5, 5)]
    # positive control: self-collisions alone block (postures clear of the structure)
    model, qs = cases[1]
    structure = (chain_clearance(model.root, qs, model.cubes) < COLLISION_MARGIN_M + clearance) | (
        model.foot_clearance(qs) < FOOT_B_MARGIN_M + clearance
    )
    only_self = ~structure & (self_clearance(qs) < SELF_GAP_M + clearance)
    assert only_self.any()
    assert all(model.blocked(clearance)(q[None]) for q in qs[only_self])

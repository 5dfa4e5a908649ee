"""The swing planner's lazy ranking: the same swing as scoring every sample of every candidate."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from maniskill_recon.kinematics import MODULE_EDGE_M, fk, ik
from maniskill_recon.motion import chain_clearance, chain_collides, face_frame
from maniskill_recon.motion.swing_plan import (
    LIFTS_M,
    RRT_ENDS,
    Swing,
    _leaders,
    _Option,
    _upright,
    lift,
    make_swing,
    plan_swing,
)
from maniskill_recon.motion.walk_model import SWING_CLEARANCE_M, ArmModel

L = MODULE_EDGE_M


def exhaustive_swing(
    root: np.ndarray, q0: np.ndarray, ends: list[tuple[int, np.ndarray]], cubes: np.ndarray, land: bool
) -> tuple[int, np.ndarray, Swing]:
    """The swing planner without RRT-Connect as it was before the lazy ranking: every sample of
    every candidate scored with the exact :meth:`ArmModel.clearance`."""
    options: list[tuple[int, int, float, int, np.ndarray, Swing]] = []

    def add(q1: np.ndarray, height: float, vias: Sequence[np.ndarray] = ()) -> None:
        sw = make_swing(q0, q1, height, vias, land)
        clear = ArmModel.for_swing(root, cubes, [q0, q1]).clearance(sw.samples[1:-1])
        travel = float(np.abs(np.diff(sw.samples, axis=0)).sum())
        options.append(
            (int((clear < 0).sum()), int((clear < SWING_CLEARANCE_M).sum()), travel, len(options), q1, sw)
        )

    for height in LIFTS_M:
        for _, q1 in ends:
            add(q1, height)
        if min(o[0] for o in options) == 0:
            break
    if min(o[0] for o in options) > 0:
        for *_, q1, _ in sorted(options, key=lambda o: o[:4])[:RRT_ENDS]:
            add(q1, L, [_upright(lift(q0)[-1]), _upright(lift(q1)[-1] if land else q1)])
    hits, _, _, _, q_end, sw = min(options, key=lambda o: o[:4])
    return hits, q_end, sw


def _row() -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, np.ndarray]]]:
    """foot_a on top of the first of a row of four modules, foot_b on the second one's top, to
    step onto the fourth one's top; a module sits beside and above the third one (the last row
    of the returned cubes: leave it out for a free row)."""
    cubes = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [2, 1, 1]]) * L
    root = face_frame((0, 0, 0), 4)
    q0 = ik(np.linalg.inv(root) @ face_frame((1, 0, 0), 4))
    q0 = next(q for q in q0 if not chain_collides(root, q, cubes))
    target = np.linalg.inv(root) @ face_frame((3, 0, 0), 4)
    ends = [(0, q) for q in ik(target) if not chain_collides(root, q, cubes)]
    return root, q0, cubes, ends


def _assert_same(a: tuple[int, np.ndarray, Swing], b: tuple[int, np.ndarray, Swing]) -> None:
    assert a[0] == b[0]
    assert a[1].tobytes() == b[1].tobytes()
    assert a[2].samples.tobytes() == b[2].samples.tobytes() and a[2].duration == b[2].duration


def test_plan_swing_picks_the_swing_exhaustive_scoring_picks() -> None:
    root, q0, cubes, ends = _row()
    assert len(ends) >= 2
    got = plan_swing(root, q0, ends, cubes, land=True, rrt=False)
    _assert_same(got, exhaustive_swing(root, q0, ends, cubes, land=True))
    # and without it
    free = plan_swing(root, q0, ends, cubes[:4], land=True, rrt=False)
    _assert_same(free, exhaustive_swing(root, q0, ends, cubes[:4], land=True))
    assert free[0] == 0


def test_a_swing_through_a_module_is_counted_as_hitting_it() -> None:
    """Positive control of the lazy counts: a module put where the straight swing's foot passes."""
    root, q0, cubes, ends = _row()
    q1 = ends[0][1]
    sw = make_swing(q0, q1, L)
    mid = sw.samples[len(sw.samples) // 2]
    blocker = (root @ fk(mid))[:3, 3]
    walled = np.vstack([cubes[:4], blocker])
    model = ArmModel.for_swing(root, walled, [q0, q1])
    option = _Option(0, q1, sw, model)
    option.score()
    exact = model.clearance(sw.samples[1:-1])
    assert option.hits == int((exact < 0).sum()) > 0
    assert option.near == int((exact < SWING_CLEARANCE_M).sum())
    hits, _, _ = plan_swing(root, q0, [(0, q1)], walled, land=True, rrt=False)
    assert hits == exhaustive_swing(root, q0, [(0, q1)], walled, land=True)[0]


def test_counted_clearance_decides_like_the_exact_clearance() -> None:
    root, q0, cubes, ends = _row()
    rng = np.random.default_rng(0)
    qs = np.vstack([make_swing(q0, q, h).samples for _, q in ends for h in LIFTS_M])[::4]
    qs = np.vstack([qs, qs[rng.integers(0, len(qs), 500)] + rng.normal(0.0, 0.3, (500, 5))])
    upright = np.zeros((20, 5))  # the straight arm, turned about its rolls: far from everything
    upright[:, [0, 4]] = rng.uniform(-np.pi, np.pi, (20, 2))
    qs = np.vstack([qs, upright])
    for some in (cubes, cubes[1:]):  # with the cube foot_a stands on, and without it
        model = ArmModel.for_swing(root, some, [q0, ends[0][1]])
        exact, counted = model.clearance(qs), model.counted_clearance(qs)
        for t in (0.0, 0.01, SWING_CLEARANCE_M):
            np.testing.assert_array_equal(counted < t, exact < t)
        assert (exact < 0).any() and ((exact >= 0) & (exact < SWING_CLEARANCE_M)).any()
        assert not np.array_equal(counted, exact)  # it does save work (values differ off the thresholds)
        # the tie-break's count is known unscored exactly when foot_a stands on one of the cubes
        assert model.always_near == (some is cubes)
        assert (exact < SWING_CLEARANCE_M).all() == model.always_near


def test_chain_clearance_is_exact_up_to_exact_m() -> None:
    root, q0, cubes, ends = _row()
    rng = np.random.default_rng(1)
    qs = np.vstack(
        [q0 + rng.normal(0.0, 0.6, (400, 5)), np.vstack([make_swing(q0, q, L).samples for _, q in ends])]
    )
    cubes = cubes[1:]  # not the one foot_a stands on (always 0.1 m from the chain)
    full = chain_clearance(root, qs, cubes)
    assert (full >= 0.12).any()
    for exact_m in (0.02, 0.05, 0.12):
        capped = chain_clearance(root, qs, cubes, exact_m=exact_m)
        below = full < exact_m
        assert below.any()
        np.testing.assert_array_equal(capped[below], full[below])
        assert (capped[~below] >= exact_m).all()


@pytest.mark.parametrize("seed", range(40))
def test_leaders_and_pruning_rank_like_full_scoring(seed: int) -> None:
    """Synthetic options (clearances drawn at random, chunk boundaries crossed): the lazily ranked
    best and leaders are the fully scored ones, in order."""
    rng = np.random.default_rng(seed)

    class Table:  # counted_clearance of a "posture" is a table look-up by its first joint
        def __init__(self, clear: np.ndarray, always_near: bool) -> None:
            self.clear, self.always_near = clear, always_near

        def counted_clearance(self, qs: np.ndarray) -> np.ndarray:
            return self.clear[qs[:, 0].astype(int)]

    options, truth = [], []
    for i in range(int(rng.integers(1, 8))):
        n = int(rng.integers(3, 700))
        near = bool(seed % 2)  # every sample near: the tie-break counted without scoring
        clear = rng.choice([-0.01, 0.01, 0.05], size=n, p=rng.dirichlet(np.ones(3)) * 0.2 + [0.0, 0.1, 0.7])
        if near:
            clear = np.minimum(clear, 0.01)
        samples = np.zeros((n + 2, 5))
        samples[1:-1, 0] = np.arange(n)
        samples[:, 1] = np.linspace(0.0, rng.uniform(0.1, 3.0), n + 2)  # travel
        o = _Option(i, np.zeros(5), Swing((), samples, 0.0), Table(clear, near))  # type: ignore[arg-type]
        options.append(o)
        truth.append(((clear < 0).sum(), (clear < SWING_CLEARANCE_M).sum(), o.travel, i))
    best = None
    for o in sorted(options, key=lambda o: (o.travel, o.index)):
        o.score(best)
        if o.done and (best is None or o.key() < best.key()):
            best = o
    assert best is not None and best.key() == min(truth)
    k = min(3, len(options))
    assert [o.key() for o in _leaders(options, k)] == sorted(truth)[:k]


def test_a_step_between_two_faces_of_one_module_is_free_but_not_through_it() -> None:
    """foot_a on a module's +x face, foot_b on its -y face, stepping onto its +y face (station16's
    il_a3c_arm plan, move 12: every swing was refused because the plate on one face counted as
    a collision with the module it also stands on at the other end)."""
    from maniskill_recon.motion.trajectory import translated
    from maniskill_recon.motion.walk_model import FOOT_END_WINDOW_M

    cubes = np.zeros((1, 3))
    root = face_frame((0, 0, 0), 0)
    start = np.linalg.inv(root) @ face_frame((0, 0, 0), 3)
    q0 = next(q for q in ik(start) if not chain_collides(root, q, cubes))
    ends = [
        (r, q)
        for r in range(4)
        for q in ik(np.linalg.inv(root) @ face_frame((0, 0, 0), 1, r))
        if not chain_collides(root, q, cubes)
    ]
    hits, q_end, sw = plan_swing(root, q0, ends, cubes, land=True, rrt=False)
    assert hits == 0
    model = ArmModel.for_swing(root, cubes, [q0, q_end])
    assert len(model.ends) == 2 and len(model.foot_cubes) == 0
    assert (model.clearance(sw.samples[1:-1]) >= 0.0).all()
    # the module is still checked away from both faces: the plate 15 cm into it is a collision
    inside = ik(translated(start, [0.0, 0.0, -0.15]), q_ref=q0)
    above = ik(translated(start, [0.0, 0.0, 0.01]), q_ref=q0)
    assert len(inside) and len(above) and FOOT_END_WINDOW_M < 0.15
    assert model.foot_clearance(inside[:1])[0] < 0.0
    assert model.foot_clearance(above[:1])[0] > 0.0

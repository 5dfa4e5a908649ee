"""Tests of the arm's self-collision model, the joint-space RRT-Connect and the swing planner."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, MODULE_EDGE_M, fk, fk_batch, ik
from maniskill_recon.kinematics.constants import HUB_LENGTH_M, LINK_RADIUS_M
from maniskill_recon.motion import joint_positions, self_clearance, self_collides
from maniskill_recon.motion.arm_geometry import pitch_axis
from maniskill_recon.motion.joint_planner import edge_free, rrt_connect, shortcut
from maniskill_recon.motion.self_collision import (
    FOOT_HUBS,
    FOOT_LINKS,
    FOOT_TILE_RADIUS_M,
    FOOT_TILES,
    LINK_PAIRS,
    point_segment_distance,
    segment_distance,
)

coords = st.floats(-2.0, 2.0, allow_nan=False)
points = st.tuples(coords, coords, coords).map(np.array)


def _dense(a: np.ndarray, b: np.ndarray, n: int = 2001) -> np.ndarray:
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


@settings(max_examples=200, deadline=None)
@given(points, points, points, points)
# nearly parallel segments sharing an endpoint (s = 0 alone gave 6e-8 instead of 0)
@example(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), np.array([0.0, 5.960464477539063e-08, 1.0]))
def test_segment_distance_is_the_dense_minimum(p1, q1, p2, q2) -> None:
    if np.linalg.norm(q1 - p1) < 1e-3 or np.linalg.norm(q2 - p2) < 1e-3:
        return
    A, B = _dense(p1, q1), _dense(p2, q2)
    brute = float(np.min(np.linalg.norm(A[:, None] - B[None, ::20], axis=-1)))
    d = float(segment_distance(p1, q1, p2, q2))
    # exact: never above the sampled minimum, and below it by at most the sample spacing
    assert d <= brute + 1e-9
    assert d >= brute - 20 * max(np.linalg.norm(q2 - p2), np.linalg.norm(q1 - p1)) / 2000


def test_segment_distance_parallel_and_crossing() -> None:
    z = np.zeros(3)
    x = np.array([1.0, 0.0, 0.0])
    assert segment_distance(z, x, z + [0.5, 0.3, 0.0], x + [0.5, 0.3, 0.0]) == pytest.approx(0.3)
    assert segment_distance(z, x, z + [1.5, 0.3, 0.0], x + [1.5, 0.3, 0.0]) == pytest.approx(
        np.hypot(0.5, 0.3)
    )
    assert segment_distance(z, x, np.array([0.5, -1.0, 0.2]), np.array([0.5, 1.0, 0.2])) == pytest.approx(0.2)
    assert point_segment_distance(np.array([2.0, 1.0, 0.0]), z, x) == pytest.approx(np.hypot(1.0, 1.0))


def _brute_clearance(q: np.ndarray) -> float:
    """The model's clearance by dense sampling of the link axes (1 mm), from its definition."""
    J = joint_positions(q)
    axes = [_dense(J[k], J[k + 1], 751) for k in range(4)]
    feet = [FOOT_TILES[:, :3], (fk_batch(q[None])[0] @ FOOT_TILES.T)[:3].T]
    r, rt = LINK_RADIUS_M, FOOT_TILE_RADIUS_M
    gaps = [np.linalg.norm(axes[i][:, None] - axes[k][None], axis=-1).min() - 2 * r for i, k in LINK_PAIRS]
    y = pitch_axis(q)
    hub = [_dense(J[k] - y * HUB_LENGTH_M / 2, J[k] + y * HUB_LENGTH_M / 2, 177) for k in range(4)]
    for tiles, links, hubs in zip(feet, FOOT_LINKS, FOOT_HUBS, strict=True):
        gaps += [np.linalg.norm(tiles[:, None] - axes[k][None], axis=-1).min() - rt - r for k in links]
        gaps += [np.linalg.norm(tiles[:, None] - hub[k][None], axis=-1).min() - rt - r for k in hubs]
    gaps.append(np.linalg.norm(feet[0][:, None] - feet[1][None], axis=-1).min() - 2 * rt)
    return float(min(gaps))


def test_self_clearance_matches_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(*np.asarray(JOINT_LIMITS_RAD).T, size=(40, 5))
    got = self_clearance(q)
    want = np.array([_brute_clearance(x) for x in q])
    np.testing.assert_allclose(got, want, atol=2e-3)
    assert (got <= want + 1e-9).all()  # the closed form is never more optimistic than the samples
    assert got.min() < 0.0 < got.max()  # both colliding and free postures were drawn


def test_self_clearance_of_the_straight_arm_and_a_fold() -> None:
    # straight: foot_a's centre tile (plate mid-thickness) to link2, which starts at j2 (0.5 m up)
    assert self_clearance(np.zeros(5))[0] == pytest.approx(0.5 - 0.015 - FOOT_TILE_RADIUS_M - LINK_RADIUS_M)
    assert not self_collides(np.zeros((1, 5)))[0]
    # j3 and j4 folded to their limits bring foot_b back onto link1 and foot_a
    folded = np.array([[0.0, 0.0, 2.87, 2.87, 0.0]])
    assert self_collides(folded)[0]


def _maze(qs: np.ndarray) -> bool:
    """A wall at x in [0.4, 0.6] with an opening above y = 0.8."""
    return bool(((np.abs(qs[:, 0] - 0.5) < 0.1) & (qs[:, 1] < 0.8)).any())


def test_rrt_connect_finds_a_free_path_through_the_opening() -> None:
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    start, goal = np.array([0.1, 0.1]), np.array([0.9, 0.1])
    path = rrt_connect(_maze, start, goal, box, seed=1)
    assert path is not None
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    assert all(edge_free(_maze, a, b) for a, b in zip(path, path[1:], strict=False))
    assert max(p[1] for p in path) >= 0.8  # it went through the opening
    again = rrt_connect(_maze, start, goal, box, seed=1)
    assert again is not None and all(np.array_equal(a, b) for a, b in zip(path, again, strict=True))


def test_rrt_connect_gives_up_on_a_closed_wall() -> None:
    def wall(qs: np.ndarray) -> bool:
        return bool((np.abs(qs[:, 0] - 0.5) < 0.1).any())

    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    assert rrt_connect(wall, np.array([0.1, 0.1]), np.array([0.9, 0.1]), box, max_samples=300) is None


def test_shortcut_keeps_only_needed_knots() -> None:
    detour = [np.array(p, dtype=float) for p in [(0.1, 0.1), (0.2, 0.5), (0.3, 0.9), (0.7, 0.9), (0.9, 0.1)]]
    out = shortcut(detour, _maze)
    assert len(out) < len(detour)
    assert all(edge_free(_maze, a, b) for a, b in zip(out, out[1:], strict=False))
    assert shortcut([detour[0], detour[1]], _maze) == [detour[0], detour[1]]


def test_a_folded_start_lifts_only_as_far_as_is_free_and_still_swings_clear() -> None:
    from maniskill_recon.motion.swing_plan import free_lift, lift, plan_swing
    from maniskill_recon.motion.walk_model import ArmModel

    # foot_b docked with the arm folded (j3 near its limit): lifting it straight by a module edge
    # would fold link4 through link1, so the direct swings all collide with the arm itself
    q0 = np.array([-np.pi / 2, 1.023, 2.666, -2.118, -3.14])
    q1 = np.array([-np.pi / 4, 0.0, 1.231, 1.911, 2.356])
    root, none = np.eye(4), np.zeros((0, 3))
    assert self_collides(lift(q0)).any()
    model = ArmModel.for_swing(root, none, [q0, q1])
    h = free_lift(q0, model.collides)
    assert h is not None and 0.0 < h < MODULE_EDGE_M
    hits, q_end, swing = plan_swing(root, q0, [(0, q1)], none, land=False)
    assert hits == 0
    np.testing.assert_allclose(swing.samples[0], q0, atol=1e-9)
    np.testing.assert_allclose(swing.samples[-1], q1, atol=1e-9)
    assert (model.clearance(swing.samples[1:-1]) >= 0.0).all()


def test_the_cube_foot_b_stands_on_is_left_out_of_its_check_even_a_hair_off() -> None:
    from maniskill_recon.motion import face_frame
    from maniskill_recon.motion.walk_model import ArmModel

    cubes = np.array([[0.0, 0.0, 0.0], [MODULE_EDGE_M, 0.0, 0.0], [5.0, 5.0, 5.0]])
    root = face_frame((0, 0, 0), 4)  # foot_a on top of cube 0
    step = np.linalg.inv(root) @ face_frame((1, 0, 0), 4)  # foot_b on top of cube 1
    q = ik(step)[1] + 1e-4  # the arched branch, as measured in physics: not exactly on the face
    model = ArmModel.for_swing(root, cubes, [q])
    np.testing.assert_array_equal(model.foot_cubes, cubes[[0, 2]])
    assert model.clearance(q[None])[0] > 0.0  # the plate on its own face is no collision


def test_walk_refuses_a_step_whose_every_swing_touches(monkeypatch: pytest.MonkeyPatch) -> None:
    from maniskill_recon.assets import default_task
    from maniskill_recon.motion import SurfaceMap, swing_plan, walking

    config = default_task().initial
    smap = SurfaceMap.build(config)
    a = min(smap.graph)
    b = min(smap.graph[a])
    root = smap.foothold(a, 0)
    q = next(x for x in ik(np.linalg.inv(root) @ smap.foothold(b, 0)))
    c = next(n for n in sorted(smap.graph[b]) if n != a)

    def touching(root, q0, ends, cubes, land, **kwargs):  # noqa: ANN001, ANN003, ANN202
        return 3, ends[0][1], swing_plan.make_swing(q0, ends[0][1], land=land)

    monkeypatch.setattr(walking, "plan_swing", touching)
    with pytest.raises(swing_plan.WalkError, match=f"no collision-free step from surface node {b}"):
        walking.walk(config, smap, [b, c], walking.ArmState(smap.foothold(b, 0), q))


def test_foot_b_may_not_sweep_through_the_module_it_stands_on_away_from_its_face() -> None:
    """The cube under foot_b at a swing's end is left out only near that end: the plate pushed
    15 cm into it is a collision, 1 cm above it is not."""
    from maniskill_recon.motion import face_frame
    from maniskill_recon.motion.trajectory import translated
    from maniskill_recon.motion.walk_model import FOOT_END_WINDOW_M, ArmModel

    cubes = np.array([[0.0, 0.0, 0.0], [MODULE_EDGE_M, 0.0, 0.0]])
    root = face_frame((0, 0, 0), 4)
    on_face = np.linalg.inv(root) @ face_frame((1, 0, 0), 4)
    q_end = ik(on_face)[1]
    model = ArmModel.for_swing(root, cubes, [q_end])
    assert len(model.foot_cubes) == 1 and len(model.ends) == 1
    inside = ik(translated(on_face, [0.0, 0.0, -0.15]), q_ref=q_end)
    above = ik(translated(on_face, [0.0, 0.0, 0.01]), q_ref=q_end)
    assert len(inside) and len(above) and FOOT_END_WINDOW_M < 0.15
    assert model.foot_clearance(inside[:1])[0] < 0.0
    assert model.foot_clearance(above[:1])[0] > 0.0


def test_a_walk_whose_last_landing_leaves_the_arm_stuck_detours() -> None:
    """``finish`` refuses the end state with the free foot left on the start face: the walk goes
    round through another face; refusing every end keeps the free direct step."""
    from maniskill_recon.assets import default_task
    from maniskill_recon.motion import SurfaceMap, walking

    config = default_task().initial
    smap = SurfaceMap.build(config)
    a = min(smap.graph)
    b = min(smap.graph[a])
    q = next(x for x in ik(np.linalg.inv(smap.foothold(a, 0)) @ smap.foothold(b, 0)))
    # standing on b with foot_b on a: walk back onto a
    start = walking.ArmState(smap.foothold(a, 0), q).swapped(smap.foothold(b, 0))
    centre_a = smap.foothold(a, 0)[:3, 3]

    def not_from_b(after: walking.ArmState) -> bool:
        free_foot = (after.root @ fk(after.q))[:3, 3]
        return float(np.linalg.norm(free_foot - smap.foothold(b, 0)[:3, 3])) > 0.05

    end, stats = walking.walk(config, smap, [b, a], start, finish=not_from_b)
    assert stats["nodes"][0] == b and stats["nodes"][-1] == a and len(stats["nodes"]) >= 3
    assert np.linalg.norm(end.root[:3, 3] - centre_a) < 1e-6
    assert not_from_b(end)
    # when no landing passes, the detours run out (bounded) and a free last step is kept
    end, stats = walking.walk(config, smap, [b, a], start, finish=lambda after: False)
    assert stats["nodes"][-1] == a and np.linalg.norm(end.root[:3, 3] - centre_a) < 1e-6


def test_a_lift_from_a_roll_at_its_stop_stays_on_its_branch() -> None:
    """A re-rooted posture with j1 at -pi (IK reports a hair past it as +pi): the lift keeps j1 at
    its stop instead of jumping to another branch (which needed 1.8e5 samples and no continuous
    motion); a line that cannot be sampled continuously is refused."""
    from maniskill_recon.motion.handling import dense_line
    from maniskill_recon.motion.swing_plan import lift
    from maniskill_recon.motion.trajectory import translated

    q = np.array([-np.pi, -1.023, 2.666 * -1, 2.118, np.pi / 2])
    up = lift(q, MODULE_EDGE_M)
    assert 2 < len(up) < 500
    assert np.abs(np.diff(up, axis=0)).max() < 0.1  # continuous
    assert np.all(up[:, 0] == -np.pi)
    T = fk(q)
    with pytest.raises(ValueError, match="leaves its IK branch"):
        dense_line(T, translated(T, 0.3 * T[:3, 2]), q)  # without roll_stops: the branch jumps

"""Tests of maniskill_recon.motion: the surface map (Algorithm 2, eq. 2), A* and the trajectories."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maniskill_recon.kinematics import MODULE_EDGE_M, fk, ik
from maniskill_recon.kinematics.constants import ARM_LENGTH_M
from maniskill_recon.model.files import load_task
from maniskill_recon.model.orientation import DIRECTION_VECTORS, ROTATION_FACES, orientation_from_faces
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.motion import (
    SurfaceMap,
    cartesian_line,
    chain_collides,
    face_frame,
    handling_path,
    joint_positions,
    joint_trajectory,
    max_step_manhattan,
    quintic,
    quintic_eval,
)
from maniskill_recon.motion.handling import dense_line
from maniskill_recon.motion.trajectory import HandlingPath, interpolate_pose, rot_exp, rot_log, translated

L = MODULE_EDGE_M
DEFAULT16 = Path(__file__).resolve().parents[1] / "assets" / "spacecraft" / "default16.task.json"
ROT = orientation_from_faces(["-y", "+x", "+y", "-x", "+z", "-z"])  # local face 3 points to world -x

TWO = Configuration.from_modules([(0, "core", (0, 0, 0), 0), (1, "a", (1, 0, 0), 0)])
SEVEN = Configuration.from_modules(
    [
        (0, "core", (0, 0, 0), 0),
        (1, "a", (1, 0, 0), ROT),
        (2, "a", (2, 0, 0), 5),
        (3, "b", (0, 1, 0), 11),
        (4, "b", (0, 2, 0), 0),
        (5, "c", (1, 0, 1), 17),
        (6, "c", (2, -1, 0), 23),
    ]
)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.inv(a) @ b


def cubes(config: Configuration, exclude: frozenset[int] = frozenset()) -> np.ndarray:
    return np.array([c for p, c in enumerate(config.cells) if p not in exclude], dtype=float) * L


# --------------------------------------------------------------------------- surface map


def test_node_numbering_two_modules() -> None:
    smap = SurfaceMap.build(TWO)
    # Module 0 loses its +x face (0), module 1 its -x face (local 2): 12 - 2 = 10 free faces.
    assert sorted(smap.graph.nodes) == [1, 2, 3, 4, 5, 6, 7, 9, 10, 11]
    rotated = Configuration(TWO.ids, TWO.types, TWO.cells, (0, ROT))
    nodes = set(SurfaceMap.build(rotated).graph.nodes)
    assert len(nodes) == 10 and SurfaceMap.node_id(1, 3) not in nodes and SurfaceMap.node_id(1, 2) in nodes


@pytest.mark.parametrize("config", [TWO, SEVEN], ids=["two", "seven"])
def test_node_attributes_and_footholds(config: Configuration) -> None:
    smap = SurfaceMap.build(config)
    occupied = set(config.cells)
    expected = 0
    for pos, (cell, o) in enumerate(zip(config.cells, config.orientations, strict=True)):
        for face in range(6):
            n = DIRECTION_VECTORS[ROTATION_FACES[o][face]]
            free = tuple(int(v) for v in np.add(cell, n)) not in occupied
            expected += free
            node = pos * 6 + face
            assert (node in smap.graph) == free
            if free:
                attrs = smap.graph.nodes[node]
                assert (attrs["pos"], attrs["face"]) == (pos, face) and node == smap.node_id(pos, face)
                for roll in range(4):
                    P = smap.foothold(node, roll)
                    np.testing.assert_allclose(P[:3, :3] @ P[:3, :3].T, np.eye(3), atol=1e-12)
                    assert np.linalg.det(P[:3, :3]) == pytest.approx(1.0)
                    np.testing.assert_array_equal(P[:3, 2], n)
                    np.testing.assert_allclose(P[:3, 3], (np.array(cell) + 0.5 * n) * L)
    assert smap.graph.number_of_nodes() == expected


def test_joint_positions_match_fk() -> None:
    q = np.random.default_rng(0).uniform(-2.5, 2.5, (50, 5))
    J = joint_positions(q)
    np.testing.assert_allclose(J[:, 4], np.stack([fk(x)[:3, 3] for x in q]), atol=1e-12)
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(J, axis=1), axis=2), np.tile([0.5, 0.75, 0.75, 0.5], (50, 1))
    )


def test_known_walking_steps_are_edges() -> None:
    g = SurfaceMap.build(TWO).graph
    top0, top1 = SurfaceMap.node_id(0, 4), SurfaceMap.node_id(1, 4)
    assert g.has_edge(top0, top1)  # top -> top of the neighbour
    assert g.has_edge(top0, SurfaceMap.node_id(0, 1))  # over the convex edge onto the own side
    assert g.has_edge(top0, SurfaceMap.node_id(1, 0))  # over the neighbour's far edge


@pytest.mark.parametrize("config", [TWO, SEVEN], ids=["two", "seven"])
def test_edges_match_ik_and_collision_test(config: Configuration) -> None:
    smap = SurfaceMap.build(config)
    g, obstacles = smap.graph, cubes(config)
    for u, v, data in g.edges(data=True):
        a, b = min(u, v), max(u, v)
        T = relative(smap.foothold(a), smap.foothold(b, data["roll"]))
        assert len(ik(T)) > 0
        np.testing.assert_allclose(fk(data["q"]), T, atol=1e-9)
        assert not chain_collides(smap.foothold(a), data["q"], obstacles)
    rejected = 0
    for a, b in itertools.combinations(sorted(g.nodes), 2):
        if g.has_edge(a, b):
            continue
        Pa = smap.foothold(a)
        sols = [ik(relative(Pa, smap.foothold(b, r))) for r in range(4)]
        if sum(len(s) for s in sols) == 0:
            continue
        assert np.linalg.norm(Pa[:3, 3] - smap.foothold(b)[:3, 3]) <= ARM_LENGTH_M + 1e-9
        # IK succeeds, so the collision test must be what rejected every branch of every roll.
        assert all(chain_collides(Pa, s, obstacles).all() for s in sols if len(s))
        rejected += 1
    # Two modules: every non-edge is already out of IK reach; the L-shaped seven has real rejections.
    assert rejected > 0 or config is TWO


def test_exclude_treats_module_as_absent() -> None:
    smap = SurfaceMap.build(SEVEN, exclude={2})
    assert not any(smap.graph.nodes[v]["pos"] == 2 for v in smap.graph)
    # Module 1's face towards the excluded module 2 (world +x: local face 1 under ROT) is now free.
    assert (
        SurfaceMap.node_id(1, 1) in smap.graph
        and SurfaceMap.node_id(1, 1) not in SurfaceMap.build(SEVEN).graph
    )
    rebuilt = SurfaceMap.build(SEVEN).update(SEVEN, exclude={2})
    assert set(rebuilt.graph.edges) == set(smap.graph.edges)


def test_astar_matches_dijkstra() -> None:
    smap = SurfaceMap.build(SEVEN)
    g = smap.graph
    nodes = sorted(g.nodes)
    rng = np.random.default_rng(1)
    pairs = [tuple(int(x) for x in rng.choice(nodes, 2, replace=False)) for _ in range(25)]
    checked = 0
    for s, t in pairs:
        if not nx.has_path(g, s, t):
            with pytest.raises(nx.NetworkXNoPath):
                smap.path(s, t)
            continue
        best = nx.dijkstra_path_length(g, s, t)
        for heuristic in ("admissible", "paper"):
            path = smap.path(s, t, heuristic=heuristic)
            assert path[0] == s and path[-1] == t and all(g.has_edge(*e) for e in itertools.pairwise(path))
            if heuristic == "admissible":
                assert len(path) - 1 == best
            else:
                assert len(path) - 1 >= best
        checked += 1
    assert checked >= 10


def test_heuristics_bounds() -> None:
    smap = SurfaceMap.build(load_task(DEFAULT16).initial)
    D = max_step_manhattan()
    assert all(smap.manhattan(u, v) <= D for u, v in smap.graph.edges)
    goal = max(smap.graph.nodes)
    dist = nx.single_source_shortest_path_length(smap.graph, goal)
    assert all(smap.admissible_h(v, goal) <= d for v, d in dist.items())
    # The paper's h overestimates somewhere (one step spans several lattice units): not admissible.
    assert any(smap.manhattan(v, goal) > d for v, d in dist.items())


def test_build_time_16_modules() -> None:
    config = load_task(DEFAULT16).initial
    SurfaceMap.build(config)  # warm-up (numpy, cached step bound)
    t0 = time.perf_counter()
    smap = SurfaceMap.build(config)
    elapsed = time.perf_counter() - t0
    g = smap.graph
    print(f"default16: {g.number_of_nodes()} nodes, {g.number_of_edges()} edges, {elapsed:.3f} s")
    assert nx.is_connected(smap.graph)


# --------------------------------------------------------------------------- trajectories

vec5 = st.lists(st.floats(-3.0, 3.0), min_size=5, max_size=5).map(np.array)


@settings(max_examples=100, deadline=None)
@given(vec5, vec5, st.floats(0.2, 5.0), vec5, vec5, vec5, vec5)
def test_quintic_boundary_conditions(
    q0: np.ndarray, q1: np.ndarray, T: float, v0: np.ndarray, v1: np.ndarray, a0: np.ndarray, a1: np.ndarray
) -> None:
    c = quintic(q0, q1, T, v0, v1, a0, a1)
    pos, vel, acc = quintic_eval(c, np.array([0.0, T]))
    for got, want in ((pos, (q0, q1)), (vel, (v0, v1)), (acc, (a0, a1))):
        np.testing.assert_allclose(got, np.stack(want), rtol=0, atol=1e-9)


def test_joint_trajectory_rests_at_waypoints() -> None:
    W = np.array([[0.0, 0.3, 0.5, -0.2, 1.0], [0.4, -0.2, 0.9, 0.1, 0.0], [-0.3, 0.0, 0.2, 0.6, -1.0]])
    traj = joint_trajectory(W, [1.0, 1.5], dt=0.01)
    assert traj.t[0] == 0.0 and traj.t[-1] == pytest.approx(2.5)
    for time_, w in zip((0.0, 1.0, 2.5), W, strict=True):
        k = int(np.argmin(np.abs(traj.t - time_)))
        np.testing.assert_allclose(traj.q[k], w, atol=1e-12)
        np.testing.assert_allclose(traj.qd[k], 0.0, atol=1e-12)
        np.testing.assert_allclose(traj.qdd[k], 0.0, atol=1e-9)
    assert np.abs(np.diff(traj.q, axis=0)).max() < 0.05  # continuous


def test_rot_log_exp_roundtrip() -> None:
    rng = np.random.default_rng(2)
    for w in [*rng.normal(size=(20, 3)), [0.0, 0.0, math.pi], [math.pi, 0, 0], [1e-12, 0, 0]]:
        w = np.asarray(w, dtype=float)
        R = rot_exp(w)
        np.testing.assert_allclose(rot_exp(rot_log(R)), R, atol=1e-9)


def step_pose() -> np.ndarray:
    """foot_b on the top face of the neighbour module, seen from foot_a on the anchor's top."""
    return relative(face_frame((0, 0, 0), 4), face_frame((1, 0, 0), 4, 1))


def test_cartesian_line_endpoints() -> None:
    T1 = step_pose()
    T0 = translated(T1, np.array([0.0, 0.1, 0.3]))
    T0[:3, :3] = T0[:3, :3] @ rot_exp(np.array([0.0, 0.0, 0.7]))  # roll about z stays reachable
    q = cartesian_line(T0, T1, 15, ik(T0)[0])
    assert q.shape == (15, 5)
    np.testing.assert_allclose(fk(q[0]), T0, atol=1e-9)
    np.testing.assert_allclose(fk(q[-1]), T1, atol=1e-9)
    for k, s in enumerate(np.linspace(0, 1, 15)):
        np.testing.assert_allclose(fk(q[k]), interpolate_pose(T0, T1, s), atol=1e-9)
    assert np.abs(np.diff(q, axis=0)).max() < 0.3  # one branch, no jumps


def test_resampled_lines_keep_the_guide_branch_from_a_singular_start() -> None:
    """A dock line that starts with the arm stretched (q3 = 0; default16's fifth carry): both
    elbow branches leave the start equally near it (the positive control: nearest-the-previous
    sample alone is a tie, decided by rounding, which differs with the sample count and the
    machine). Guided by a line of either elbow, every resampling (the dense collision-check line,
    the executed quintic-timed line) ends where its guide does."""
    T2 = np.array([[-1.0, 0, 0, 2 * L], [0, -1, 0, L], [0, 0, 1, 2 * L], [0, 0, 0, 1]])
    T3 = translated(T2, np.array([0.0, 0.0, -L]))
    q2 = ik(T2)[0]
    assert q2[2] == 0.0
    T1 = interpolate_pose(T2, T3, 1.0 / 9.0)  # the line's second sample (of 10)
    first = sorted(ik(T1), key=lambda q: float(np.abs(q - q2).sum()))[:2]
    assert {bool(q[2] > 0) for q in first} == {True, False}  # the two nearest are the two elbows ...
    gaps = [float(np.abs(q - q2).sum()) for q in first]
    assert gaps[1] - gaps[0] < 1e-9  # ... equally near the start: a tie
    # a guide of each elbow: the start, then the line on from that elbow's second sample
    coarse = {bool(q[2] > 0): np.vstack([q2, cartesian_line(T1, T3, 9, q)]) for q in first}
    assert abs(coarse[True][-1][2] - coarse[False][-1][2]) > 2.0  # q3 = +-1.23: the two elbows
    for guide in coarse.values():
        for n in (10, 11, 12, 20, 37):
            np.testing.assert_allclose(cartesian_line(T2, T3, n, q2, guide)[-1], guide[-1], atol=1e-9)
        np.testing.assert_allclose(dense_line(T2, T3, q2, guide=guide)[-1], guide[-1], atol=1e-9)
        path = HandlingPath((T3, T2, T2, T3), np.stack([guide[-1], q2, q2, guide[-1]]), guide[::-1], guide)
        traj = path.trajectory(0.05, (2.0, 1.0, 5.5))
        np.testing.assert_allclose(traj.q[0], guide[-1], atol=1e-9)  # the retreat leaves on it
        np.testing.assert_allclose(traj.q[-1], guide[-1], atol=1e-9)  # the dock ends on it
        assert np.abs(np.diff(traj.q, axis=0)).max() < 0.3


def test_cartesian_line_unreachable_raises() -> None:
    T0 = step_pose()
    with pytest.raises(ValueError, match="unreachable at step"):
        cartesian_line(T0, translated(T0, np.array([10 * L, 0.0, 0.0])), 10, ik(T0)[0])


def test_handling_path() -> None:
    base = face_frame((0, 0, 0), 4)
    T_pick = relative(base, face_frame((2, 0, 0), 4))
    T_place = relative(base, face_frame((0, 2, 0), 4, 3))
    path = handling_path(T_pick, T_place, d=0.25)
    P0, P1, P2, P3 = path.poses
    np.testing.assert_allclose(P1[:3, 3] - P0[:3, 3], [0.0, 0.0, 0.25], atol=1e-12)
    np.testing.assert_allclose(P2[:3, 3] - P3[:3, 3], [0.0, 0.0, 0.25], atol=1e-12)
    for q, P in zip(path.q_key, path.poses, strict=True):
        np.testing.assert_allclose(fk(q), P, atol=1e-9)
    traj = path.trajectory(dt=0.05)
    np.testing.assert_allclose(fk(traj.q[0]), P0, atol=1e-9)
    np.testing.assert_allclose(fk(traj.q[-1]), P3, atol=1e-9)
    assert np.abs(np.diff(traj.q, axis=0)).max() < 0.2  # continuous across the three segments
    np.testing.assert_allclose(traj.qd[[0, -1]], 0.0, atol=1e-12)  # starts and ends at rest
    np.testing.assert_allclose(traj.qdd[[0, -1]], 0.0, atol=1e-12)


def test_joint_inertia_of_a_load_on_the_straight_arm() -> None:
    """Arm straight up (q = 0), a module held 0.25 m beyond foot_b: on j1's and j5's axes, so
    there only its own inertia counts; about the pitch axes, its distance from each joint."""
    from maniskill_recon.kinematics.constants import LINK_LENGTHS_M
    from maniskill_recon.motion.timing import LINK_MASSES_KG, joint_inertia

    a1, a2, a3, a4 = LINK_LENGTHS_M
    in_foot = np.eye(4)
    in_foot[2, 3] = -L / 2  # the module's centre half an edge beyond the plate (foot_b's -z)
    mass, own = 90.0, 90.0 * L**2 / 6
    bare = joint_inertia(np.zeros((1, 5)))[0]
    loaded = joint_inertia(np.zeros((1, 5)), (in_foot, mass, own))[0]
    np.testing.assert_allclose(loaded[[0, 4]] - bare[[0, 4]], own, rtol=1e-9)
    top = a1 + a2 + a3 + a4 + L / 2
    for j, height in zip((1, 2, 3), (a1, a1 + a2, a1 + a2 + a3), strict=True):
        assert loaded[j] - bare[j] == pytest.approx(mass * (top - height) ** 2 + own, rel=1e-9)
    # foot_b's own point mass about j4 (the last pitch joint), one link length a4 away
    assert bare[3] == pytest.approx(LINK_MASSES_KG[2] * (a4 / 2) ** 2 + LINK_MASSES_KG[3] * a4**2, rel=1e-9)


def test_carries_of_heavier_modules_take_longer() -> None:
    """Without a load only the speed limits time a carry; a load adds the effort bound, which
    grows with its mass (the 16 mm tracking failure of a 90 kg module at speed-bound timing)."""
    from maniskill_recon.motion.timing import durations_of, segment_time, velocity_time

    base = face_frame((0, 0, 0), 4)
    T_pick = relative(base, face_frame((2, 0, 0), 4))
    T_place = relative(base, face_frame((0, 2, 0), 4))
    path = handling_path(T_pick, T_place, d=L)
    in_foot = np.eye(4)
    in_foot[2, 3] = -L / 2
    free = durations_of(path)
    assert free[0] == velocity_time(path.retreat) and free[-1] == velocity_time(path.dock)
    light = durations_of(path, (in_foot, 20.0, 20.0 * L**2 / 6))
    heavy = durations_of(path, (in_foot, 120.0, 120.0 * L**2 / 6))
    assert all(f <= a <= b for f, a, b in zip(free, light, heavy, strict=True))
    assert heavy[1] > light[1] >= free[1]  # the swing: the effort bound decides the heavy one
    assert segment_time(path.retreat) == free[0]

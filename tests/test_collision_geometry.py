"""The planners' exact collision geometry (segment-box, box-box, swept sampling) against brute
force, the handling check on the rotated-module cases the old point test missed, and the layering
(planning never loads the simulator)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from maniskill_recon.kinematics import MODULE_EDGE_M, fk_batch
from maniskill_recon.motion.arm_geometry import chain_clearance, chain_segments, joint_positions
from maniskill_recon.motion.collision import (
    box_box_distance,
    point_box_distance,
    segment_box_distance,
    swept_samples,
)
from maniskill_recon.motion.handling import (
    DOCK_PENETRATION_M,
    PAYLOAD_REACH_M,
    SWEEP_STEP_M,
    _carried_clear,
    plan_handling,
)

L = MODULE_EDGE_M
coords = st.floats(-1.5, 1.5, allow_nan=False)
points = st.tuples(coords, coords, coords).map(np.array)
halves = st.tuples(*[st.floats(0.05, 0.6)] * 3).map(np.array)


@settings(max_examples=300, deadline=None)
@given(points, points, halves)
def test_segment_box_distance_is_the_dense_minimum(a, b, half) -> None:
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    brute = float(point_box_distance(a + t * (b - a), half).min())
    exact = float(segment_box_distance(a, b, half))
    # exact is a true minimum (never above any sample) and the samples are 1e-4 of the length apart
    assert exact <= brute + 1e-12
    assert brute - exact <= 1e-4 * np.linalg.norm(b - a) + 1e-12


def test_segment_box_distance_known_values() -> None:
    h = 0.25
    # parallel to a face, 0.1 above it
    assert math.isclose(float(segment_box_distance(np.array([-1, 0, 0.35]), np.array([1, 0, 0.35]), h)), 0.1)
    # passing a corner diagonally: closest to the edge x = y = 0.25 at distance sqrt(0.02)
    d = segment_box_distance(np.array([0.35, 0.35, -1.0]), np.array([0.35, 0.35, 1.0]), h)
    assert math.isclose(float(d), math.sqrt(0.02), rel_tol=1e-12)
    # through the box, and a point inside it
    assert float(segment_box_distance(np.array([-1, 0.1, 0.1]), np.array([1, 0.1, 0.1]), h)) == 0.0
    assert float(segment_box_distance(np.zeros(3), np.zeros(3), h)) == 0.0


def _surface_points(R: np.ndarray, p: np.ndarray, half: float, n: int = 31) -> np.ndarray:
    g = np.linspace(-1.0, 1.0, n)
    G = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return (G[np.abs(G).max(1) == 1.0] * half) @ R.T + p


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**31 - 1), points)
def test_box_box_distance_against_dense_surfaces(seed, offset) -> None:
    R = Rotation.random(random_state=seed).as_matrix()
    p = offset * 0.6
    exact = float(box_box_distance(R, p, L / 2, np.eye(3), np.zeros(3), L / 2))
    pts = _surface_points(R, p, L / 2)
    brute = float(point_box_distance(pts, L / 2).min())
    # a box inside the other has no surface point in it: its centre is
    if (np.abs(p) <= L / 2).all():
        brute = 0.0
    assert exact <= brute + 1e-9
    # the surface grid is L / 30 apart: a closest point is within half a grid diagonal of a sample
    assert brute - exact <= math.sqrt(2) * L / 30 / 2 + 1e-9
    # symmetric in its arguments
    back = float(box_box_distance(np.eye(3), np.zeros(3), L / 2, R, p, L / 2))
    assert math.isclose(exact, back, abs_tol=1e-9)


def test_box_box_distance_known_values() -> None:
    eye = np.eye(3)
    # face to face, 2 cm apart; flush neighbours touch (0); overlapping by 1 cm is 0 too
    assert math.isclose(float(box_box_distance(eye, [0.52, 0, 0], 0.25, eye, np.zeros(3), 0.25)), 0.02)
    assert float(box_box_distance(eye, [0.5, 0, 0], 0.25, eye, np.zeros(3), 0.25)) == 0.0
    assert float(box_box_distance(eye, [0.49, 0, 0], 0.25, eye, np.zeros(3), 0.25)) == 0.0
    # edge to edge: a box turned 45 deg about z, its edge 1 cm from the other's face
    Rz = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    x = 0.25 + 0.25 * math.sqrt(2) + 0.01
    assert math.isclose(float(box_box_distance(Rz, [x, 0, 0], 0.25, eye, np.zeros(3), 0.25)), 0.01)


def test_rotated_neighbours_that_the_shell_points_missed_are_caught() -> None:
    """The old test (98 points 2 mm inside the carried cube's surface) missed 3.3 cm of overlap at
    20 deg and 8.3 cm at 45 deg next to a neighbour; the box-box test sees both."""
    neighbour = np.array([[L, 0.0, 0.0]])
    for deg, gap in ((20, 0.033), (45, 0.083)):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
        half_extent = L / 2 * (math.cos(math.radians(deg)) + math.sin(math.radians(deg)))
        M[0, 3] = L - L / 2 - half_extent + gap  # the turned cube reaches `gap` into the neighbour
        assert not _carried_clear(M[None], neighbour, 0.0)
        M[0, 3] -= gap + 0.005  # 5 mm clear
        assert _carried_clear(M[None], neighbour, 0.0)
        assert not _carried_clear(M[None], neighbour, 0.01)


def test_swept_samples_bound_every_point_of_the_chain() -> None:
    """Between two samples of a joint line, no point of the arm or its load moves more than the
    sweep step (checked on dense sub-samples of the links' end points and a load corner)."""
    rng = np.random.default_rng(3)
    corner = np.array([L / 2, L / 2, -L, 1.0])  # a far corner of a module held at foot_b
    for _ in range(20):
        q0, q1 = rng.uniform(-2, 2, 5), rng.uniform(-2, 2, 5)
        qs = swept_samples(q0, q1, PAYLOAD_REACH_M, SWEEP_STEP_M)
        fine = np.linspace(q0, q1, 20 * (len(qs) - 1) + 1)
        pts = np.concatenate([joint_positions(fine), (fk_batch(fine) @ corner)[:, None, :3]], axis=1)
        moved = np.linalg.norm(np.diff(pts, axis=0), axis=-1)  # (steps, points)
        per_sample = moved.reshape(len(qs) - 1, 20, -1).sum(axis=1)
        assert per_sample.max() <= SWEEP_STEP_M + 1e-9


def test_chain_clearance_is_the_segment_minimum() -> None:
    """chain_clearance equals the brute-force distance of dense points on its segments."""
    rng = np.random.default_rng(5)
    cubes = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, -1]], dtype=float) * L
    P = np.eye(4)
    P[:3, 3] = [0, 0, L / 2]
    q = rng.uniform(-2.5, 2.5, (40, 5))
    exact = chain_clearance(P, q, cubes)
    a, b = chain_segments(q)
    t = np.linspace(0, 1, 801)[:, None, None, None]
    pts = (a + t * (b - a)) + P[:3, 3]
    brute = np.min([point_box_distance(pts - c, L / 2).min(axis=(0, 2)) for c in cubes], axis=0)
    assert (exact <= brute + 1e-12).all()
    assert np.abs(exact - brute).max() < 3e-3


def test_plan_handling_paths_are_clear_in_the_exact_model() -> None:
    """Every sample of a chosen handling swing keeps the carried module off the structure, and
    the whole path is dense enough (no point moves more than a sweep step between samples)."""
    from maniskill_recon.assets import default_task
    from maniskill_recon.motion.handling import _inv, dense_line, max_point_step, pose_matrix

    cfg = default_task().initial
    move = next(m for m in cfg.legal_moves() if _safe(cfg, m))
    s = plan_handling(cfg, move)
    i = s.module_index
    M_s = pose_matrix(cfg.cells[i], cfg.orientations[i])
    obstacles = np.array([c for n, c in enumerate(cfg.cells) if n != i], dtype=float) * L
    swing = swept_samples(s.path.q_key[1], s.path.q_key[2], PAYLOAD_REACH_M, SWEEP_STEP_M)
    in_foot = _inv(s.grasp_frames[s.roll]) @ M_s
    W = s.base_pose @ fk_batch(swing) @ in_foot
    # flush with its neighbours at the swing's ends (touching), never into one
    assert _carried_clear(W, obstacles, -DOCK_PENETRATION_M)
    assert max_point_step(swing) <= SWEEP_STEP_M + 1e-9
    dock = dense_line(s.path.poses[2], s.path.poses[3], s.path.q_key[2])
    assert max_point_step(dock) <= SWEEP_STEP_M
    np.testing.assert_allclose((s.base_pose @ fk_batch(dock[-1:]) @ in_foot)[0], s.goal_pose, atol=1e-9)


def _safe(cfg, move) -> bool:
    try:
        plan_handling(cfg, move)
        return True
    except ValueError:
        return False


def test_planning_never_imports_the_simulator() -> None:
    """The planners, the feasibility oracle and the walking planner load neither SAPIEN, ManiSkill
    nor :mod:`maniskill_recon.sim` (a fresh process, checked in ``sys.modules``)."""
    code = (
        "import sys, maniskill_recon, maniskill_recon.planners, maniskill_recon.motion.feasibility, "
        "maniskill_recon.motion.walking, maniskill_recon.motion.handling, maniskill_recon.motion.oracle, "
        "maniskill_recon.planners.arm_search, maniskill_recon.planners.arm_plan, maniskill_recon.envs, "
        "maniskill_recon.envs.arm_mask\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sapien', 'mani_skill') "
        "or m.startswith('maniskill_recon.sim'))\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""

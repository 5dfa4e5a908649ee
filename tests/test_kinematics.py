"""Tests of the walker5 URDF and its closed-form kinematics (maniskill_recon.kinematics)."""

from __future__ import annotations

import importlib.util
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from maniskill_recon.kinematics import (
    JOINT_LIMITS_RAD,
    LINK_LENGTHS_M,
    MODULE_EDGE_M,
    fk,
    fk_batch,
    ik,
    ik_batch,
)
from maniskill_recon.kinematics.closed_form import SINGULAR_TOL_M
from maniskill_recon.kinematics.constants import JOINT_NAMES, LINK_NAMES, LINK_RADIUS_M
from maniskill_recon.kinematics.sapien_model import FOOT_A_INDEX, FOOT_B_INDEX, WALKER5_URDF, load_walker5

L = MODULE_EDGE_M
A1, A2, A3, A4 = LINK_LENGTHS_M
URDF_PATH = WALKER5_URDF
ROBOT_DIR = URDF_PATH.parent
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

joints = st.tuples(*(st.floats(lo, hi, allow_nan=False) for lo, hi in JOINT_LIMITS_RAD)).map(np.array)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def pose(R: np.ndarray, p: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Element-wise difference modulo 2*pi, in [-pi, pi)."""
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


def contains(sols: np.ndarray, q: np.ndarray, atol: float = 1e-6) -> bool:
    return bool(np.any(np.all(np.abs(angle_diff(sols, q)) <= atol, axis=1)))


def horizontal_extent(T: np.ndarray) -> float:
    """How far j4 and foot_b's axis are from the j1 axis (0 means j1 is free)."""
    w = T[:3, 3] + A4 * T[:3, 2]
    return math.hypot(w[0], w[1], A4 * T[0, 2], A4 * T[1, 2])


# --------------------------------------------------------------------------- SAPIEN / URDF


@pytest.fixture(scope="module")
def articulation() -> tuple[Any, Any, Any]:
    pytest.importorskip("sapien")
    scene, art = load_walker5()  # sapien.Scene -> create_urdf_loader(fix_root_link=True) -> load
    return scene, art, art.create_pinocchio_model()


def test_urdf_structure_and_limits(articulation) -> None:
    _, art, _ = articulation
    assert [link.name for link in art.get_links()] == list(LINK_NAMES)
    assert [j.name for j in art.get_active_joints()] == list(JOINT_NAMES)
    np.testing.assert_allclose(art.get_qlimits(), np.array(JOINT_LIMITS_RAD), atol=1e-6)
    assert all(link.mass > 0 for link in art.get_links())


def test_committed_urdf_is_generator_output() -> None:
    spec = importlib.util.spec_from_file_location("make_walker5", ROBOT_DIR / "make_walker5.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.build_urdf(gen.load_constants()) == URDF_PATH.read_text(), "re-run make_walker5.py"


@SETTINGS
@given(q=joints)
def test_fk_matches_sapien_pinocchio(articulation, q: np.ndarray) -> None:
    _, _, model = articulation
    model.compute_forward_kinematics(q)
    Ta = model.get_link_pose(FOOT_A_INDEX).to_transformation_matrix()
    Tb = model.get_link_pose(FOOT_B_INDEX).to_transformation_matrix()
    # SAPIEN poses are float32, hence 1e-6 rather than 1e-12.
    np.testing.assert_allclose(np.linalg.inv(Ta) @ Tb, fk(q), atol=1e-6)


def test_fk_matches_physx_link_poses(articulation) -> None:
    _, art, _ = articulation
    links = art.get_links()
    for q in np.random.default_rng(0).uniform(-2.8, 2.8, size=(20, 5)):
        art.set_qpos(q)
        Ta = links[FOOT_A_INDEX].entity_pose.to_transformation_matrix()
        Tb = links[FOOT_B_INDEX].entity_pose.to_transformation_matrix()
        np.testing.assert_allclose(np.linalg.inv(Ta) @ Tb, fk(q), atol=1e-6)


# --------------------------------------------------------------------------- forward kinematics


def test_fk_zero_is_straight_arm() -> None:
    np.testing.assert_allclose(fk(np.zeros(5)), pose(rot_x(math.pi), (0, 0, 5 * L)), atol=1e-15)


@SETTINGS
@given(q=joints)
def test_fk_symmetry_exact_reversal(q: np.ndarray) -> None:
    # Both roll axes point along the chain a -> b, so swapping the feet just reverses q.
    np.testing.assert_allclose(np.linalg.inv(fk(q)), fk(q[::-1]), atol=1e-12)


# --------------------------------------------------------------------------- inverse kinematics


@SETTINGS
@given(q=joints)
def test_ik_roundtrip_all_branches(q: np.ndarray) -> None:
    T = fk(q)
    sols = ik(T, q_ref=q)
    assert 1 <= len(sols) <= 4
    lo, hi = np.array(JOINT_LIMITS_RAD).T
    assert np.all(sols >= lo) and np.all(sols <= hi)
    for s in sols:
        np.testing.assert_allclose(fk(s), T, atol=1e-9)
    # Joint-space recovery is ill-conditioned only within ~1e-8 m of the j1 singularity; exactly
    # on it, j1 comes from q_ref.
    ext = horizontal_extent(T)
    assume(ext > 1e-8 or ext <= SINGULAR_TOL_M)
    assert contains(sols, q), (q, sols)


def test_ik_generic_pose_has_four_sorted_branches() -> None:
    q = np.array([0.3, 0.4, -1.1, 0.5, 0.9])
    sols = ik(fk(q))
    assert sols.shape == (4, 5)
    assert [tuple(s) for s in sols] == sorted(tuple(s) for s in sols)
    # Two j1 branches pi apart, each with elbow +-q3.
    np.testing.assert_allclose(np.abs(angle_diff(sols[0, 0], sols[2, 0])), math.pi, atol=1e-12)
    for q1 in (sols[0, 0], sols[2, 0]):
        np.testing.assert_allclose(sorted(sols[sols[:, 0] == q1, 2]), [-1.1, 1.1], atol=1e-12)
    assert contains(sols, q)


def test_ik_singular_j1_free() -> None:
    # Straight arm tilted by nothing: j4 and foot_b's axis both on the j1 axis.
    T = fk(np.array([0.7, 0.0, 0.0, 0.0, 0.2]))
    sols = ik(T)
    assert len(sols) >= 1 and np.allclose(np.abs(angle_diff(sols[:, 0], 0.0)) % math.pi, 0.0)
    sols_ref = ik(T, q_ref=[0.7, 0, 0, 0, 0])
    assert contains(sols_ref, np.array([0.7, 0.0, 0.0, 0.0, 0.2]))
    for s in np.vstack([sols, sols_ref]):
        np.testing.assert_allclose(fk(s), T, atol=1e-12)
    # Folded so that j4 comes back onto the axis, last link vertical: still singular.
    q = np.array([-1.2, 0.8, -1.6, 0.8, 0.4])
    assert contains(ik(fk(q), q_ref=q), q)


@pytest.mark.parametrize(
    "T",
    [
        pose(np.eye(3), (0.0, 0.0, 6 * L)),  # beyond the 5 L arm length
        pose(rot_x(math.pi), (4 * L, 0.0, 0.0)),  # j4 3.2 L from j2 > a2 + a3
        pose(rot_x(math.pi), (0.0, 0.0, 2.0 * L)),  # j4 on j2: elbow would need 180 deg > limit
        pose(rot_x(-0.2), (L, 0.0, 0.0)),  # foot_b axis tilted out of the arm plane
        pose(rot_z(0.3) @ rot_y(0.5), (0.0, L, 2 * L)),  # axis in the x-z plane, j4 in the y-z plane
    ],
)
def test_ik_unreachable_is_empty(T: np.ndarray) -> None:
    assert ik(T).shape == (0, 5)
    sols, valid = ik_batch(T[None])
    assert not valid.any() and np.isnan(sols).all()


@SETTINGS
@given(q=joints, tilt=st.floats(0.01, 1.0))
def test_ik_axis_out_of_plane_is_empty(q: np.ndarray, tilt: float) -> None:
    T = fk(q)
    v = np.array([-math.sin(q[0]), math.cos(q[0]), 0.0])  # arm-plane normal
    axis = np.cross(T[:3, 2], v)
    assume(np.linalg.norm(axis) > 1e-3)
    axis /= np.linalg.norm(axis)
    # Rodrigues: turn foot_b about its own origin so that its z leaves the arm plane.
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T2 = T.copy()
    T2[:3, :3] = (np.eye(3) + math.sin(tilt) * K + (1 - math.cos(tilt)) * K @ K) @ T[:3, :3]
    w = T2[:3, 3] + A4 * T2[:3, 2]
    cross = w[0] * T2[1, 2] - w[1] * T2[0, 2]  # reachable iff w_xy and z_b,xy are parallel
    assume(abs(cross) > 1e-6)
    assert ik(T2).shape == (0, 5)


# --------------------------------------------------------------------------- batched versions


def _mixed_batch(n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(42)
    lo, hi = np.array(JOINT_LIMITS_RAD).T
    q = rng.uniform(lo, hi, size=(n, 5))
    q[::7, 1:4] = 0.0  # singular: straight arm on the j1 axis
    q[::11, 2] = 0.0  # straight elbow: a single elbow branch
    T = fk_batch(q)
    T[::5, :3, 3] *= 3.0  # mostly out of reach
    T[::13, :3, :3] = T[::13, :3, :3] @ rot_x(0.3)  # foot_b axis mostly out of plane
    return q, T


def test_fk_batch_matches_single() -> None:
    q, _ = _mixed_batch()
    np.testing.assert_array_equal(fk_batch(q), np.stack([fk(x) for x in q]))


def test_ik_batch_matches_single() -> None:
    q, T = _mixed_batch()
    sols, valid = ik_batch(T, q_ref=q)
    assert sols.shape == (len(q), 4, 5) and valid.shape == (len(q), 4)
    assert 0 < valid.sum() < valid.size
    for b in range(len(q)):
        single = ik(T[b], q_ref=q[b])
        assert valid[b].sum() == len(single)
        assert np.all(valid[b, : len(single)])
        np.testing.assert_allclose(angle_diff(sols[b, : len(single)], single), 0.0, atol=1e-12)
        assert np.isnan(sols[b, len(single) :]).all()


# --------------------------------------------------------------------------- walking poses


def _joint_points(q: np.ndarray) -> np.ndarray:
    """j2, j3, j4 positions in foot_a's frame (planar chain rotated by j1)."""
    u = np.array([math.cos(q[0]), math.sin(q[0]), 0.0])
    z = np.array([0.0, 0.0, 1.0])
    phi2, phi3 = q[1], q[1] + q[2]
    j2 = A1 * z
    j3 = j2 + A2 * (math.sin(phi2) * u + math.cos(phi2) * z)
    j4 = j3 + A3 * (math.sin(phi3) * u + math.cos(phi3) * z)
    return np.stack([j2, j3, j4])


def _clear_of_modules(q: np.ndarray, module_centres: list[tuple[float, float, float]]) -> bool:
    """Links 2 and 3 (the ones that swing over the structure) keep a link radius from every cube."""
    pts = _joint_points(q)
    samples = np.concatenate([np.linspace(pts[i], pts[i + 1], 50) for i in range(2)])
    for c in module_centres:
        d = np.linalg.norm(np.maximum(np.abs(samples - np.array(c)) - L / 2, 0.0), axis=1)
        if d.min() < LINK_RADIUS_M:
            return False
    return True


# foot_a docks on the top face of the module at the origin (its frame: (0, 0, L/2) world, z up), so
# module centres in foot_a's frame are world centres shifted by -L/2 in z. foot_b's z must equal
# the outward normal of its target face (it points from the plate into the arm).
M0, M1 = (0.0, 0.0, -L / 2), (L, 0.0, -L / 2)
WALKING_CASES = {
    # top face of the neighbour one L away: normal +z, position (L, 0, 0)
    "top_to_top_neighbour": (np.eye(3), (L, 0.0, 0.0), [M0, M1]),
    # over the convex edge of foot_a's own module onto its +x side face
    "top_to_own_side_face": (rot_y(math.pi / 2), (L / 2, 0.0, -L / 2), [M0]),
    # over the far convex edge of the neighbour onto its +x side face
    "top_to_neighbour_side_face": (rot_y(math.pi / 2), (1.5 * L, 0.0, -L / 2), [M0, M1]),
}


@pytest.mark.parametrize("case", sorted(WALKING_CASES))
@pytest.mark.parametrize("heading", [0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi])
@pytest.mark.parametrize("plate_yaw", [0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi])
def test_walking_poses_reachable(case: str, heading: float, plate_yaw: float) -> None:
    R, p, modules = WALKING_CASES[case]
    # Rotate the whole scene about foot_a's z (walk in any of 4 directions); the target plate
    # can dock in any of its 4 square orientations (yaw about its own z).
    H = rot_z(heading)
    T = pose(H @ R @ rot_z(plate_yaw), tuple(H @ np.array(p)))
    sols = ik(T)
    assert len(sols) >= 1
    for s in sols:
        np.testing.assert_allclose(fk(s), T, atol=1e-9)
    centres = [tuple(H @ np.array(c)) for c in modules]
    assert any(_clear_of_modules(s, centres) for s in sols), f"no collision-free branch for {case}"

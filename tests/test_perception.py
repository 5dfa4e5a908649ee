"""Depth perception for docking on synthetic depth (ray cast from the bundled module meshes)."""

from __future__ import annotations

import builtins
import math

import numpy as np
import pytest

from maniskill_recon.model.errors import ReconError
from maniskill_recon.perception import (
    DepthNoise,
    Intrinsics,
    depth_to_points,
    offset_sizes,
    pose_error,
    rigid_offset,
)
from maniskill_recon.perception._open3d import require_open3d

pytest.importorskip("open3d")
trimesh = pytest.importorskip("trimesh")

from maniskill_recon.assets import ASSETS_DIR  # noqa: E402
from maniskill_recon.perception import estimate_face_pose, structure_face_model  # noqa: E402
from maniskill_recon.perception.synthetic import raycast_depth  # noqa: E402

MESH = ASSETS_DIR / "modules" / "module_power.glb"
#: The face: the -z face of a module at the origin (z outward), a coplanar neighbour at +x.
FACE = np.diag([1.0, -1.0, -1.0, 1.0])
FACE[2, 3] = -0.25
NEIGHBOUR = np.eye(4)
NEIGHBOUR[0, 3] = 0.5
#: The docking tolerance of a foot on a face (the simulation's SUCCESS_POS_TOL / ANGLE_TOL).
TOL_POS, TOL_ANGLE = 2e-3, math.radians(0.5)


def _camera(position: tuple[float, float, float], height_m: float) -> np.ndarray:
    """The camera (OpenCV frame, looking along the face's -z) on a foot ``height_m`` out."""
    foot = FACE.copy()
    foot[:3, 3] += height_m * FACE[:3, 2]
    M = np.eye(4)
    M[:3, :3] = np.diag([1.0, -1.0, -1.0])
    M[:3, 3] = position
    return foot @ M


@pytest.fixture(scope="module")
def scene() -> tuple:
    mesh = trimesh.load(MESH, force="mesh")
    to_face = np.linalg.inv(FACE)
    model = structure_face_model([(MESH, to_face), (MESH, to_face @ NEIGHBOUR)])
    return [(mesh, np.eye(4)), (mesh, NEIGHBOUR)], model


def test_intrinsics_and_back_projection_round_trip() -> None:
    K = Intrinsics.from_fov(8, 6, 1.0)
    assert K.fx == K.fy == pytest.approx(3.0 / math.tan(0.5))
    depth = np.full((6, 8), 0.5)
    depth[0, 0] = 0.0  # no return
    depth[1, 1] = np.nan
    pts = depth_to_points(depth, K)
    assert len(pts) == 46 and np.allclose(pts[:, 2], 0.5)
    # the pixel centres lie symmetric about the optical axis (principal point at W/2, H/2)
    xs = np.unique(np.round(pts[:, 0], 12))
    assert len(xs) == 8 and np.allclose(xs, -xs[::-1])
    with pytest.raises(ValueError, match="depth image is"):
        depth_to_points(np.ones((5, 8)), K)
    with pytest.raises(ValueError, match="fov_y"):
        Intrinsics.from_fov(8, 6, 4.0)


def test_rigid_offset_has_exact_sizes_and_noise_its_statistics() -> None:
    rng = np.random.default_rng(3)
    for pos, ang in ((0.01, math.radians(2.0)), (0.0, 0.0), (0.003, 0.1)):
        T = rigid_offset(pos, ang, rng)
        assert offset_sizes(T) == pytest.approx((pos, ang), abs=1e-9)
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    depth = np.full((200, 200), 1.0)
    noisy = DepthNoise(1e-3, 0.2).apply(depth, np.random.default_rng(0))
    lost = noisy == 0.0
    assert 0.18 < lost.mean() < 0.22
    assert np.std(noisy[~lost] - 1.0) == pytest.approx(1e-3, rel=0.05)
    with pytest.raises(ValueError, match="dropout"):
        DepthNoise(0.0, 1.0)
    with pytest.raises(ValueError, match=">= 0"):
        rigid_offset(-1.0, 0.0, rng)


def test_pose_error_takes_the_nearest_roll() -> None:
    T = FACE.copy()
    quarter = np.eye(4)
    quarter[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    assert pose_error(T @ quarter, T) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert pose_error(T @ quarter, T, rolls=1)[1] == pytest.approx(math.pi / 2)
    moved = T @ rigid_offset(0.004, math.radians(1.0), np.random.default_rng(1))
    assert pose_error(moved, T) == pytest.approx((0.004, math.radians(1.0)), abs=1e-9)


def test_estimate_recovers_a_centimetre_and_two_degree_offset(scene: tuple) -> None:
    """The prior off by 1 cm / 2 deg, 1 mm depth noise, 5 % dropout: the estimate comes back
    within the docking tolerance; the prior itself is far outside it (the positive control)."""
    meshes, model = scene
    K = Intrinsics.from_fov(128, 128, 1.6)
    cam = _camera((0.15, 0.15, 0.1), 0.05)
    rng = np.random.default_rng(7)
    depth = DepthNoise(1e-3, 0.05).apply(raycast_depth(meshes, K, cam), rng)
    truth = np.linalg.inv(cam) @ FACE
    guess = truth @ rigid_offset(0.01, math.radians(2.0), rng)
    assert pose_error(guess, truth)[0] > 5 * TOL_POS
    est = estimate_face_pose(depth_to_points(depth, K), model, guess)
    pos, ang = pose_error(est.T_cam_face, truth)
    assert est.ok, est.reason
    assert pos < TOL_POS and ang < TOL_ANGLE
    assert est.inliers > 1000 and est.fitness > 0.9
    assert est.std_pos_m < 1e-3


def test_estimate_is_flagged_when_the_face_is_out_of_view_or_flat(scene: tuple) -> None:
    meshes, model = scene
    K = Intrinsics.from_fov(64, 64, 1.6)
    # looking away from the face (along +z): nothing of it in view
    away = _camera((0.15, 0.15, 0.1), 0.05) @ np.diag([1.0, -1.0, -1.0, 1.0])
    pts = depth_to_points(raycast_depth(meshes, K, away), K)
    est = estimate_face_pose(pts, model, np.linalg.inv(away) @ FACE)
    assert not est.ok and "points on the face" in est.reason
    # 3 cm over the face's centre: only the flat body inside the ring, no edge in view
    centre = _camera((0.0, 0.0, 0.0), 0.03)
    pts = depth_to_points(raycast_depth(meshes, K, centre), K)
    assert len(pts) > 1000
    est = estimate_face_pose(pts, model, np.linalg.inv(centre) @ FACE)
    assert not est.ok and "not determined" in est.reason


def test_missing_open3d_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch) -> None:
    real_import = builtins.__import__

    def no_open3d(name: str, *args: object, **kwargs: object) -> object:
        if name == "open3d":
            raise ImportError("No module named 'open3d'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_open3d)
    with pytest.raises(ReconError, match="needs open3d") as err:
        require_open3d()
    assert "\n" not in str(err.value)

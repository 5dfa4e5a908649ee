"""The pose of a known face from a point cloud, from a good initial guess.

The guess is where the face should be (the planned dock, seen from the camera): a centimetre and
a few degrees off at most. A docking face is nearly flat: its tilt and its offset along the normal
show in every point, its in-plane position and roll only at a few millimetre-high edges (the
docking ring, the gaps to the neighbours). So the estimate is built in that order:

1. the face's plane (:func:`.search.plane_align`: the cloud's local normals, the model's levels);
2. its in-plane shift and roll (:func:`.search.inplane_search` against the model's height map:
   over the prior's window, then finer around the best);
3. point-to-plane ICP on the face's flat levels (open3d's step, on exact closest points of the
   model's triangles, in stages of shrinking correspondence distance, which reject what is not the
   face) for the tilt and the offset, where every point constrains them; then the fine in-plane
   search again.

Before each step the cloud is cropped to the face's slab and square around the current estimate.
The result says how well it is determined: the inlier fit, and the standard deviations that the
point-to-plane information matrix of all its exact correspondences predicts (a flat patch of the
face leaves its in-plane position and its roll undetermined: flagged, not reported as a pose).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from maniskill_recon.motion.trajectory import rot_exp, rot_log
from maniskill_recon.perception._open3d import require_open3d
from maniskill_recon.perception.face_model import SLAB_M, FaceModel
from maniskill_recon.perception.search import inplane_search, plane_align

#: Correspondence distance (m) of each ICP stage, after the coarse alignment.
STAGES_M = (0.004, 0.002)
#: The prior's uncertainty that the in-plane search covers (shift, roll about the normal).
PRIOR_SHIFT_M = 0.016
PRIOR_ROLL_RAD = np.radians(3.0)
#: How far (m) a point may lie from its level in the plane stage (twice this counts).
PLANE_THRESHOLD_M = 1.5e-3
#: ICP iterations per stage (it stops earlier once a step is below 1e-8).
ITERATIONS_PER_STAGE = 15
#: An estimate is trusted only with at least this many inliers, this inlier fraction, and
#: predicted standard deviations below these (the docking tolerance is 2 mm / 0.5 deg).
MIN_INLIERS = 200
MIN_FITNESS = 0.5
MAX_STD_POS_M = 1.5e-3
MAX_STD_ROT_RAD = np.radians(0.35)
#: The crop around the current estimate (face frame): in front of the face plane, and behind it
#: (as deep as the model's slab: deeper lie the gaps between modules, where the camera sees a
#: neighbour's side wall). Before the plane stage the prior's tilt allows a deeper crop.
CROP_FRONT_M, CROP_BEHIND_M, PRIOR_CROP_BEHIND_M = 0.02, SLAB_M, 0.04


@dataclass(frozen=True)
class FaceEstimate:
    """``T_cam_face``: the face frame in the camera frame (4x4); ``ok``: whether it is trusted
    (else ``reason`` says why); the fit (``inliers``, ``fitness``: inlier fraction of the cropped
    cloud, ``rmse_m``) and the predicted standard deviations of the face centre (``std_pos_m``, its
    worst direction) and of the rotation (``std_rot_rad``)."""

    T_cam_face: np.ndarray
    ok: bool
    reason: str
    points: int
    inliers: int
    fitness: float
    rmse_m: float
    std_pos_m: float
    std_rot_rad: float


def _crop(pts_face: np.ndarray, half_extent: float, behind: float = CROP_BEHIND_M) -> np.ndarray:
    """Which points (face frame) lie on the face's square, within ``behind`` behind its plane and
    :data:`CROP_FRONT_M` in front."""
    z, xy = pts_face[:, 2], np.abs(pts_face[:, :2])
    return (z >= -behind) & (z <= CROP_FRONT_M) & (xy <= half_extent).all(axis=1)


class _Surface:
    """The model's surface for ICP: exact closest points and their triangles' normals (open3d's
    ray-casting scene), and open3d's point-to-plane step on those correspondences."""

    def __init__(self, o3d: Any, model: FaceModel) -> None:
        self.o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(model.vertices.astype(np.float32)),
            o3d.core.Tensor(model.triangles.astype(np.uint32)),
        )
        v = model.vertices[model.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        self.step = o3d.pipelines.registration.TransformationEstimationPointToPlane()

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points and their normals of ``p`` (``(N, 3)``, face frame)."""
        ans = self.scene.compute_closest_points(self.o3d.core.Tensor(p.astype(np.float32)))
        return ans["points"].numpy().astype(float), self.normals[
            ans["primitive_ids"].numpy().astype(np.int64)
        ]

    def fit(
        self, src: np.ndarray, T: np.ndarray, max_dist: float
    ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The correspondences of ``src`` (camera frame) at ``T`` closer than ``max_dist``: their
        points (face frame), normals and rmse (None: fewer than 6)."""
        p = src @ T[:3, :3].T + T[:3, 3]
        q, n = self.closest(p)
        keep = np.linalg.norm(p - q, axis=1) < max_dist
        if keep.sum() < 6:
            return None
        return p[keep], n[keep], float(np.sqrt(np.mean(np.sum((p[keep] - q[keep]) ** 2, axis=1))))

    def icp_out_of_plane(
        self, src: np.ndarray, T: np.ndarray, max_dist: float, iterations: int
    ) -> np.ndarray:
        """Point-to-plane ICP (open3d's step) of ``src`` (camera frame) from ``T`` (camera ->
        face) on the face's flat levels only, moving the estimate only along the normal and in
        tilt: there every point constrains it, while in the plane only the few points at edges
        would, noisily (the height-map search does that). Returns the new ``T``."""
        o3d = self.o3d
        for _ in range(iterations):
            p = src @ T[:3, :3].T + T[:3, 3]
            q, n = self.closest(p)
            keep = (np.linalg.norm(p - q, axis=1) < max_dist) & (np.abs(n[:, 2]) > 0.9)
            if keep.sum() < 6:
                break
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[keep]))
            target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q[keep]))
            target.normals = o3d.utility.Vector3dVector(n[keep])
            pairs = np.repeat(np.arange(int(keep.sum()), dtype=np.int32)[:, None], 2, axis=1)
            dT = np.asarray(
                self.step.compute_transformation(source, target, o3d.utility.Vector2iVector(pairs))
            )
            w = rot_log(dT[:3, :3])
            step = np.eye(4)  # keep the tilt and the offset along the normal; drop the rest
            step[:3, :3] = rot_exp(np.array([w[0], w[1], 0.0]))
            step[2, 3] = dT[2, 3]
            T = step @ T
            if abs(dT[2, 3]) < 1e-8 and np.linalg.norm(w[:2]) < 1e-8:
                break
        return T


def predicted_std(points: np.ndarray, normals: np.ndarray, sigma: float) -> tuple[float, float]:
    """Predicted standard deviations (worst direction) of the face centre's position and of the
    rotation of a point-to-plane fit of ``points`` (face frame) to planes with ``normals``, for a
    residual noise ``sigma``: ``sigma^2 H^-1`` with ``H = sum J^T J``, ``J = [p x n, n]``
    (infinite where ``H`` is singular: a direction the points do not constrain)."""
    if len(points) < 6:
        return np.inf, np.inf
    J = np.hstack([np.cross(points, normals), normals])
    H = J.T @ J
    if np.linalg.cond(H) > 1e12:
        return np.inf, np.inf
    cov = sigma**2 * np.linalg.inv(H)
    rot = float(np.sqrt(max(np.linalg.eigvalsh(cov[:3, :3]).max(), 0.0)))
    pos = float(np.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0)))
    return pos, rot


def estimate_face_pose(
    points_cam: np.ndarray,
    model: FaceModel,
    T_cam_face_guess: np.ndarray,
    stages: tuple[float, ...] = STAGES_M,
    sigma_floor_m: float = 2e-4,
    prior_shift_m: float = PRIOR_SHIFT_M,
    prior_roll_rad: float = PRIOR_ROLL_RAD,
    seed: int = 0,
) -> FaceEstimate:
    """Register ``points_cam`` (``(N, 3)``, camera frame) to ``model`` from the guess
    ``T_cam_face_guess`` (the face frame in the camera frame); see the module docstring.
    ``sigma_floor_m``: the least residual noise assumed for the predicted deviations (a noiseless
    render still has its pixel footprint); ``prior_shift_m`` / ``prior_roll_rad``: how far off
    the guess may be in the face's plane (the search's window); ``seed``: the search's
    subsample."""
    o3d = require_open3d()
    surface = _Surface(o3d, model)
    pts = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    T = np.linalg.inv(np.asarray(T_cam_face_guess, dtype=float))  # camera -> face, what ICP moves

    def cropped(T: np.ndarray, behind: float = CROP_BEHIND_M) -> np.ndarray:
        return pts[_crop(pts @ T[:3, :3].T + T[:3, 3], model.half_extent, behind)]

    def _search(src: np.ndarray, T: np.ndarray, *window: float) -> np.ndarray:
        D, _ = inplane_search(src @ T[:3, :3].T + T[:3, 3], model, *window, seed=seed)
        return D @ T

    src = cropped(T, PRIOR_CROP_BEHIND_M)
    if len(src) >= MIN_INLIERS:
        T = np.linalg.inv(plane_align(src, np.linalg.inv(T), model, PLANE_THRESHOLD_M, seed))
        src = cropped(T)
        # coarse over the prior's window, then fine around the best (one coarse step either side)
        T = _search(src, T, prior_shift_m, prior_roll_rad, 2e-3, np.radians(0.5))
        T = _search(cropped(T), T, 2e-3, np.radians(0.5), 2.5e-4, np.radians(0.05))
        for dist in stages:
            T = surface.icp_out_of_plane(cropped(T), T, dist, ITERATIONS_PER_STAGE)
        T = _search(cropped(T), T, 2e-3, np.radians(0.5), 2.5e-4, np.radians(0.05))
    src = cropped(T)
    fit = surface.fit(src, T, stages[-1]) if len(src) >= MIN_INLIERS else None
    T_cam_face = np.linalg.inv(T)
    if fit is None or len(src) < MIN_INLIERS:
        return FaceEstimate(
            T_cam_face, False, f"{len(src)} points on the face (< {MIN_INLIERS})", len(src), 0, 0.0, np.inf,
            np.inf, np.inf,
        )  # fmt: skip
    p, n, rmse = fit
    inliers, fitness = len(p), len(p) / len(src)
    std_pos, std_rot = predicted_std(p, n, max(rmse, sigma_floor_m)) if inliers >= 6 else (np.inf, np.inf)
    reason = "ok"
    if inliers < MIN_INLIERS:
        reason = f"{inliers} inliers (< {MIN_INLIERS})"
    elif fitness < MIN_FITNESS:
        reason = f"inlier fraction {fitness:.2f} (< {MIN_FITNESS})"
    elif std_pos > MAX_STD_POS_M or std_rot > MAX_STD_ROT_RAD:
        reason = (
            f"pose not determined by the view (predicted std {std_pos * 1e3:.2g} mm, "
            f"{np.degrees(std_rot):.2g} deg)"
        )
    return FaceEstimate(
        T_cam_face, reason == "ok", reason, len(src), inliers, fitness, rmse, std_pos, std_rot
    )

"""The coarse alignment before ICP: the face's plane, then its position and roll in that plane.

A docking face is nearly flat: its in-plane position and roll show only at a few millimetre-high
edges (the docking ring, the body's rim), where ICP from a centimetre off slides into a wrong
minimum as easily as the right one. So the guess is first corrected where the cloud does determine
it, then searched where it does not:

1. *Plane*: the cloud's local normals give the face's normal, the model's levels (the body's
   face, the ring's top) its offset; the guess is tilted and moved onto it.
2. *In-plane search*: over a grid of shifts and rolls within the prior's uncertainty, the cloud's
   heights above that plane are compared with the face model's height map (ray cast from its
   triangles); the score is the mean truncated deviation, a point where the model has no surface
   counting as a miss.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from maniskill_recon.motion.trajectory import rot_exp
from maniskill_recon.perception._open3d import require_open3d
from maniskill_recon.perception.face_model import SLAB_M, FaceModel

#: Height map cell (m) and the truncation of a point's deviation in the score (m).
CELL_M = 5e-4
TRUNCATE_M = 2.5e-3
#: Points the search scores (a seeded subsample: the score is an average).
SEARCH_POINTS = 4000


@lru_cache(maxsize=16)
def height_map(model: FaceModel, cell: float = CELL_M) -> tuple[np.ndarray, float]:
    """``(grid, origin)``: the height of the model's surface seen from in front of the face at
    each ``cell`` centre (ray cast on its triangles: exact at the edges), NaN off the face and
    below its slab; indexed ``grid[ix, iy]`` from ``origin`` on both axes. Memoised per model."""
    o3d = require_open3d()
    half_extent = model.half_extent
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(model.vertices.astype(np.float32)), o3d.core.Tensor(model.triangles.astype(np.uint32))
    )
    origin = -half_extent - cell
    n = int(math.ceil(2 * (half_extent + cell) / cell)) + 1
    c = origin + (np.arange(n) + 0.5) * cell
    x, y = np.meshgrid(c, c, indexing="ij")
    top = 0.05
    rays = np.stack([x, y, np.full_like(x, top), 0 * x, 0 * x, -np.ones_like(x)], axis=-1).reshape(-1, 6)
    t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().astype(float)
    z = (top - t).reshape(n, n)
    z[~np.isfinite(z) | (z < -SLAB_M) | (np.abs(x) > half_extent) | (np.abs(y) > half_extent)] = np.nan
    return z, origin


def _align_z(T: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """``T`` (face frame in the cloud's frame) turned by the least rotation that takes its z onto
    ``normal`` and moved along it so that its plane passes through ``point``."""
    z = T[:3, 2]
    n = normal if normal @ z > 0 else -normal
    axis = np.cross(z, n)
    s = float(np.linalg.norm(axis))
    R = rot_exp(axis / s * math.asin(min(1.0, s))) if s > 1e-12 else np.eye(3)
    out = np.eye(4)
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + ((point - T[:3, 3]) @ n) * n
    return out


def model_levels(model: FaceModel, min_share: float = 0.05) -> np.ndarray:
    """The heights (face frame z, m) of the model's flat levels: the upward surfaces that hold at
    least ``min_share`` of its upward points (the ring's top, the body's face), highest first."""
    z = model.points[model.normals[:, 2] > 0.7, 2]
    vals, counts = np.unique(np.round(z / 1e-4) * 1e-4, return_counts=True)
    keep = counts >= min_share * counts.sum()
    return np.sort(vals[keep])[::-1] if keep.any() else np.zeros(1)


#: Radius (m) of the neighbourhoods whose local normals give the face's normal; local normals
#: farther than ``NORMAL_CONE_RAD`` from the guess's (an edge, a wall) are left out.
NORMAL_RADIUS_M = 0.01
NORMAL_CONE_RAD = math.radians(10.0)
#: How far along its normal the plane stage searches the face (m), and its step.
OFFSET_SPAN_M, OFFSET_STEP_M = 0.025, 2.5e-4


def plane_align(
    points: np.ndarray, T_guess: np.ndarray, model: FaceModel, threshold: float, seed: int = 0
) -> np.ndarray:
    """The guess (face frame in the cloud's frame) put on the cloud's face plane; the guess itself
    when too few points. A plane fit of the whole cloud would tilt across the model's levels (the
    ring's top and the body's face are 4 mm apart), so the two are found apart: the normal is the
    mean of the cloud's local normals (open3d, :data:`NORMAL_RADIUS_M` neighbourhoods) near the
    guess's; the offset along it is the one that puts most points on one of the model's levels
    (:func:`model_levels`, a grid search then the mean residual within ``2 threshold``)."""
    if len(points) < 30:
        return T_guess
    o3d = require_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_M, max_nn=30))
    N = np.asarray(cloud.normals)
    z = T_guess[:3, 2]
    N = N * np.sign(N @ z)[:, None]
    near = N @ z > math.cos(NORMAL_CONE_RAD)
    if near.sum() < 30:
        return T_guess
    n = N[near].mean(axis=0)
    T = _align_z(T_guess, n / np.linalg.norm(n), T_guess[:3, 3])
    n = T[:3, 2]
    rng = np.random.default_rng(seed)
    h = ((points - T[:3, 3]) @ n)[rng.permutation(len(points))[:SEARCH_POINTS]]
    levels = model_levels(model)
    offsets = np.arange(-OFFSET_SPAN_M, OFFSET_SPAN_M + 1e-12, OFFSET_STEP_M)
    res = np.abs(h[None, :, None] - offsets[:, None, None] - levels[None, None, :]).min(axis=-1)
    c = float(offsets[int(np.argmin(np.minimum(res, 2 * threshold).mean(axis=1)))])
    r = h[:, None] - c - levels[None, :]
    r = r[np.arange(len(h)), np.abs(r).argmin(axis=1)]
    inside = np.abs(r) < 2 * threshold
    if inside.any():
        c += float(r[inside].mean())
    T[:3, 3] += c * n
    return T


def inplane_search(
    points_face: np.ndarray,
    model: FaceModel,
    shift_m: float,
    roll_rad: float,
    shift_step: float = 2e-3,
    roll_step: float = math.radians(0.5),
    seed: int = 0,
) -> tuple[np.ndarray, float]:
    """The in-plane correction ``(4x4 in the face frame, score m)`` that best fits ``points_face``
    (the cloud in the current face estimate's frame, its plane already found) to the model's
    height map: shifts up to ``shift_m`` and rolls up to ``roll_rad`` on a grid."""
    grid, origin = height_map(model)
    cell = CELL_M
    rng = np.random.default_rng(seed)
    p = points_face[rng.permutation(len(points_face))[:SEARCH_POINTS]]
    shifts = np.arange(-shift_m, shift_m + 1e-12, shift_step)
    rolls = np.arange(-roll_rad, roll_rad + 1e-12, roll_step)
    best = (np.inf, 0.0, 0.0, 0.0)
    n = grid.shape[0]
    for a in rolls:
        c, s = math.cos(a), math.sin(a)
        # the model frame seen from the estimate: p_model = R(a) p + (dx, dy); score every shift
        x = c * p[:, 0] - s * p[:, 1]
        y = s * p[:, 0] + c * p[:, 1]
        ix = np.floor((x[None, :] + shifts[:, None] - origin) / cell).astype(int)
        iy = np.floor((y[None, :] + shifts[:, None] - origin) / cell).astype(int)
        inside_x, inside_y = (ix >= 0) & (ix < n), (iy >= 0) & (iy < n)
        h = grid[np.clip(ix, 0, n - 1)[:, None, :], np.clip(iy, 0, n - 1)[None, :, :]]
        h = np.where(inside_x[:, None, :] & inside_y[None, :, :], h, np.nan)
        # (shift x, shift y, point); a point where the model has no surface (a gap, beyond the
        # modelled square) is a miss
        dev = np.minimum(np.abs(p[:, 2][None, None, :] - h), TRUNCATE_M)
        score = np.where(np.isnan(dev), TRUNCATE_M, dev).mean(-1)
        k = np.unravel_index(int(np.argmin(score)), score.shape)
        if score[k] < best[0]:
            best = (float(score[k]), float(a), float(shifts[k[0]]), float(shifts[k[1]]))
    score, a, dx, dy = best
    D = np.eye(4)
    D[:3, :3] = rot_exp(np.array([0.0, 0.0, a]))
    D[:3, 3] = (dx, dy, 0.0)
    return D, score

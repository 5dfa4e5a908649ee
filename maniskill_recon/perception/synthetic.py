"""Synthetic depth images of a mesh, by ray casting (open3d): the perception tests' ground truth."""

from __future__ import annotations

import numpy as np
import trimesh

from maniskill_recon.perception._open3d import require_open3d
from maniskill_recon.perception.camera import Intrinsics


def raycast_depth(
    meshes: list[tuple[trimesh.Trimesh, np.ndarray]], K: Intrinsics, T_world_cam: np.ndarray
) -> np.ndarray:
    """``(H, W)`` depth (m along the optical axis, 0 where no ray hits) of ``meshes`` (each with
    its 4x4 world pose) seen by a camera with intrinsics ``K`` at ``T_world_cam`` (OpenCV frame)."""
    o3d = require_open3d()
    scene = o3d.t.geometry.RaycastingScene()
    for mesh, pose in meshes:
        m = mesh.copy()
        m.apply_transform(np.asarray(pose, dtype=float))
        scene.add_triangles(
            o3d.core.Tensor(np.asarray(m.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(m.faces, dtype=np.uint32)),
        )
    rays_cam = K.rays().reshape(-1, 3)
    T = np.asarray(T_world_cam, dtype=float)
    dirs = rays_cam @ T[:3, :3].T  # length: 1 / cos of the off-axis angle, so t is the depth
    origins = np.broadcast_to(T[:3, 3], dirs.shape)
    rays = np.hstack([origins, dirs]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
    t[~np.isfinite(t)] = 0.0
    return t.reshape(K.height, K.width)

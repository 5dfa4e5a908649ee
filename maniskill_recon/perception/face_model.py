"""The known geometry of a docking face: points and normals sampled from a module's mesh.

The model lives in the face frame (origin at the face centre, z the outward normal, the foot frame
of a dock): the visual meshes' surfaces of the target module and its neighbours (the known
structure) within a thin slab around the face plane and a square around its centre, facing out or
sideways. On the bundled modules that is the docking ring (a square annulus 4 mm proud of the
body), the body's face, and the gaps to coplanar neighbours: what a camera on the approaching foot
sees, and what constrains the estimate in the face's plane (the ring's edges, the gaps).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

#: Depth behind the face plane that the model keeps (the ring, the body face, the walls' tops):
#: what a camera in front of the face sees of it, without the gaps between modules.
SLAB_M = 0.01
#: How far in front of the face plane the model keeps surfaces (a neighbour's side rising there).
FRONT_M = 0.02
#: Half the side of the square around the face centre that the model covers: the face and a band
#: of its neighbours (the gaps between modules are in-plane features as much as the ring is).
HALF_EXTENT_M = 0.35
#: Mean distance between model points (they give the levels and a look at the model; ICP and the
#: search use its triangles).
SPACING_M = 3e-3


@dataclass(frozen=True, eq=False)
class FaceModel:
    """``points`` and unit outward ``normals`` (``(N, 3)`` each) sampled on the face's surface, and
    that surface itself (``vertices`` ``(V, 3)``, ``triangles`` ``(F, 3)``: ICP's exact target,
    without the sampling's error near edges), face frame. Compared (and memoised) by identity."""

    points: np.ndarray
    normals: np.ndarray
    vertices: np.ndarray
    triangles: np.ndarray
    #: Half the side of the square around the face centre that the model covers.
    half_extent: float = HALF_EXTENT_M

    def __post_init__(self) -> None:
        if self.points.shape != self.normals.shape or self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points {self.points.shape} and normals {self.normals.shape} must be (N, 3)")
        if len(self.points) == 0 or len(self.triangles) == 0:
            raise ValueError("a face model needs points and triangles")


def face_model_from_meshes(
    parts: Sequence[tuple[trimesh.Trimesh, np.ndarray]],
    half_extent_m: float = HALF_EXTENT_M,
    slab_m: float = SLAB_M,
    spacing_m: float = SPACING_M,
    seed: int = 0,
) -> FaceModel:
    """The model of the surfaces of ``parts`` (each a mesh and its 4x4 pose in the face frame:
    the target module and its neighbours) within ``slab_m`` behind the face plane,
    :data:`FRONT_M` in front of it and ``half_extent_m`` of its centre, facing the camera side;
    sampled about ``spacing_m`` apart, deterministic for ``seed``."""
    pieces = []
    for mesh, pose in parts:
        m = mesh.copy()
        m.apply_transform(np.asarray(pose, dtype=float))
        v = m.vertices[m.faces]
        near = (
            (v[:, :, 2].max(axis=1) >= -slab_m)
            & (v[:, :, 2].min(axis=1) <= FRONT_M)
            & (v[:, :, :2].min(axis=1) <= half_extent_m).all(axis=1)
            & (v[:, :, :2].max(axis=1) >= -half_extent_m).all(axis=1)
        )
        if near.any():
            pieces.append(m.submesh([np.nonzero(near)[0]], append=True))
    if not pieces:
        raise ValueError("no surface near that face")
    part = trimesh.util.concatenate(pieces)
    count = max(1000, int(part.area / spacing_m**2))
    pts, tri = trimesh.sample.sample_surface(part, count, seed=seed)
    normals = part.face_normals[tri]
    keep = (
        (pts[:, 2] >= -slab_m)
        & (pts[:, 2] <= FRONT_M)
        & (np.abs(pts[:, :2]) <= half_extent_m).all(axis=1)
        & (normals[:, 2] > -0.5)
    )
    return FaceModel(
        np.ascontiguousarray(pts[keep]),
        np.ascontiguousarray(normals[keep]),
        np.asarray(part.vertices, dtype=float),
        np.asarray(part.faces, dtype=np.int64),
        half_extent_m,
    )


@lru_cache(maxsize=64)
def _mesh(path: str) -> trimesh.Trimesh:
    return trimesh.load(path, force="mesh")


def structure_face_model(parts: Sequence[tuple[str | os.PathLike[str], np.ndarray]]) -> FaceModel:
    """:func:`face_model_from_meshes` of module mesh files (``.glb``) at their poses in the face
    frame, memoised per set of files and poses (a structure has a few faces, many docks)."""
    key = tuple((str(path), np.round(np.asarray(T, dtype=float), 9).tobytes()) for path, T in parts)
    return _cached_model(key)


@lru_cache(maxsize=64)
def _cached_model(key: tuple[tuple[str, bytes], ...]) -> FaceModel:
    return face_model_from_meshes([(_mesh(p), np.frombuffer(T, dtype=float).reshape(4, 4)) for p, T in key])

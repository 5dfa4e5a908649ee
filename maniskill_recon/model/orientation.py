"""Lattice directions and the 24 proper rotations of a cube module.

Local faces ``k = 0..5`` have local normals ``0:+x 1:+y 2:-x 3:-y 4:+z 5:-z`` (0/2, 1/3 and 4/5 are
opposite, as in the paper). An orientation is the paper's 6-vector ``faces``: for each local face the
world direction it points to. ``["+x","+y","-x","-y","+z","-z"]`` is the identity.

Directions are indexed in the same order as the local faces, so direction ``d`` is also the local
face whose normal is ``d`` under the identity. Orientations are indexed ``0..23`` in a fixed order
(lexicographic in the world directions of local faces 0 and 1); index 0 is the identity.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from maniskill_recon.model.errors import ReconError

DIRECTIONS: tuple[str, ...] = ("+x", "+y", "-x", "-y", "+z", "-z")
DIRECTION_INDEX: dict[str, int] = {name: i for i, name in enumerate(DIRECTIONS)}
DIRECTION_VECTORS: np.ndarray = np.array(
    [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64
)
DIRECTION_TUPLES: tuple[tuple[int, int, int], ...] = tuple(
    tuple(int(c) for c in v) for v in DIRECTION_VECTORS
)
OPPOSITE: tuple[int, ...] = (2, 3, 0, 1, 5, 4)


def _direction_of(vec: np.ndarray) -> int:
    return DIRECTION_TUPLES.index(tuple(int(c) for c in vec))


def _enumerate() -> tuple[tuple[int, ...], ...]:
    rotations = []
    for f0 in range(6):
        for f1 in range(6):
            if f1 in (f0, OPPOSITE[f0]):
                continue
            f4 = _direction_of(np.cross(DIRECTION_VECTORS[f0], DIRECTION_VECTORS[f1]))
            rotations.append((f0, f1, OPPOSITE[f0], OPPOSITE[f1], f4, OPPOSITE[f4]))
    return tuple(rotations)


#: ``ROTATION_FACES[o][k]``: world direction index of local face ``k`` under orientation ``o``.
ROTATION_FACES: tuple[tuple[int, ...], ...] = _enumerate()
NUM_ORIENTATIONS: int = len(ROTATION_FACES)
IDENTITY: int = 0
ROTATION_FACES_ARRAY: np.ndarray = np.array(ROTATION_FACES, dtype=np.int64)
#: ``LOCAL_FACE[o][d]``: the local face that points to world direction ``d`` under orientation ``o``.
LOCAL_FACE: tuple[tuple[int, ...], ...] = tuple(
    tuple(faces.index(d) for d in range(6)) for faces in ROTATION_FACES
)
#: Rotation matrices (local -> world); columns are the images of +x, +y, +z.
ROTATION_MATRICES: np.ndarray = np.stack(
    [
        np.stack([DIRECTION_VECTORS[f[0]], DIRECTION_VECTORS[f[1]], DIRECTION_VECTORS[f[4]]], axis=1)
        for f in ROTATION_FACES
    ]
)
_FACES_TO_INDEX: dict[tuple[int, ...], int] = {faces: i for i, faces in enumerate(ROTATION_FACES)}
assert NUM_ORIENTATIONS == 24 and ROTATION_FACES[IDENTITY] == (0, 1, 2, 3, 4, 5)


def orientation_from_faces(faces: object) -> int:
    """Return the orientation index of a ``faces`` 6-vector, or raise :class:`ReconError` naming why not."""
    if not isinstance(faces, Sequence) or isinstance(faces, str) or len(faces) != 6:
        raise ReconError("faces must be a list of 6 directions")
    dirs = []
    for name in faces:
        if not isinstance(name, str) or name not in DIRECTION_INDEX:
            raise ReconError(f"unknown direction {name!r} in faces (expected one of {', '.join(DIRECTIONS)})")
        dirs.append(DIRECTION_INDEX[name])
    for a, b in ((0, 2), (1, 3), (4, 5)):
        if dirs[b] != OPPOSITE[dirs[a]]:
            raise ReconError(
                f"faces {a} and {b} must point in opposite directions ({faces[a]} vs {faces[b]})"
            )
    if len({d % 2 if d < 4 else 2 for d in (dirs[0], dirs[1], dirs[4])}) != 3:
        raise ReconError("faces use the same axis twice (not a rotation)")
    index = _FACES_TO_INDEX.get(tuple(dirs))
    if index is None:
        raise ReconError("faces are left-handed (a mirror image, not a proper rotation)")
    return index


def orientation_to_faces(index: int) -> list[str]:
    """The ``faces`` 6-vector of orientation ``index``."""
    return [DIRECTIONS[d] for d in ROTATION_FACES[index]]


#: Direction index of each unit offset between face-adjacent cells.
NEIGHBOUR_DIRECTION: dict[tuple[int, int, int], int] = {v: d for d, v in enumerate(DIRECTION_TUPLES)}

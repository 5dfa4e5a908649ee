import itertools

import numpy as np
import pytest

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.orientation import (
    DIRECTION_VECTORS,
    IDENTITY,
    LOCAL_FACE,
    NUM_ORIENTATIONS,
    ROTATION_FACES,
    ROTATION_MATRICES,
    orientation_from_faces,
    orientation_to_faces,
)


def test_there_are_24_distinct_proper_rotations_and_0_is_identity():
    assert NUM_ORIENTATIONS == 24
    assert len(set(ROTATION_FACES)) == 24
    assert orientation_to_faces(IDENTITY) == ["+x", "+y", "-x", "-y", "+z", "-z"]
    for m in ROTATION_MATRICES:
        assert round(np.linalg.det(m)) == 1
        np.testing.assert_array_equal(m.T @ m, np.eye(3))


def test_faces_are_the_rotated_local_normals():
    local = DIRECTION_VECTORS  # local normal of face k = direction k
    for o, faces in enumerate(ROTATION_FACES):
        for k in range(6):
            np.testing.assert_array_equal(ROTATION_MATRICES[o] @ local[k], DIRECTION_VECTORS[faces[k]])
            assert LOCAL_FACE[o][faces[k]] == k


def test_round_trip_all_orientations():
    for o in range(NUM_ORIENTATIONS):
        assert orientation_from_faces(orientation_to_faces(o)) == o


def test_every_valid_6_vector_is_accepted_and_every_other_refused():
    names = ["+x", "+y", "-x", "-y", "+z", "-z"]
    accepted = 0
    for perm in itertools.permutations(names):
        try:
            orientation_from_faces(list(perm))
            accepted += 1
        except ReconError:
            pass
    assert accepted == 24  # of 720 permutations exactly the proper rotations pass


@pytest.mark.parametrize(
    ("faces", "message"),
    [
        (["+x", "+y", "-x", "-y", "+z"], "6 directions"),
        (["+x", "+y", "-x", "-y", "+z", "up"], "unknown direction 'up'"),
        (["+x", "+y", "+x", "-y", "+z", "-z"], "faces 0 and 2 must point in opposite directions"),
        (["+x", "+x", "-x", "-x", "+z", "-z"], "same axis"),
        (["+x", "+y", "-x", "-y", "-z", "+z"], "left-handed"),
        ("+x+y-x-y+z-z", "6 directions"),
    ],
)
def test_invalid_orientations_name_the_problem(faces, message):
    with pytest.raises(ReconError, match=message):
        orientation_from_faces(faces)

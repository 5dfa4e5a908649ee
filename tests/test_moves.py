import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maniskill_recon.model.files import task_from_dict
from maniskill_recon.model.generators import (
    random_configuration,
    random_legal_move,
    reversed_random_walk,
    scramble,
    target_of,
)
from maniskill_recon.model.lattice import cut_cells, is_connected
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import IDENTITY, orientation_to_faces
from maniskill_recon.model.spacecraft import Configuration

IDENT = orientation_to_faces(IDENTITY)


def line(n: int) -> Configuration:
    """Modules 0..n-1 on the +x axis, identity orientation."""
    return Configuration(
        tuple(range(n)), ("core",) + ("power",) * (n - 1), tuple((x, 0, 0) for x in range(n)), (IDENTITY,) * n
    )


@pytest.mark.parametrize(
    ("move", "reason"),
    [
        (Move(0, 1, 1, tuple(IDENT)), "module 0 is the anchor"),
        (Move(7, 1, 1, tuple(IDENT)), "module 7 does not exist"),
        (Move(2, 9, 1, tuple(IDENT)), "module 9 \\(onto\\) does not exist"),
        (Move(2, 2, 1, tuple(IDENT)), "cannot dock onto itself"),
        (Move(2, 0, 6, tuple(IDENT)), "face 6 is not in 0..5"),
        (Move(2, 0, 1, ("+x", "+y", "-x", "-y", "-z", "+z")), "invalid orientation: .*left-handed"),
        (Move(1, 0, 1, tuple(IDENT)), "removing module 1 splits the structure"),
        (Move(2, 0, 0, tuple(IDENT)), "destination cell \\[1, 0, 0\\] is occupied by module 1"),
    ],
)
def test_illegal_moves_are_refused_with_the_reason(move, reason):
    import re

    config = line(3)
    assert re.search(reason, config.illegal_reason(move))
    with pytest.raises(ValueError):
        config.apply(move)


def test_docking_direction_follows_the_onto_modules_orientation():
    # module 1 rotated 90 deg about z: its local +x face points to world +y
    rot = orientation_to_faces(
        next(
            o for o in range(24) if orientation_to_faces(o)[0] == "+y" and orientation_to_faces(o)[4] == "+z"
        )
    )
    config = Configuration((0, 1, 2), ("core", "a", "b"), ((0, 0, 0), (1, 0, 0), (-1, 0, 0)), (0, 0, 0))
    config = config.apply(Move(1, 0, 0, tuple(rot)))  # in place, re-oriented
    assert config.cells[1] == (1, 0, 0) and orientation_to_faces(config.orientations[1]) == rot
    after = config.apply(Move(2, 1, 0, tuple(IDENT)))  # across module 1's local face 0 = world +y
    assert after.cells[2] == (1, 1, 0)


def test_reorienting_in_place_needs_a_removable_module():
    config = line(3)
    flipped = tuple(orientation_to_faces(5))
    assert config.illegal_reason(Move(2, 1, 0, flipped)) is None  # leaf: in place, new orientation
    assert "splits" in config.illegal_reason(Move(1, 0, 0, flipped))  # the middle one cannot


def test_cut_cells_match_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(200):
        config = random_configuration(int(rng.integers(2, 14)), rng)
        cells = list(config.cells)
        brute = {c for c in cells if not is_connected([d for d in cells if d != c])}
        assert cut_cells(set(cells)) == brute


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12), steps=st.integers(1, 30))
def test_random_legal_moves_keep_the_invariants(seed, n, steps):
    rng = np.random.default_rng(seed)
    config = random_configuration(n, rng)
    types = sorted(config.types)
    for _ in range(steps):
        move = random_legal_move(config, rng)
        assert move is not None and config.illegal_reason(move) is None
        prev = config
        config = config.apply(move)
        assert config.is_valid_structure()  # never splits, never overlaps, anchor fixed
        assert sorted(config.types) == types and config.ids == prev.ids
        assert config.cells[0] == (0, 0, 0) and config.orientations[0] == prev.orientations[0]
        # every move can be undone
        i = prev.index_of(move.module)
        from maniskill_recon.model.generators import move_to

        back = move_to(config, i, prev.cells[i], prev.orientations[i])
        assert config.apply(back) == prev


def test_legal_moves_are_exactly_those_without_a_reason():
    rng = np.random.default_rng(0)
    config = random_configuration(5, rng)
    legal = set(config.legal_moves())
    for i in config.ids:
        for j in config.ids:
            for k in range(-1, 7):
                for o in (0, 7):
                    m = Move.make(i, j, k, o) if 0 <= k < 6 else Move(i, j, k, tuple(IDENT))
                    assert (config.illegal_reason(m) is None) == (m in legal)


def test_scramble_and_expert_walk():
    rng = np.random.default_rng(5)
    goal = random_configuration(10, rng)
    target = target_of(goal)
    task = scramble(target, goal.types, 6, rng)
    assert task.lower_bound() <= 6
    traj = reversed_random_walk(target, goal.types, 7, rng)
    assert len(traj.moves) == 7 and len(traj.configs) == 8
    config = traj.configs[0]
    assert config == traj.task.initial
    for t, move in enumerate(traj.moves):
        config = config.apply(move)
        assert config == traj.configs[t + 1]
    assert target.is_reached(config)


def test_example_file_lower_bound(example_task_dict):
    assert task_from_dict(example_task_dict).lower_bound() == 3

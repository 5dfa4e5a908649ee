"""The memoised geometry (surface-map steps per relative pose, lattice lines) against direct
computation: the same edges, steps and lines, cold and warm."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from maniskill_recon.kinematics import MODULE_EDGE_M, ik_batch
from maniskill_recon.kinematics.constants import ARM_LENGTH_M
from maniskill_recon.model import Configuration
from maniskill_recon.model.generators import random_task
from maniskill_recon.motion import surface_map, trajectory
from maniskill_recon.motion.arm_geometry import chain_collides, chain_hit_cells
from maniskill_recon.motion.surface_map import CANONICAL_BASE, SurfaceMap, face_frame, face_frames
from maniskill_recon.motion.trajectory import _lattice_line, cartesian_line, translated

L = MODULE_EDGE_M


def _direct_edges(config) -> dict[tuple[int, int], tuple[int, np.ndarray]]:
    """Every step of the map computed in the world frame: for each pair of free faces, the
    first (roll, branch) slot whose IK holds and whose chain clears every cube."""
    smap = SurfaceMap.build(config)  # its nodes (free faces) only
    nodes = sorted(smap.graph.nodes)
    cubes = np.array(config.cells, dtype=float) * L
    out = {}
    for a, b in itertools.combinations(nodes, 2):
        Pa = smap.foothold(a)
        if np.linalg.norm(Pa[:3, 3] - smap.foothold(b)[:3, 3]) > ARM_LENGTH_M + 1e-9:
            continue
        T = np.stack([np.linalg.inv(Pa) @ smap.foothold(b, r) for r in range(4)])
        sols, valid = ik_batch(T)
        for slot in range(16):
            r, k = divmod(slot, 4)
            if valid[r, k] and not chain_collides(Pa, sols[r, k], cubes):
                out[(a, b)] = (r, sols[r, k])
                break
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_memoised_map_equals_the_direct_computation_cold_and_warm(seed: int) -> None:
    config = random_task(12, np.random.default_rng(seed)).initial
    direct = _direct_edges(config)
    surface_map._STEPS.clear()
    for _ in ("cold", "warm"):
        g = SurfaceMap.build(config).graph
        got = {(min(u, v), max(u, v)): (d["roll"], d["q"]) for u, v, d in g.edges(data=True)}
        assert got.keys() == direct.keys()
        for key, (roll, q) in got.items():
            assert roll == direct[key][0]
            np.testing.assert_allclose(q, direct[key][1], atol=1e-9)
    assert len(surface_map._STEPS) > 0


def test_chain_hit_cells_are_the_cubes_chain_collides_reports() -> None:
    """Per posture, a cell is hit exactly when chain_collides says the chain collides with that
    cube alone; both outcomes occur."""
    rng = np.random.default_rng(4)
    qs = rng.uniform(-np.pi, np.pi, (40, 5))
    hits = chain_hit_cells(CANONICAL_BASE, qs)
    cells = list(itertools.product(range(-3, 4), range(-3, 4), range(-2, 4)))
    seen = 0
    for q, hit in zip(qs, hits, strict=True):
        for cell in cells:
            alone = chain_collides(CANONICAL_BASE, q, np.array([cell], dtype=float) * L)
            assert bool(alone) == (cell in hit), (q, cell)
            seen += bool(alone)
    assert 0 < seen < len(qs) * len(cells)


def test_a_module_in_a_steps_way_removes_the_edge_in_the_memoised_map() -> None:
    """Positive control: the warm map (its step memoised) loses a step when a module is added
    where that step's chain passes."""
    config = random_task(8, np.random.default_rng(5)).initial
    smap = SurfaceMap.build(config)
    occupied = set(config.cells)
    for u, v, d in smap.graph.edges(data=True):
        hit = chain_hit_cells(smap.foothold(min(u, v)), d["q"][None])[0] - occupied
        if hit:
            break
    else:
        pytest.fail("no step passes a free cell")
    cell = sorted(hit)[0]
    bigger = Configuration(
        (*config.ids, max(config.ids) + 1), (*config.types, config.types[0]), (*config.cells, cell),
        (*config.orientations, 0),
    )  # fmt: skip
    g = SurfaceMap.build(bigger).graph
    if g.has_edge(u, v):  # another roll or branch may still make the step: never this posture
        assert not np.allclose(g.edges[u, v]["q"], d["q"])


def test_lattice_lines_equal_cartesian_lines_and_are_copies() -> None:
    T0 = np.linalg.inv(CANONICAL_BASE) @ face_frame((2, 0, 0), 4)
    T1 = translated(T0, L * T0[:3, 2])
    (q0,) = ik_batch(T0[None])[0][:, :1]
    trajectory._LINES.clear()
    first = _lattice_line(T0, T1, 10, q0)
    np.testing.assert_array_equal(first, cartesian_line(T0, T1, 10, q0))
    first[:] = 0.0  # the caller's copy: the memo keeps its own
    np.testing.assert_array_equal(_lattice_line(T0, T1, 10, q0), cartesian_line(T0, T1, 10, q0))
    assert len(trajectory._LINES) == 1
    far = face_frames(np.array([[9, 0, 0]]), np.array([4]))[0]
    for _ in range(2):  # the failure is kept and raised again, with the same message
        with pytest.raises(ValueError, match="unreachable"):
            _lattice_line(T0, np.linalg.inv(CANONICAL_BASE) @ far, 10, q0)

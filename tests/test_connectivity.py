"""Incremental cut cells (model/connectivity.py) against the from-scratch Tarjan of model/lattice.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maniskill_recon.model.connectivity import Connectivity, decode, encode
from maniskill_recon.model.generators import random_cells
from maniskill_recon.model.lattice import ORIGIN, Cell, cut_cells, is_connected, neighbours


def thin_cells(n: int, rng: np.random.Generator) -> list[Cell]:
    """A chain-like structure (a random walk that may revisit): long cycles and long cut paths."""
    cells = [ORIGIN]
    taken = {ORIGIN}
    c = ORIGIN
    while len(cells) < n:
        c = list(neighbours(c))[int(rng.integers(6))]
        if c not in taken:
            taken.add(c)
            cells.append(c)
    return cells


def random_move(cells: set[Cell], cuts: set[Cell], rng: np.random.Generator) -> tuple[Cell, Cell]:
    """A legal move on the reference model: a non-cut cell (not the origin) to a cell next to the rest."""
    movable = sorted(c for c in cells if c not in cuts and c != ORIGIN)
    a = movable[int(rng.integers(len(movable)))]
    rest = cells - {a}
    dests = sorted({nb for c in rest for nb in neighbours(c) if nb not in rest})
    return a, dests[int(rng.integers(len(dests)))]


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(2, 60),
    seed=st.integers(0, 2**32 - 1),
    thin=st.booleans(),
    full=st.sampled_from([1.0, 0.3]),
)
def test_incremental_cut_cells_equal_tarjan_after_every_move(n, seed, thin, full):
    """After every move of a random sequence the cached answers equal a from-scratch computation.

    ``full`` is the share of cells asked about before each move: partial questions leave old cached
    answers around that later moves must invalidate correctly.
    """
    rng = np.random.default_rng(seed)
    cells = set(thin_cells(n, rng) if thin else random_cells(n, rng))
    conn = Connectivity.from_cells(cells)
    for _ in range(40):
        cuts = cut_cells(cells, ORIGIN)
        assert conn.articulation_points() == cuts
        a, b = random_move(cells, cuts, rng)
        for c in sorted(cells):
            if rng.random() < full:
                assert conn.is_cut(encode(c)) == (c in cuts)
        cells = (cells - {a}) | {b}
        assert is_connected(cells)
        conn.move(encode(a), encode(b))
    assert conn.articulation_points() == cut_cells(cells, ORIGIN)


def test_witness_cache_avoids_searches_and_stays_exact():
    """A move re-decides only a few cells: far fewer global searches than cells."""
    rng = np.random.default_rng(3)
    cells = set(random_cells(400, rng))
    conn = Connectivity.from_cells(cells)
    conn.cut_keys()
    searches, local = conn.searches, conn.local
    for _ in range(50):
        cuts = cut_cells(cells, ORIGIN)
        a, b = random_move(cells, cuts, rng)
        cells = (cells - {a}) | {b}
        conn.move(encode(a), encode(b))
        assert conn.articulation_points() == cut_cells(cells, ORIGIN)
    redecided = conn.searches - searches + conn.local - local
    assert redecided < 50 * 60  # about 30-60 cells re-decided per move, not 400


def test_keys_round_trip_and_neighbour_steps():
    for c in [(0, 0, 0), (-5, 7, -1), (2**20, -(2**20), 3)]:
        assert decode(encode(c)) == c
        conn = Connectivity.from_cells(list(neighbours(c)) + [c])
        assert sorted(decode(k) for k in conn.neighbours(encode(c))) == sorted(neighbours(c))


def test_misuse_is_refused():
    conn = Connectivity.from_cells([(0, 0, 0), (1, 0, 0)])
    with pytest.raises(ValueError, match="occupied"):
        conn.add(encode((1, 0, 0)))
    with pytest.raises(KeyError, match="not occupied"):
        conn.is_cut(encode((5, 5, 5)))


def _components(cells: set[Cell]) -> set[frozenset[Cell]]:
    left, out = set(cells), set()
    while left:
        comp, stack = set(), [left.pop()]
        while stack:
            c = stack.pop()
            comp.add(c)
            for nb in neighbours(c):
                if nb in left:
                    left.discard(nb)
                    stack.append(nb)
        out.add(frozenset(comp))
    return out


@settings(max_examples=25, deadline=None)
@given(n=st.integers(3, 80), seed=st.integers(0, 2**32 - 1), thin=st.booleans())
def test_parts_without_a_cell_are_its_components(n, seed, thin):
    """All components of the structure without a cell, but (at most) one that is still being searched."""
    rng = np.random.default_rng(seed)
    cells = set(thin_cells(n, rng) if thin else random_cells(n, rng))
    conn = Connectivity.from_cells(cells)
    for v in sorted(cells)[:: max(1, n // 10)]:
        parts, larger = conn.parts_without(encode(v))
        found = {frozenset(decode(k) for k in p) for p in parts}
        comps = _components(cells - {v})
        assert found <= comps and len(found) + larger == len(comps)
        assert conn.parts_without(encode(v), budget=0) is None or len(comps) <= 1

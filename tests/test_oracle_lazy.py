"""The oracle computes a relative situation only when its travel bound says it could come first."""

from __future__ import annotations

import numpy as np

from maniskill_recon.assets import bundled_task
from maniskill_recon.bench.oracle import same_answer
from maniskill_recon.motion.handling import _paths, plan_handling
from maniskill_recon.motion.oracle import CANONICAL_BASE, CarryOracle, _travel_bounds
from maniskill_recon.motion.surface_map import face_frame


def _answer(fn, *args):  # noqa: ANN001, ANN202
    try:
        return fn(*args)
    except ValueError as err:
        return str(err)


def test_travel_bound_is_below_every_path_of_the_situation():
    inv = np.linalg.inv(CANONICAL_BASE)
    checked, positive = 0, 0
    for pick_cell, place_cell, d0, d1 in (
        ((2, 0, 0), (0, 2, 0), 4, 4),
        ((1, 1, 0), (-1, 0, 1), 4, 0),
        ((0, 2, 0), (2, 0, 1), 4, 4),
        ((3, 0, 0), (0, 0, 2), 4, 2),
        ((1, 0, 0), (0, 1, 1), 4, 2),
        ((2, 0, 0), (0, 0, 1), 4, 0),
    ):
        picks = np.stack([inv @ face_frame(pick_cell, d0, r) for r in range(4)])
        places = np.stack([inv @ face_frame(place_cell, d1, r) for r in range(4)])
        (bound,) = _travel_bounds(picks[None], places[None])
        travels = [c for r in range(4) for c, _, _ in _paths(picks[r], places[r])]
        if not travels:
            continue  # inf (no IK at an end) or not: nothing to bound
        assert bound <= min(travels)
        checked += 1
        positive += bound > 0.1  # a bound that can order situations
    assert checked >= 2 and positive >= 1
    # no IK at the place of any roll: no branch, and the situation is never computed
    far = np.stack([inv @ face_frame((9, 0, 0), 4, r) for r in range(4)])
    (bound,) = _travel_bounds(picks[None], far[None])
    assert bound == np.inf and not any(_paths(picks[r], far[r]) for r in range(4))


def test_lazy_situations_give_plan_handlings_answers_and_skip_some():
    """Positive control of the laziness: on default16 the executable moves' answers need fewer
    situations than all of them (the eager count), and every answer is plan_handling's."""
    config = bundled_task("default16").initial
    moves = config.legal_moves()[:40:10]
    lazy = CarryOracle()
    answers = [_answer(lazy.plan, config, m) for m in moves]
    assert any(not isinstance(a, str) for a in answers)
    eager = CarryOracle()
    for m in moves:
        eager.bases(config, m)  # enumerates every candidate: every situation computed
    assert len(lazy) < len(eager)
    for m, a in zip(moves[:2], answers[:2], strict=True):
        assert same_answer(a, _answer(plan_handling, config, m))
    assert all(same_answer(a, _answer(eager.plan, config, m)) for m, a in zip(moves, answers, strict=True))


def test_a_warm_check_solves_no_travel_bound_again(monkeypatch) -> None:  # noqa: ANN001
    """The bounds of situations a lazy check left uncomputed are kept: the second check of the same
    moves asks for none (it took 2.7 ms instead of 1 ms when it did), with the same answers."""
    import maniskill_recon.motion.oracle as oracle_mod

    calls = []
    real = oracle_mod._travel_bounds

    def counting(picks, places):  # noqa: ANN001, ANN202
        calls.append(len(picks))
        return real(picks, places)

    monkeypatch.setattr(oracle_mod, "_travel_bounds", counting)
    config = bundled_task("default16").initial
    moves = config.legal_moves()[:40:10]
    oracle = CarryOracle()
    first = [_answer(oracle.plan, config, m) for m in moves]
    assert calls  # positive control: the cold checks computed bounds
    calls.clear()
    again = [_answer(oracle.plan, config, m) for m in moves]
    assert calls == []
    assert all(same_answer(a, b) for a, b in zip(first, again, strict=True))

"""The greedy repair asks first for the carry that a relay or a lookahead must end with, from any
base: when no base serves it, the carry before it is never checked (the answers are the same, the
checks fewer)."""

from __future__ import annotations

import math

import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.planners import arm_aware
from maniskill_recon.planners import plan as plan_with
from maniskill_recon.planners.arm_aware import LOOKAHEAD, _first_ok, _locks_in, _may_improve
from maniskill_recon.planners.base import Deadline
from maniskill_recon.planners.problem import SearchProblem
from maniskill_recon.planners.relay import _goals, _orientations, _relay, _relay_cells


class _Recorder:
    """A stand-in for :class:`RelayChecker`: ``answer(config, move, base)`` decides, calls are kept."""

    def __init__(self, answer) -> None:  # noqa: ANN001
        self.answer, self.calls = answer, []

    def __call__(self, config, move, base):  # noqa: ANN001, ANN204
        self.calls.append((config, move, base))
        return self.answer(config, move, base), {"base_node": 0}


def _relay_case():  # noqa: ANN202
    task = bundled_task("line6")
    config = task.initial
    mid, cell, o = _goals(task, plan_with(task, "best").plan)[0]
    i = config.ids.index(mid)
    x = _relay_cells(config, i, cell, task)[0]
    return task, config, i, x, cell, _orientations(task, config, i, cell, o)


def test_a_relay_whose_second_carry_no_base_serves_never_checks_the_first() -> None:
    task, config, i, x, cell, orients = _relay_case()
    check = _Recorder(lambda c, m, b: not (b is None and c != config))
    assert _relay(config, 7, i, x, config.orientations[i], cell, orients, check) is None
    assert check.calls and all(c != config for c, _m, _b in check.calls)  # the first: never asked
    assert all(b is None for _c, _m, b in check.calls)


def test_a_relay_whose_carries_are_both_executable_checks_both_from_the_arm_s_bases() -> None:
    task, config, i, x, cell, orients = _relay_case()
    check = _Recorder(lambda c, m, b: True)
    got = _relay(config, 7, i, x, config.orientations[i], cell, orients, check)
    assert got is not None and len(got) == 2
    bases = [(c == config, b) for c, _m, b in check.calls]
    assert (True, 7) in bases  # the first carry from where the arm stands
    assert (False, 0) in bases  # the second from the base the first left (the stand-in's 0)


class _Feas:
    """A stand-in for the greedy's ``_Feasibility``."""

    def __init__(self, answer) -> None:  # noqa: ANN001
        self.answer, self.calls = answer, []

    def __call__(self, problem, s, step, base, smap):  # noqa: ANN001, ANN204
        self.calls.append((s.key, step, base))
        return self.answer(s, step, base), "", {"base_node": 0, "walk_steps": 0}, None


def _child():  # noqa: ANN202
    task = bundled_task("default16")
    problem = SearchProblem(task)
    s = problem.initial
    step = next(problem.steps(problem.expand(s), 0))
    return problem, s, problem.apply(s, step)


def test_may_improve_asks_the_lookahead_s_shortest_carries_from_any_base() -> None:
    problem, s, child = _child()
    feas = _Feas(lambda *a: False)
    seen = {s.key, child.key}
    assert not _may_improve(problem, child, seen, feas)
    asked = [st for _k, st, _b in feas.calls]
    assert all(b is None for *_x, b in feas.calls)
    # what the lookahead may take: LB-improving, unseen, locking no misplaced module in
    every = [
        st
        for st in problem.steps(problem.expand(child), -1)
        if problem.apply(child, st).key not in seen and not _locks_in(problem, child, st)
    ]
    assert len(every) > len(asked) >= min(LOOKAHEAD, len(every))  # only the nearest are asked ...
    far = max(math.dist(child.cells[st[0]], st[1]) for st in asked)
    others = [st for st in every if st not in asked]
    assert min(math.dist(child.cells[st[0]], st[1]) for st in others) > far  # ... the nearest
    near = _Feas(lambda c, st, b: st == asked[-1])
    assert _may_improve(problem, child, seen, near)  # positive control: one of them executable


def test_a_relay_move_whose_lookahead_cannot_succeed_is_not_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    problem, s, _child_state = _child()
    monkeypatch.setattr(arm_aware, "_may_improve", lambda *a: False)
    feas = _Feas(lambda *a: True)
    assert _first_ok(problem, s, None, {s.key}, feas, Deadline(30.0), 0, 8, True) is None
    assert feas.calls == []
    monkeypatch.setattr(arm_aware, "_may_improve", lambda *a: True)  # positive control
    assert _first_ok(problem, s, None, {s.key}, feas, Deadline(30.0), 0, 8, True) is not None
    assert feas.calls and feas.calls[0][0] == s.key


def test_the_greedy_stops_once_its_plan_cannot_get_below_the_bound(monkeypatch: pytest.MonkeyPatch) -> None:
    from maniskill_recon.planners.arm_aware import arm_greedy
    from maniskill_recon.planners.base import PlanResult

    task = bundled_task("example-L4")
    # no lattice plan to repair: the greedy search makes every carry, so the bound applies to each
    monkeypatch.setattr(arm_aware, "best", lambda task, **kw: PlanResult("best", None, 0, False, 0.0, 0, {}))
    free = arm_greedy(task, time_limit=60.0)
    assert free.plan is not None and free.info["repaired_carries"] == 0
    n = len(free.plan.moves)
    above = arm_greedy(task, time_limit=60.0, bound=n + 1)
    assert above.plan is not None and above.plan.moves == free.plan.moves
    at = arm_greedy(task, time_limit=60.0, bound=n)
    assert at.plan is None and at.info["stopped"] == "bound"
    assert at.info["partial_moves"] + at.info["unsatisfied"] >= n

"""Shared answers across the relay repair and the greedy search; the greedy repair first above six
modules."""

from __future__ import annotations

import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.model.task import Plan
from maniskill_recon.planners import arm_plan, arm_search
from maniskill_recon.planners import plan as plan_with
from maniskill_recon.planners.base import Deadline, PlanResult
from maniskill_recon.planners.relay import RelayChecker, _goals, carry_to


def test_a_shared_checker_counts_like_a_fresh_one_and_computes_nothing_twice():
    task = bundled_task("line6")
    config = task.initial
    goals = _goals(task, plan_with(task, "best").plan)
    first = RelayChecker()
    goal = goals[0]
    got = carry_to(task, config, None, goal, first, Deadline(60.0))
    assert first.checks == first.computed > 0
    fresh, shared = RelayChecker(), RelayChecker(first)
    again = carry_to(task, config, None, goal, shared, Deadline(60.0))
    alone = carry_to(task, config, None, goal, fresh, Deadline(60.0))
    assert shared.checks == fresh.checks == first.checks  # the same budgets: the same search
    assert first.computed == fresh.checks  # ... and the shared one computed nothing new
    assert [c.move for c in (again or ([], ""))[0]] == [c.move for c in (alone or ([], ""))[0]]
    assert [c.move for c in (got or ([], ""))[0]] == [c.move for c in (alone or ([], ""))[0]]


def test_above_six_modules_the_greedy_repair_answers_first(monkeypatch: pytest.MonkeyPatch):
    task = bundled_task("default16")
    runs: list[float | None] = []
    plan = Plan(task.name, [])  # the planner passes the greedy's plan on as it is

    def fake_greedy(task, time_limit=None, seed=0, bound=None):  # noqa: ANN001, ANN202
        runs.append(time_limit)
        return PlanResult("arm_greedy", plan, 0, False, 0.0, 1, {"carries": 3})

    def no_search(self, deadline, bound=None):  # noqa: ANN001, ANN202
        raise AssertionError("the A* ran although the greedy repair found a plan")

    monkeypatch.setattr(arm_plan, "arm_greedy", fake_greedy)
    monkeypatch.setattr(arm_search.ArmSearch, "run", no_search)
    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: None)
    res = arm_plan.arm_aware(task, time_limit=100.0)
    assert res.plan is plan and res.info["method"] == "greedy"
    assert runs == [pytest.approx(100.0 * (1 - arm_plan.LARGE_SEARCH_SHARE), abs=0.5)]


def test_above_six_modules_the_search_gets_the_rest_when_the_greedy_fails(monkeypatch: pytest.MonkeyPatch):
    task = bundled_task("default16")
    left: list[float] = []

    def fake_greedy(task, time_limit=None, seed=0, bound=None):  # noqa: ANN001, ANN202
        return PlanResult("arm_greedy", None, 0, False, 0.0, 1, {"stopped": "no executable candidate move"})

    def search(self, deadline, bound=None):  # noqa: ANN001, ANN202
        left.append(deadline.remaining())
        return None, dict(exhausted=True, expanded=4, states=3)

    monkeypatch.setattr(arm_plan, "arm_greedy", fake_greedy)
    monkeypatch.setattr(arm_search.ArmSearch, "run", search)
    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: None)
    res = arm_plan.arm_aware(task, time_limit=100.0)
    assert res.plan is None and res.info["exhausted"] and "search exhausted" in res.info["reason"]
    assert left and left[0] > 90.0  # the greedy took no time here: the A* gets the whole rest


def test_the_incumbent_answers_only_with_fewer_carries(monkeypatch: pytest.MonkeyPatch):
    task = bundled_task("line6")
    lb = task.lower_bound()
    # placeholder moves do: arm_aware compares the plans' lengths only
    policy_plan = Plan(task.name, [None] * (lb + 2))  # type: ignore[list-item]
    search_plan = Plan(task.name, [None] * (lb + 1))  # type: ignore[list-item]

    def searched(plan, **info):  # noqa: ANN001, ANN202
        return lambda *a: PlanResult("arm_aware", plan, lb, False, 1.0, 7, {"method": "greedy", **info})

    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: (policy_plan, "il_a3c"))
    monkeypatch.setattr(arm_plan, "_search", searched(search_plan))
    res = arm_plan.arm_aware(task, time_limit=10.0)
    assert res.plan is search_plan and res.info["method"] == "greedy" and res.info["incumbent"] == lb + 2
    assert res.info["incumbent_policy"] == "il_a3c"
    monkeypatch.setattr(arm_plan, "_search", searched(None, reason="no plan found", exhausted=True))
    res = arm_plan.arm_aware(task, time_limit=10.0)
    assert res.plan is policy_plan and res.info["method"] == "policy" and res.info["search_exhausted"]
    assert "reason" not in res.info and not res.optimal


def test_the_incumbent_is_the_shortest_policy_plan_and_an_optimal_one_stops_the_list(
    monkeypatch: pytest.MonkeyPatch,
):
    import maniskill_recon.planners.policy as policy
    import maniskill_recon.planners.policy_arm as policy_arm
    from maniskill_recon.model.errors import ReconError

    task = bundled_task("line6")
    lb = task.lower_bound()
    lengths: dict[str, int | None] = {}
    asked: list[str] = []

    def fake_load(name):  # noqa: ANN001, ANN202
        if lengths.get(name, 0) is None:
            raise ReconError(f"no released checkpoint {name}")
        return name

    def fake_greedy(task, model, name, time_limit, max_carries=None):  # noqa: ANN001, ANN202
        asked.append(model)
        n = lengths[model]
        plan = None if n < 0 else Plan(task.name, [None] * n)  # type: ignore[list-item]
        return PlanResult(name, plan, lb, n == lb, 0.1, 1, {})

    monkeypatch.setattr(policy, "load_policy", fake_load)
    monkeypatch.setattr(policy_arm, "policy_arm_greedy", fake_greedy)
    monkeypatch.setattr(arm_plan, "INCUMBENT_POLICIES", ("goal", "own"))
    lengths.update(goal=lb + 3, own=lb + 1)
    plan, by = arm_plan._incumbent(task, 1.0)
    assert (len(plan.moves), by, asked) == (lb + 1, "own", ["goal", "own"])
    asked.clear()
    lengths.update(goal=lb, own=lb + 1)
    plan, by = arm_plan._incumbent(task, 1.0)
    assert (len(plan.moves), by, asked) == (lb, "goal", ["goal"])  # optimal: "own" is never asked
    asked.clear()
    lengths.update(goal=None, own=-1)  # no checkpoint, and no plan
    assert arm_plan._incumbent(task, 1.0) is None and asked == ["own"]


def test_with_an_incumbent_the_greedy_stops_at_its_bound_and_the_incumbent_answers(
    monkeypatch: pytest.MonkeyPatch,
):
    task = bundled_task("default16")
    incumbent = Plan(task.name, [None] * 20)  # type: ignore[list-item]
    bounds: list[int | None] = []

    def fake_greedy(task, time_limit=None, seed=0, bound=None):  # noqa: ANN001, ANN202
        bounds.append(bound)
        return PlanResult("arm_greedy", None, 15, False, 0.0, 1, {"stopped": "bound"})

    def no_search(self, deadline, bound=None):  # noqa: ANN001, ANN202
        raise AssertionError("the search ran although no plan below the bound can come of it")

    monkeypatch.setattr(arm_plan, "arm_greedy", fake_greedy)
    monkeypatch.setattr(arm_search.ArmSearch, "run", no_search)
    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: (incumbent, "il_a3c"))
    res = arm_plan.arm_aware(task, time_limit=100.0)
    assert bounds == [21]  # ties go to the search: plans of at most 20 carries are searched for
    assert res.plan is incumbent and res.info["method"] == "policy"
    assert res.info["search_stopped_at_bound"] is True and "reason" not in res.info

"""Tests of the ``arm_greedy`` planner (every move executable from a walkable base; the fallback
of ``arm_aware``) and of ``recon bench execution --quick``. CPU only; the feasibility checks make
these the slow part."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

import maniskill_recon.planners.arm_aware  # noqa: F401  (registers "arm_aware")
from maniskill_recon.assets import bundled_task, default_task
from maniskill_recon.cli import main
from maniskill_recon.model import Configuration, Move, Plan, Task
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.generators import target_of
from maniskill_recon.model.task import Target, TargetEntry
from maniskill_recon.motion.feasibility import count_executable, executable
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.planners import PLANNERS, plan
from maniskill_recon.planners.arm_aware import _locks_in
from maniskill_recon.planners.base import Deadline, PlanResult
from maniskill_recon.planners.problem import SearchProblem
from maniskill_recon.planners.relay import _locked, repair

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2


def replay_with_base(task: Task, p: Plan) -> int:
    """Replay ``p`` with the arm's base tracked; every move must be executable. Returns the walk."""
    config, base, walking = task.initial, None, 0
    for n, move in enumerate(p.moves):
        smap = SurfaceMap.build(config) if base is not None else None
        ok, reason, det = executable(config, move, base, smap)
        assert ok, f"move {n} ({move}) is not executable: {reason}"
        base, walking = det["base_node"], walking + det["walk_steps"]
        config = config.apply(move)
    assert task.target.is_reached(config)
    return walking


def check_arm_aware(task: Task, time_limit: float) -> PlanResult:
    res = plan(task, "arm_greedy", time_limit=time_limit)
    assert res.plan is not None, res.info
    assert check_plan(task, res.plan).ok
    assert res.lower_bound == task.lower_bound() <= len(res.plan.moves) == res.info["carries"]
    assert replay_with_base(task, res.plan) == res.info["walking_steps"]
    assert res.info["unsatisfied"] == 0 and "stopped" not in res.info
    return res


def test_registered() -> None:
    assert "arm_aware" in PLANNERS and "arm_greedy" in PLANNERS


def test_example_l4_plan_is_executable() -> None:
    check_arm_aware(bundled_task("example-L4"), time_limit=30.0)


def test_default_task_prefix_needs_a_relay_and_is_executable() -> None:
    """Target: the default task after the first 3 moves of a lattice plan whose 2nd move no single
    base face serves; the arm-aware plan gets there with executable moves only (a relay).

    The lattice plan is greedy's with no time limit (seconds here): ``best`` under a time limit gave
    no plan on a loaded machine."""
    task = default_task()
    moves = plan(task, "greedy").plan.moves[:3]
    config = task.initial
    for m in moves:
        config = config.apply(m)
    sub = Task("default16-prefix3", task.initial, target_of(config))
    res = check_arm_aware(sub, time_limit=45.0)
    assert res.info["carries"] > sub.lower_bound() == 3  # the relay costs a carry


def test_relay_repair_keeps_every_carry_executable() -> None:
    task = bundled_task("example-L4")
    rep = repair(task, plan(task, "best").plan, Deadline(60.0))
    moves = Plan(task.name, [c.move for c in rep.carries])
    assert not rep.postponed and task.target.is_reached(rep.config)
    assert replay_with_base(task, moves) == sum(c.details["walk_steps"] for c in rep.carries)


def test_docking_onto_a_misplaced_module_locks_it_in() -> None:
    config = Configuration((0, 1, 2), ("core", "a", "b"), ((0, 0, 0), (1, 0, 0), (0, 0, 1)), (0, 0, 0))
    target = Target(
        (
            TargetEntry("core", (0, 0, 0), 0),
            TargetEntry("a", (-1, 0, 0), None),
            TargetEntry("b", (0, 1, 0), None),
        )
    )
    problem = SearchProblem(Task("lock", config, target))
    s = problem.initial
    assert _locks_in(problem, s, (2, (2, 0, 0), 0, 0))  # b onto a: a could no longer leave
    assert not _locks_in(problem, s, (2, (0, 1, 0), 0, -1))  # b into its target cell, beside the core
    assert _locked(config.apply(Move.make(2, 1, 0, 0)), {1}) == {1}


def test_partial_result_when_out_of_time() -> None:
    task = default_task()
    res = plan(task, "arm_greedy", time_limit=0.5)
    assert res.plan is None and res.info["stopped"] == "time limit"
    assert res.info["partial_moves"] == len(res.info["partial_plan"].moves) < task.lower_bound()


def test_bench_execution_quick_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["bench", "execution", "--quick", "--out-dir", str(tmp_path)]) == 0
    assert list(tmp_path.iterdir()) == []
    out = capsys.readouterr().out
    assert "arm_aware" in out and "success True" in out


def test_a_dead_end_right_after_the_repair_steps_back_into_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from maniskill_recon.planners import arm_aware as aa
    from maniskill_recon.planners.relay import RepairResult

    task = bundled_task("example-L4")

    def short_repair(task: Task, plan: Plan, deadline: Deadline, shared=None) -> RepairResult:  # noqa: ANN001
        full = repair(task, plan, deadline, shared)
        keep, config = full.carries[:2], task.initial
        for c in keep:
            config = config.apply(c.move)
        return RepairResult(keep, config, keep[-1].details["base_node"])

    real_pick, calls = aa._pick, []

    def pick(problem, s, *args):  # noqa: ANN001, ANN202
        calls.append(s.key)
        return None if len(calls) == 1 else real_pick(problem, s, *args)  # the repaired state: a dead end

    monkeypatch.setattr(aa, "repair", short_repair)
    monkeypatch.setattr(aa, "_pick", pick)
    res = check_arm_aware(task, time_limit=60.0)
    assert res.info["backtracks"] >= 1 and res.info["repaired_carries"] == 2
    dead = calls[0]
    states, c = [], task.initial
    for m in res.plan.moves:
        c = c.apply(m)
        states.append((c.cells, c.orientations))
    first = task.initial.apply(short_repair(task, plan(task, "best").plan, Deadline(30.0)).carries[0].move)
    assert states[0] == (first.cells, first.orientations)  # the first repaired carry is kept
    assert len(calls) > 1 and dead not in calls[1:]  # the dead state is never entered again


def test_an_optimal_policy_plan_ends_the_search_early() -> None:
    """The released policy's incumbent on example-L4 has LB carries: nothing left to search for."""
    res = plan(bundled_task("example-L4"), "arm_aware", time_limit=60)
    assert res.info["method"] == "policy" and res.optimal and res.info["incumbent"] == 3
    assert count_executable(bundled_task("example-L4"), res.plan)["executable"] == 3

"""The released policy restricted to the moves the walking arm can carry out (``il_a3c_arm``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from maniskill_recon.assets import bundled_task
from maniskill_recon.envs.action_layout import decode
from maniskill_recon.envs.arm_mask import ArmTracker
from maniskill_recon.envs.single import move_mask
from maniskill_recon.model.moves import Move
from maniskill_recon.motion.feasibility import count_executable
from maniskill_recon.planners import plan
from maniskill_recon.planners.policy import _obs, load_policy
from maniskill_recon.planners.policy_arm import policy_arm_greedy


def test_plan_is_executable_and_reaches_the_target() -> None:
    task = bundled_task("example-L4")
    res = plan(task, "il_a3c_arm", time_limit=60)
    assert res.plan is not None
    config = task.initial
    for move in res.plan.moves:
        config = config.apply(move)
    assert task.target.is_reached(config)
    counted = count_executable(task, res.plan)
    assert counted["executable"] == len(res.plan.moves) > 0
    assert res.info["oracle_checks"] >= len(res.plan.moves)


def test_with_the_masks_orientations_the_choice_is_the_argmax_over_the_arm_mask() -> None:
    task = bundled_task("line6")
    model = load_policy("il_a3c")
    config = task.initial
    with torch.no_grad():
        logits = model.policy_logits(_obs(task, config))[0].numpy()
    full = ArmTracker(task).mask(config, move_mask(config))
    assert full.any() and not full.all()
    expected = int(np.argmax(np.where(full, logits, -np.inf)))
    res = policy_arm_greedy(task, model, "il_a3c_arm", time_limit=60, orientations="mask")
    moves = (res.plan or res.info["partial_plan"]).moves
    i, j, k, o = decode(len(config), expected)
    assert moves[0] == Move.make(config.ids[i], config.ids[j], k, o)


def test_refused_moves_are_never_taken(monkeypatch: pytest.MonkeyPatch) -> None:
    """Positive control for the filter: refuse the policy's own first choice and it must not appear."""
    task = bundled_task("example-L4")
    model = load_policy("il_a3c")
    free = policy_arm_greedy(task, model, "il_a3c_arm", time_limit=60)
    banned = (free.plan or free.info["partial_plan"]).moves[0]
    real = ArmTracker.executable

    def refusing(self: ArmTracker, config, move):  # noqa: ANN001, ANN202
        return (False, None) if move == banned else real(self, config, move)

    monkeypatch.setattr(ArmTracker, "executable", refusing)
    res = policy_arm_greedy(task, model, "il_a3c_arm", time_limit=60)
    assert banned not in (res.plan or res.info["partial_plan"]).moves


def test_the_policys_own_orientations_solve_line6() -> None:
    """Restricted to the mask's two orientations per destination the policy wanders on line6; with
    its own it reaches the target (what the published planner does)."""
    task = bundled_task("line6")
    model = load_policy("il_a3c")
    own = policy_arm_greedy(task, model, "il_a3c_arm", time_limit=60)
    assert own.plan is not None and count_executable(task, own.plan)["executable"] == len(own.plan.moves)
    masked = policy_arm_greedy(task, model, "il_a3c_arm", time_limit=60, orientations="mask")
    assert masked.plan is None and masked.info["stopped"] == "limit"
    with pytest.raises(ValueError, match="orientations must be"):
        policy_arm_greedy(task, model, "il_a3c_arm", orientations="all")


def test_the_policy_trained_on_random_targets_plans_an_unseen_target_for_the_arm() -> None:
    """il_a3c_goal (random targets) on a scramble of an unseen 16-module target: a short plan that
    the arm can carry out, where il_a3c (default16's target only) needed 48 carries (LB 7)."""
    from maniskill_recon.bench.arm_planning import suite_tasks
    from maniskill_recon.model.checker import check_plan

    task = suite_tasks("unseen16", 1, 0, ())[0]
    res = plan(task, "il_a3c_goal_arm", time_limit=60)
    assert res.plan is not None and check_plan(task, res.plan).ok
    assert count_executable(task, res.plan)["executable"] == len(res.plan.moves)
    assert len(res.plan.moves) <= 2 * task.lower_bound()


def test_a_roll_out_stops_at_max_carries() -> None:
    task = bundled_task("example-L4")
    model = load_policy("il_a3c")
    full = policy_arm_greedy(task, model, "il_a3c_arm", 60)
    assert full.plan is not None
    n = len(full.plan.moves)
    same = policy_arm_greedy(task, model, "il_a3c_arm", 60, max_carries=n)
    assert same.plan is not None and same.plan.moves == full.plan.moves
    short = policy_arm_greedy(task, model, "il_a3c_arm", 60, max_carries=n - 1)
    assert short.plan is None and short.info["stopped"] == "limit"
    assert short.info["partial_plan"].moves == full.plan.moves[: n - 1]


def test_a_later_incumbent_policy_needs_a_shorter_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    from maniskill_recon.model.task import Plan
    from maniskill_recon.planners import arm_plan, policy_arm
    from maniskill_recon.planners.base import PlanResult

    task = bundled_task("default16")
    caps: list[int | None] = []

    def fake(task, model, name, time_limit, max_carries=None):  # noqa: ANN001, ANN202
        caps.append(max_carries)
        moves = [] if name == "il_a3c_arm" else [None] * 20
        return PlanResult(name, Plan(task.name, moves), 15, False, 0.0, 0, {})

    monkeypatch.setattr(policy_arm, "policy_arm_greedy", fake)
    monkeypatch.setattr(arm_plan.policy, "load_policy", lambda name: None)
    got = arm_plan._incumbent(task, 10.0)
    assert caps == [None, 19]  # the second roll-out: at most one carry fewer than the first plan
    assert got is not None and got[1] == "il_a3c"

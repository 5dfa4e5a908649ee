"""Beam search over a learned policy's executable moves (``il_a3c_goal_arm_beam``)."""

from __future__ import annotations

import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.model.checker import check_plan
from maniskill_recon.motion.feasibility import count_executable
from maniskill_recon.planners import plan
from maniskill_recon.planners.policy import load_policy
from maniskill_recon.planners.policy_arm import policy_arm_greedy
from maniskill_recon.planners.policy_arm_beam import policy_arm_beam


@pytest.mark.parametrize("name", ["example-L4", "line6"])
def test_a_beam_of_one_state_and_one_child_is_the_greedy_roll_out(name: str) -> None:
    task, model = bundled_task(name), load_policy("il_a3c")
    greedy = policy_arm_greedy(task, model, "g", time_limit=60)
    beam = policy_arm_beam(task, model, "b", time_limit=60, width=1, children=1)
    assert greedy.plan is not None and beam.plan is not None
    assert beam.plan.moves == greedy.plan.moves


def test_the_beams_plan_reaches_the_target_and_the_arm_can_carry_it_out() -> None:
    task = bundled_task("example-L4")
    res = plan(task, "il_a3c_goal_arm_beam", time_limit=60)
    assert res.plan is not None and check_plan(task, res.plan).ok
    assert count_executable(task, res.plan)["executable"] == len(res.plan.moves) >= task.lower_bound()
    assert res.info["oracle_checks"] >= len(res.plan.moves)


def test_a_beam_without_states_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        policy_arm_beam(bundled_task("example-L4"), load_policy("il_a3c"), "b", width=0)


def test_each_state_is_evaluated_once_even_when_every_action_is_tried(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With one candidate per state the policy's best move is often not executable, and the depth is
    searched again over every legal action: from the same evaluation of each state (the positive
    control: evaluating a beam state again passes the same configuration object twice; equal
    configurations of other states, e.g. at another arm base, are other objects)."""
    import maniskill_recon.planners.policy_arm_beam as mod

    seen: list[object] = []
    real = mod._obs

    def recording(task, config):  # noqa: ANN001, ANN202
        seen.append(config)
        return real(task, config)

    monkeypatch.setattr(mod, "_obs", recording)
    res = policy_arm_beam(bundled_task("line6"), load_policy("il_a3c"), "b", time_limit=60, candidates=1)
    assert res.plan is not None
    assert len(seen) == res.expanded == len({id(c) for c in seen})

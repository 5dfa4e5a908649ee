"""Planners from the released checkpoints (assets/checkpoints)."""

import numpy as np
import pytest

from maniskill_recon.assets import default_task
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.generators import scramble
from maniskill_recon.planners import plan, policy


def test_missing_checkpoint_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(policy, "CHECKPOINT_DIR", tmp_path)
    monkeypatch.setattr(policy, "_MODELS", {})
    with pytest.raises(ReconError, match="no released checkpoint"):
        plan(default_task(), "il_a3c")


@pytest.mark.parametrize("name", ["il", "il_a3c", "il_a3c_goal", "il_a3c_beam", "sac", "il_ppo", "il_sac"])
def test_released_policies_solve_shallow_scrambles(name):
    base = default_task()
    rng = np.random.default_rng(123)
    tasks = [scramble(base, base.initial.types, 4, rng, name=f"s{k}") for k in range(10)]
    solved = 0
    for task in tasks:
        result = plan(task, name, time_limit=30)
        if result.plan is not None:
            assert check_plan(task, result.plan).ok
            solved += 1
    assert solved >= 8  # the released policies solve >= 95% of depth <= 8 scrambles in the benchmark


@pytest.mark.parametrize("name", ["a3c", "ppo"])
def test_untrained_baselines_fail_cleanly(name):
    """A3C and PPO from scratch learned nothing in the 50k-step benchmark runs; their released
    checkpoints still load, act legally and stop with a reason instead of looping."""
    base = default_task()
    task = scramble(base, base.initial.types, 4, np.random.default_rng(7), name="s")
    result = plan(task, name, time_limit=30)
    if result.plan is None:
        assert result.info["stopped"] in ("loop", "limit")
        config = task.initial
        for m in result.info["partial_plan"].moves:
            config = config.apply(m)  # every move the policy made was legal
    else:
        assert check_plan(task, result.plan).ok

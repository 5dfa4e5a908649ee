"""``baselines/bc_handling.py`` and the low-level evaluation: the pd_joint_pos -> delta conversion,
BC on a one-demo dataset, and the reference controllers (the positive control of a 0 success rate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from baselines import bc_handling
from maniskill_recon.policies.handling_eval import Controller, evaluate, summarise
from maniskill_recon.policies.handling_policy import load_policy, pos_to_delta
from maniskill_recon.policies.rollout import seed_everything

pytestmark = pytest.mark.usefixtures("one_torch_thread")
DEMO_SEED = 7


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    from maniskill_recon.sim.demos import generate_demos

    out = tmp_path_factory.mktemp("demos")
    summary = generate_demos("SpacecraftHandling-v1", 1, out, seed=DEMO_SEED, progress=False)
    assert summary["kept"] == 1
    return Path(summary["trajectory"])


def test_pos_to_delta_is_exact_within_a_step_and_clips_beyond() -> None:
    scale = np.full(5, 0.025)
    q = np.array([0.1, -0.2, 0.3, 0.0, 3.0])
    target = q + np.array([0.01, -0.025, 0.0, 0.05, -1.0])
    a = pos_to_delta(target, q, scale)
    np.testing.assert_allclose(a, [0.4, -1.0, 0.0, 1.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(q[:3] + a[:3] * scale[:3], target[:3], atol=1e-7)  # unclipped: exact


def test_load_demos_converts_the_recorded_targets(demos: Path) -> None:
    obs, act, facts = bc_handling.load_demos(demos.parent)  # a folder finds its one trajectory
    assert obs.shape[1] == 35 and act.shape[1] == 5 and len(obs) == len(act) == facts["transitions"]
    assert facts["demo_seeds"] == [DEMO_SEED] and 0.0 <= facts["clipped_fraction"] < 0.1
    assert float(act.abs().max()) <= 1.0 and float(act.abs().mean()) > 0.01
    with pytest.raises(SystemExit, match="expected one trajectory"):
        bc_handling.find_trajectory(demos.parent / "missing")


def test_bc_learns_the_demos_deterministically_and_evaluates(tmp_path: Path, demos: Path) -> None:
    args = bc_handling.Args(
        run_dir=str(tmp_path / "a"), demos=str(demos), steps=200, batch_size=64, eval_episodes=1,
        eval_max_steps=5, eval_workers=1, progress=False,
    )  # fmt: skip
    out = bc_handling.main(args)
    obs, act, _ = bc_handling.load_demos(demos)
    assert out["train_mse"] < float((act**2).mean())  # better than the zero action
    assert out["eval"]["episodes"] == 1 and out["eval"]["per_episode"][0]["seed"] == 1_000_000
    model, meta = load_policy(tmp_path / "a" / "policy.safetensors")
    assert meta["extra"]["step"] == 200 and meta["extra"]["algo"] == "bc"
    (tmp_path / "b").mkdir()
    seed_everything(1)  # what main does first
    again = bc_handling.train(
        bc_handling.Args(run_dir=str(tmp_path / "b"), steps=200, batch_size=64, progress=False),
        obs, act, tmp_path / "b", {},
    )  # fmt: skip
    for k, v in model.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), k


def test_bc_refuses_evaluation_seeds_that_overlap_the_demos(tmp_path: Path, demos: Path) -> None:
    args = bc_handling.Args(
        run_dir=str(tmp_path), demos=str(demos), steps=1, eval_seed=DEMO_SEED, eval_episodes=1, progress=False
    )
    with pytest.raises(SystemExit, match="overlap the demos"):
        bc_handling.main(args)


def test_the_scripted_delta_reference_docks_and_random_actions_do_not(demos: Path) -> None:
    # the positive control of the learned rows' 0: the delta-action space solves the demo's episode
    ref = evaluate("scripted-delta", [DEMO_SEED], max_steps=1000, progress=False)
    ep = ref["per_episode"][0]
    assert ref["success_rate"] == 1.0 and ep["grasped"] and ep["dock_pos_error_mm"] < 2.0
    rnd = evaluate("random", [DEMO_SEED], max_steps=30, progress=False)
    assert rnd["success_rate"] == 0.0 and rnd["per_episode"][0]["steps"] <= 30


def test_unknown_controllers_and_empty_summaries_are_errors() -> None:
    with pytest.raises(ValueError, match="unknown controller"):
        Controller("greedy")
    with pytest.raises(ValueError, match="no episodes"):
        summarise([])

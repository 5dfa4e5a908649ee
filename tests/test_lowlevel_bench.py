"""``recon bench lowlevel``'s rows and files, on synthetic evaluations (the runs themselves are
covered by tests/test_lowlevel_ppo.py and tests/test_lowlevel_bc.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from maniskill_recon.bench.lowlevel import COLUMNS, STEM, method_row
from maniskill_recon.bench.provenance import write_tables
from maniskill_recon.cli import main
from maniskill_recon.policies.handling_eval import summarise


def episode(seed: int, success: bool, fail: bool = False, dock_mm: float | None = None) -> dict:
    return dict(
        seed=seed, success=success, fail=fail, steps=400 if success else 1000, ret=100.0 if success else 5.0,
        grasped=success, dock_pos_error_mm=dock_mm, dock_angle_error_deg=0.1 if success else None,
        final_module_to_goal_m=0.001 if success else 1.0, final_foot_to_grasp_m=0.5,
    )  # fmt: skip


def seed_eval(successes: int, n: int = 4) -> dict:
    return summarise([episode(k, k < successes, dock_mm=0.2 if k < successes else None) for k in range(n)])


def test_a_method_row_is_the_mean_over_seeds_with_each_seed_listed() -> None:
    row = method_row(
        "PPO", "pd_joint_delta_pos", "100 steps", [seed_eval(0), seed_eval(1), seed_eval(2)], [1, 2, 3]
    )
    assert row["seeds"] == 3 and row["episodes"] == 12
    assert row["success_rate"] == pytest.approx((0 + 0.25 + 0.5) / 3)
    assert row["success_rate_per_seed"] == "0.00 / 0.25 / 0.50"
    assert row["grasp_rate"] == pytest.approx(0.25) and row["train_wall_s"] == 2.0
    assert row["median_dock_pos_error_mm"] == pytest.approx(0.2)  # seeds without a dock do not count
    assert set(row) == set(COLUMNS)
    none = method_row("random", "pd_joint_delta_pos", "none", [seed_eval(0)])
    assert (
        none["success_rate"] == 0.0
        and none["median_dock_pos_error_mm"] is None
        and none["train_wall_s"] is None
    )
    with pytest.raises(ValueError, match="no evaluations"):
        method_row("BC", "x", "y", [])


def test_the_tables_have_every_column_and_the_provenance(tmp_path: Path) -> None:
    rows = [
        method_row("BC", "pd_joint_delta_pos", "1 demo", [seed_eval(1)], [4.0]),
        method_row("scripted solution (reference)", "pd_joint_pos", "none", [seed_eval(4)]),
    ]
    prov = dict(commit="abc", command="recon bench lowlevel", machine="test", date="today")
    write_tables(tmp_path, STEM, "Low-level control", prov, COLUMNS, rows, "notes")
    data = json.loads((tmp_path / f"{STEM}.json").read_text())
    assert data["columns"] == COLUMNS and data["provenance"]["commit"] == "abc"
    assert [r["success_rate"] for r in data["rows"]] == [0.25, 1.0]
    assert all(list(r) == COLUMNS for r in data["rows"])
    md = (tmp_path / f"{STEM}.md").read_text()
    assert "| method | action_space |" in md and "| BC |" in md and "0.25" in md


def test_bad_seeds_are_a_one_line_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code = main(
        ["bench", "lowlevel", "--seeds", "1,x", "--out-dir", str(tmp_path), "--ll-runs-dir", str(tmp_path)]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--seeds" in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())

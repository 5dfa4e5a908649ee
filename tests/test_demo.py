"""``recon demo``: the whole pipeline on a tiny task, the reuse of a committed plan only when it
checks, and one-line errors for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.cli import main
from maniskill_recon.demo import CACHED_PLANS, cached_plan
from maniskill_recon.model.files import load_plan, plan_to_dict, write_json_atomic
from maniskill_recon.model.task import Plan


def test_demo_runs_the_pipeline_on_a_tiny_task(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "300")  # the summary's paths on one line each
    out = tmp_path / "demo"
    assert (
        main(["demo", "--task", "example-L4", "--no-video", "--walking", "kinematic", "--out", str(out)]) == 0
    )
    captured = capsys.readouterr()
    summary, progress = captured.out, captured.err
    assert "optimal: 3 moves = the lower bound" in summary and "3/3 moves" in summary
    assert "planned live" in summary  # no committed plan for example-L4
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "example-L4.arm_aware.plan.json",
        "example-L4.best.plan.json",
        "example-L4.execution.json",
    ]
    for name in names:
        assert str(out / name) in summary
    rep = json.loads((out / "example-L4.execution.json").read_text())
    assert rep["success"] and rep["moves_done"] == 3 and "video" not in rep
    assert "1/3 lattice plan" in progress and "execute example-L4" in progress  # the progress bar


def test_the_committed_plan_is_reused_only_when_it_checks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    task = bundled_task("default16")
    found = cached_plan(task)
    assert found is not None and found[1] == CACHED_PLANS["default16"]
    assert found[0].moves == load_plan(CACHED_PLANS["default16"]).moves
    bad = tmp_path / "bad.plan.json"
    # a plan that stops short of the target is not reused
    write_json_atomic(bad, plan_to_dict(Plan("default16", found[0].moves[:-1])))
    monkeypatch.setitem(CACHED_PLANS, "default16", bad)
    assert cached_plan(task) is None
    # nor one for another task
    write_json_atomic(bad, plan_to_dict(Plan("station16", found[0].moves)))
    assert cached_plan(task) is None
    assert cached_plan(bundled_task("example-L4")) is None


def test_demo_bad_task_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--task", "no-such-task", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("recon: error: ") and "no-such-task" in err[0]
    assert not (tmp_path / "d").exists()

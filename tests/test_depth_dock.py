"""Depth-based docking in SAPIEN: the correction docks within tolerance where the prior does not."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from maniskill_recon.bench.depth_docking import summarise
from maniskill_recon.cli import main


def _episode(pos_mm: float, ang_deg: float, looks: list[dict] | None = None) -> dict:
    return dict(
        looks=looks or [],
        dock_pos_error_mm=pos_mm,
        dock_angle_error_deg=ang_deg,
        within_tolerance=pos_mm <= 2.0 and ang_deg <= 0.5,
        latchable=pos_mm < 0.5 and ang_deg < 2.0,
    )


def test_summary_counts_docks_within_tolerance_and_flagged_looks() -> None:
    good = dict(ok=True, est_pos_error_mm=0.4, est_angle_error_deg=0.1)
    flagged = dict(ok=False, est_pos_error_mm=9.0, est_angle_error_deg=2.0)
    trials = [
        dict(seed=1, open=_episode(9.0, 0.7), corrected=_episode(0.3, 0.1, [flagged, good])),
        dict(seed=2, open=_episode(1.5, 0.2), corrected=_episode(2.5, 0.1, [good, flagged])),
    ]
    open_row, corrected = summarise(trials)
    assert (open_row["within_tolerance"], open_row["success_rate"]) == (1, 0.5)
    assert open_row["est_pos_error_mm_median"] is None and open_row["estimates_flagged"] is None
    assert (corrected["within_tolerance"], corrected["latchable"], corrected["estimates_flagged"]) == (
        1,
        1,
        2,
    )
    # the last look of each trial, only the trusted ones
    assert corrected["est_pos_error_mm_max"] == pytest.approx(0.4)
    assert corrected["dock_pos_error_mm_max"] == pytest.approx(2.5)


def test_trials_resume_from_the_partial_file_of_the_same_settings(tmp_path: Path) -> None:
    """A finished trial in the partial file is not run again (no simulator is built for it)."""
    import json

    from maniskill_recon.bench.depth_docking import run_trials

    key = {"config": {"looks": 2}, "camera": {"width": 64}}
    saved = dict(seed=7, open=_episode(9.0, 0.7), corrected=_episode(0.3, 0.1))
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps(dict(key=key, trials=[saved])))
    assert run_trials(None, None, [7], partial, key, progress=False) == [saved]


@pytest.mark.parametrize("flag, value", [("--trials", "0"), ("--calib-error-mm", "-1"), ("--looks", "x")])
def test_bad_option_values_are_refused_in_one_line(
    flag: str, value: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "depth-docking", flag, value, "--out-dir", str(tmp_path)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("recon: error:") and value in err and err.count("\n") == 1


def test_out_of_range_approach_is_a_one_line_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["bench", "depth-docking", "--approach-mm", "500", "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "approach_m must be in" in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())


def test_one_trial_docks_with_the_correction_and_not_without() -> None:
    """One trial, 96 px, one look: the prior 1 cm / 2 deg off misses the docking tolerance (2 mm /
    0.5 deg), the depth correction meets it; with no calibration error the open-loop dock meets
    it too (the positive control of the open loop's failure), and with the camera's mount 5 mm off
    the corrected dock misses it (the positive control of the correction's success)."""
    pytest.importorskip("open3d")
    from maniskill_recon.model import Move
    from maniskill_recon.perception import DepthNoise
    from maniskill_recon.sim.depth_dock import DepthDockExperiment, DockConfig, FootCamera

    # default16's first carry (the best plan's first move), given to skip the planner
    move = Move(module=1, onto=0, face=3, faces=("+x", "+y", "-x", "-y", "+z", "-z"))
    ex = DepthDockExperiment(move=move, camera=FootCamera(width=96, height=96))
    try:
        cfg = DockConfig(noise=DepthNoise(1e-3, 0.02), looks=1)
        corrected = ex.run(cfg, 1, correct=True)
        open_loop = ex.run(cfg, 1, correct=False)
        exact = ex.run(DockConfig(calib_pos_m=0.0, calib_rot_rad=0.0), 1, correct=False)
        # the camera's mount 5 mm off: the correction inherits it (the positive control of its success)
        biased = ex.run(DockConfig(mount_pos_m=0.005, noise=DepthNoise(1e-3, 0.02), looks=1), 1, correct=True)
    finally:
        ex.close()
    (look,) = corrected["looks"]
    assert look["ok"], look["reason"]
    assert look["est_pos_error_mm"] < 2.0 and look["est_angle_error_deg"] < 0.5
    assert 40.0 < look["height_mm"] < 70.0  # the last approach: 5 cm out, give or take the prior
    assert corrected["within_tolerance"] and corrected["dock_pos_error_mm"] < 2.0
    assert not open_loop["within_tolerance"] and open_loop["dock_pos_error_mm"] > 4.0
    assert exact["within_tolerance"] and exact["dock_pos_error_mm"] < 0.1
    assert biased["looks"][0]["ok"] and not biased["within_tolerance"] and biased["dock_pos_error_mm"] > 3.0
    assert math.isfinite(open_loop["dock_angle_error_deg"])

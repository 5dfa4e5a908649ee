"""``recon figures``: Fig. 10-12 written as PNG files from the task, the motion planner and an
execution's recorded states."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.cli import main
from maniskill_recon.model.files import load_plan
from maniskill_recon.render import figures
from tests.conftest import SPACECRAFT
from tests.test_video import synthetic_run

PLAN = SPACECRAFT / "example-L4.plan.json"


def _png(path: Path) -> np.ndarray:
    import imageio.v2 as imageio

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return imageio.imread(path)


def test_the_handling_path_has_its_three_phases_in_order() -> None:
    task = bundled_task("example-L4")
    c = figures.handling_curves(task, load_plan(PLAN))
    phase = c["phase"]
    assert phase[0] == 0 and phase[-1] == 2 and (np.diff(phase) >= 0).all() and set(phase) == {0, 1, 2}
    # foot_b starts on the grasp face (P0), ends docked (P3), passes P1 and P2 at the phase changes
    assert np.linalg.norm(c["foot"][0] - c["keys"][0]) < 1e-3
    assert np.linalg.norm(c["foot"][-1] - c["keys"][3]) < 1e-3
    assert np.linalg.norm(c["foot"][np.argmax(phase == 1)] - c["keys"][1]) < 0.02
    assert np.linalg.norm(c["foot"][np.argmax(phase == 2)] - c["keys"][2]) < 0.02
    assert c["q"].shape == (len(c["t"]), 5) and np.ptp(c["q"], axis=0).max() > 0.5


def test_fig10_and_fig11_are_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["figures", "--task", "example-L4", "--plan", str(PLAN), "--out", str(tmp_path)]
    assert main([*args, "--only", "fig10,fig11"]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(tmp_path / figures.NAMES["fig10"]), str(tmp_path / figures.NAMES["fig11"])]
    for p in printed:
        img = _png(Path(p))
        assert img.shape[0] > 300 and img.shape[1] > 600 and img[..., :3].std() > 10
    made = sorted(figures.NAMES[f] for f in ("fig10", "fig11"))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*made, figures.PROVENANCE_FILE])
    prov = json.loads((tmp_path / figures.PROVENANCE_FILE).read_text())
    assert prov["files"] == made and prov["task"] == "example-L4" and prov["provenance"]["commit"]
    # another figure later at the same commit keeps the earlier ones listed (what bench all checks)
    assert main([*args, "--only", "fig11"]) == 0
    assert json.loads((tmp_path / figures.PROVENANCE_FILE).read_text())["files"] == made


def test_fig12_tiles_the_recorded_move_ends(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Fig. 12 from the states an execution records (here a synthetic run: the tiling, not the
    physics, is under test; the execution itself is tested in test_execute / test_video)."""
    from maniskill_recon.sim import execute

    run = synthetic_run(seconds=6.0)

    def fake_execute(task, plan, progress=False, recorder=None):  # noqa: ANN001, ANN202
        recorder.samples.extend(run.samples)
        return dict(
            success=True,
            reason=None,
            moves_done=2,
            moves_total=3,
            totals=dict(walking_steps=1, sim_time_s=6.0),
        )

    monkeypatch.setattr(execute, "execute_plan", fake_execute)
    assert figures.move_ends(run.samples) == [0, 29, 60]  # the start, the last sample of moves 0 and 1
    task = bundled_task("example-L4")
    path = figures.fig12(task, load_plan(PLAN), tmp_path)
    assert path.name == figures.NAMES["fig12"] and _png(path).shape[1] > 600


def test_unknown_figure_is_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["figures", "--only", "fig10,fig99", "--out", str(tmp_path)]) == 2
    assert "fig99" in capsys.readouterr().err and not any(tmp_path.iterdir())
    other = tmp_path / "other.plan.json"
    other.write_text(PLAN.read_text().replace('"example-L4"', '"default16"'))
    assert (
        main(
            [
                "figures",
                "--task",
                "example-L4",
                "--plan",
                str(other),
                "--only",
                "fig11",
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )


def test_the_results_page_shows_the_paper_figures_first(tmp_path: Path) -> None:
    from maniskill_recon.bench.results_page import PAPER_FIGURES, find_figures

    (tmp_path / "figures").mkdir()
    (tmp_path / "a_plot.png").write_bytes(b"")
    for name in (figures.NAMES["fig12"], figures.NAMES["fig10"]):
        (tmp_path / "figures" / name).write_bytes(b"")
    found = [p.name for p in find_figures(tmp_path)]
    assert found == [figures.NAMES["fig10"], figures.NAMES["fig12"], "a_plot.png"]
    assert set(figures.NAMES.values()) == set(PAPER_FIGURES)


def test_the_commit_is_read_before_any_figure_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Figures in the checkout are tracked files: a commit read after writing them says "+dirty"."""
    import maniskill_recon.bench.provenance as prov_mod

    seen = []

    def fake(argv):  # noqa: ANN001, ANN202
        seen.append(sorted(p.name for p in tmp_path.iterdir()))
        return {"commit": "abc", "command": "recon figures", "machine": "m", "date": "d"}

    monkeypatch.setattr(prov_mod, "provenance", fake)
    args = ["figures", "--task", "example-L4", "--plan", str(PLAN), "--out", str(tmp_path)]
    assert main([*args, "--only", "fig10"]) == 0
    assert seen == [[]]

"""``recon demos``: ManiSkill-format demonstrations of the scripted solutions, resumable by chunk,
and its bad-input errors."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import h5py
import pytest

from maniskill_recon.cli import main

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2


def test_generate_writes_maniskill_trajectories_and_resumes(tmp_path: Path) -> None:
    from maniskill_recon.sim.demos import generate_demos

    out = tmp_path / "walk"
    first = generate_demos("SpacecraftWalkStep-v1", 1, out, task="tee8", chunk=1, progress=False)
    assert first["recorded_now"] == 1
    second = generate_demos("SpacecraftWalkStep-v1", 2, out, task="tee8", chunk=1, progress=False)
    assert second["recorded_now"] == 1  # the first chunk was complete: only seed 1 is new
    assert second["kept"] == 2 and second["failed"] == 0
    meta = json.loads(Path(second["trajectory"]).with_suffix(".json").read_text())
    assert meta["env_info"]["env_id"] == "maniskill_recon:SpacecraftWalkStep-v1"
    assert meta["env_info"]["env_kwargs"] == dict(
        sim_backend="physx_cpu",
        obs_mode="state",
        control_mode="pd_joint_pos",
        render_backend="cpu",
        task="tee8",
    )
    assert all(ep["success"] for ep in meta["episodes"]) and len(meta["episodes"]) == second["kept"]
    with h5py.File(second["trajectory"]) as f:
        lengths = [len(f[f"traj_{i}/actions"]) for i in range(second["kept"])]
        assert all(n > 10 for n in lengths) and f["traj_0/actions"].shape[1] == 5
    assert not list(out.glob(".chunk-*"))  # no temporary folder left behind


def test_cli_generates_a_handling_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        ["demos", "generate", "--env", "SpacecraftHandling-v1", "--count", "1", "--out", str(tmp_path)]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and summary["kept"] == 1 and Path(summary["trajectory"]).exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["demos", "generate", "--count", "0", "--out", "x"],
            "--count, --chunk and --workers must be at least 1",
        ),
        (["demos", "generate", "--count", "2"], "needs --out"),
        (["demos", "bench", "--task", "{bad json"], "not valid JSON"),
        (["demos", "bench", "--task", '{"random": 1}'], "at least 2 modules"),
        (["demos", "bench", "--env", "PickCube-v1"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture
) -> None:
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1


def test_a_scripted_solution_that_stops_short_counts_as_failed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The positive control of the published success rate: an episode whose scripted actions do not
    reach the goal is counted as failed and not kept."""
    from maniskill_recon.sim.demos import generate_demos
    from maniskill_recon.sim.walk_env import SpacecraftWalkStepEnv

    full = SpacecraftWalkStepEnv.scripted_actions
    monkeypatch.setattr(SpacecraftWalkStepEnv, "scripted_actions", lambda self: list(full(self))[:2])
    got = generate_demos("SpacecraftWalkStep-v1", 1, tmp_path / "short", task="tee8", chunk=1, progress=False)
    assert got["failed"] == 1 and got["kept"] == 0 and got["success_rate"] == 0.0

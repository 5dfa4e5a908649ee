"""``scripts/device_check.py`` in its CPU mode (``--device cpu --small``), its refusal without CUDA,
and a positive control of its planning-env comparison."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("device_check", ROOT / "scripts" / "device_check.py")
device_check = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(device_check)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_cpu_small_mode_runs_every_check_and_passes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "dc.json"
    assert device_check.main(["--device", "cpu", "--small", "--json", str(out)]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert len(lines) == 6 and all(ln.startswith("[ok]") for ln in lines)
    data = json.loads(out.read_text())
    assert data["failed"] == [] and data["planning_64"]["mismatches"] == []
    assert data["planning_64"]["resets"] == 64  # every env ended once and was re-synchronised
    h = data["handling_1"]
    assert (
        h["successes"] == 1
        and h["cpu_reruns"][0]["step_diff"] == 0
        and h["cpu_reruns"][0]["pos_diff_mm"] == 0.0
    )


def test_copy_state_makes_two_differently_seeded_envs_equal() -> None:
    from maniskill_recon.assets import default_task
    from maniskill_recon.envs import BatchedSpacecraftReconfigEnv, ScrambleSource

    a, b = (
        BatchedSpacecraftReconfigEnv(8, ScrambleSource(default_task(), 4, 8), full_mask=False, seed=s)
        for s in (1, 2)
    )
    a.reset(seed=1)
    b.reset(seed=2)
    assert not torch.equal(a.cells, b.cells) and not torch.equal(a.move_masks(), b.move_masks())
    device_check.copy_state(a, b)
    assert torch.equal(a.cells, b.cells) and torch.equal(a.move_masks(), b.move_masks())


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_without_cuda_the_gpu_mode_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert device_check.main([]) == 2
    err = capsys.readouterr().err.strip()
    assert "no CUDA device" in err and len(err.splitlines()) == 1


def test_a_bad_device_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert device_check.main(["--device", "tpu"]) == 2
    assert "--device must be cpu or cuda" in capsys.readouterr().err

"""The merged demonstration file survives ManiSkill's ``replay_trajectory`` without a control-mode
conversion: the replay's output is named after its input, and the merged name cannot be its own
replay's output (the name the merged file had before could, and then the replay clashed)."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2

#: The merged file's name before the fix: what a replay in the recorded modes writes.
OLD_NAME = "trajectory.state.pd_joint_pos.physx_cpu.h5"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _replay(traj: Path) -> None:
    """ManiSkill's replay tool on ``traj``, in the recorded modes (no ``-c``), saving its output."""
    from mani_skill.trajectory import replay_trajectory

    replay_trajectory.main(
        replay_trajectory.parse_args(["--traj-path", str(traj), "--save-traj", "-o", "state"])
    )


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-episode dataset of the walking step (the cheapest task)."""
    from maniskill_recon.sim.demos import generate_demos

    out = tmp_path_factory.mktemp("demos")
    summary = generate_demos("SpacecraftWalkStep-v1", 1, out, task="tee8", chunk=1, progress=False)
    return Path(summary["trajectory"])


def test_the_naming_rule_is_maniskills() -> None:
    from maniskill_recon.sim.demos import MERGED_TRAJECTORY, replay_output_path

    folder = Path("/x/demos")
    modes = ("state", "pd_joint_pos", "physx_cpu")
    assert replay_output_path(folder / OLD_NAME, *modes) == folder / OLD_NAME  # the clash
    for proc in (None, 0, 3):
        assert replay_output_path(folder / MERGED_TRAJECTORY, *modes, proc=proc) != folder / MERGED_TRAJECTORY
    converted = replay_output_path(folder / MERGED_TRAJECTORY, "rgb", "pd_joint_delta_pos", proc=1)
    assert converted == folder / "trajectory.rgb.pd_joint_delta_pos.physx_cpu.1.h5"


def test_a_replay_of_the_merged_file_leaves_it_and_writes_beside_it(demos: Path, tmp_path: Path) -> None:
    from maniskill_recon.sim.demos import MERGED_TRAJECTORY, replay_output_path

    traj = tmp_path / demos.name
    shutil.copy(demos, traj)
    shutil.copy(demos.with_suffix(".json"), traj.with_suffix(".json"))
    assert traj.name == MERGED_TRAJECTORY
    before = (_sha(traj), _sha(traj.with_suffix(".json")))
    _replay(traj)
    out = replay_output_path(traj, "state", "pd_joint_pos", "physx_cpu")
    assert out != traj and out.exists() and out.with_suffix(".json").exists()
    assert (_sha(traj), _sha(traj.with_suffix(".json"))) == before  # the input is untouched
    assert sorted(p.name for p in tmp_path.glob("*.h5")) == sorted([traj.name, out.name])
    with h5py.File(traj) as a, h5py.File(out) as b:  # the replay is a replay of it
        np.testing.assert_array_equal(b["traj_0/actions"][:], a["traj_0/actions"][:])


def test_the_old_name_was_its_own_replay_output(demos: Path, tmp_path: Path) -> None:
    """The negative control: a replay of the file under the old name clashes with its input (one
    process: HDF5 refuses to truncate the open input; ``-n 2`` would overwrite it)."""
    traj = tmp_path / OLD_NAME
    shutil.copy(demos, traj)
    shutil.copy(demos.with_suffix(".json"), traj.with_suffix(".json"))
    with pytest.raises(OSError, match="unable to truncate a file which is already open"):
        _replay(traj)

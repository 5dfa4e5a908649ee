"""A task's clip: one randomised episode played by its scripted controller and filmed."""

from __future__ import annotations

import imageio.v2 as imageio

from maniskill_recon.cli import main
from maniskill_recon.render.overlay import overlay_lines
from maniskill_recon.render.recorder import Context
from maniskill_recon.render.task_clip import task_clip
from maniskill_recon.render.video import playback


def test_walk_step_clip_plays_the_scripted_episode(tmp_path) -> None:
    out = tmp_path / "walk.mp4"
    info = task_clip("SpacecraftWalkStep-v1", 0, out, max_seconds=2.0, env_kwargs={"task": "example-L4"})
    assert info.success and info.steps > 10
    assert info.video.complete and info.video.path == str(out)
    # every control step was recorded (plus the start and the final state): 2 s of video at most
    assert info.video.frames == len(
        playback([i / 20 for i in range(info.steps + 1)], max_seconds=2.0).indices
    )
    assert 1 < info.video.frames <= 2 * info.video.fps
    reader = imageio.get_reader(out)
    assert reader.count_frames() == info.video.frames
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_overlay_of_a_single_episode_names_no_plan() -> None:
    lines = overlay_lines(Context(phase="walk"), 1.0, 4.0, "example-L4")
    assert lines[0] == "example-L4: one episode" and lines[1].startswith("walking")
    planned = overlay_lines(Context(moves_total=3), 0.0, 4.0, "example-L4")
    assert planned[0] == "example-L4: before move 1/3"


def test_clip_needs_an_output(capsys) -> None:
    assert main(["demos", "clip", "--env", "SpacecraftWalkStep-v1"]) != 0
    assert capsys.readouterr().err.strip().endswith("demos clip needs --out FILE.mp4")

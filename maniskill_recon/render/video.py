"""The video of an execution: one fixed camera, a constant speed-up, a frame only where the
playback needs one.

The playback runs at :data:`FPS` frames per second and ``speedup`` simulated seconds per second:
at least :data:`MIN_SPEEDUP`, and more where the run would otherwise play longer than
``max_seconds``. Frame ``j`` shows the last recorded state at or before ``j * speedup / FPS``
simulated seconds, so a run of ``S`` simulated seconds has ``floor(S * FPS / speedup) + 1`` frames
and each is rendered once. The camera is fitted once to every rendered state (the union of the
structure's, the arm's and the ghost's poses over the run): no cuts, nothing leaves the picture.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maniskill_recon.render.camera import best_side, fit_camera
from maniskill_recon.render.overlay import draw_overlay, overlay_lines
from maniskill_recon.render.recorder import Recorder, Sample

FPS = 20
#: Short runs play at this speed-up at least (a carry is half a minute of simulated time).
MIN_SPEEDUP = 4.0
#: Longest playback by default: the video then speeds up (default16 plays under 2 minutes).
MAX_SECONDS = 110.0
WIDTH, HEIGHT = 800, 600


@dataclass(frozen=True)
class Playback:
    """Which recorded samples the frames show."""

    fps: int
    speedup: float
    indices: list[int]  # sample index of every frame

    @property
    def seconds(self) -> float:
        return len(self.indices) / self.fps


def playback(
    times: np.ndarray, fps: int = FPS, max_seconds: float = MAX_SECONDS, min_speedup: float = MIN_SPEEDUP
) -> Playback:
    """The frames of a run whose samples were taken at simulated ``times`` (ascending)."""
    times = np.asarray(times, dtype=float)
    if times.size == 0:
        return Playback(fps, min_speedup, [])
    if fps < 1 or max_seconds <= 0 or min_speedup <= 0:
        raise ValueError("fps, max_seconds and min_speedup must be positive")
    total = float(times[-1])
    # one frame less than max_seconds worth, so that floor(...) + 1 frames fit in it
    speedup = max(min_speedup, total / max(max_seconds - 1.0 / fps, 1.0 / fps))
    at = np.arange(math.floor(total * fps / speedup + 1e-9) + 1) * (speedup / fps)
    indices = np.searchsorted(times, at + 1e-9, side="right") - 1
    return Playback(fps, speedup, np.clip(indices, 0, len(times) - 1).tolist())


def run_camera(samples: list[Sample], fov_y: float, aspect: float) -> np.ndarray:
    """The one camera pose of a video showing ``samples``: fitted to every point they show, from
    the side where those fill the picture best."""
    pts = np.vstack([s.points() for s in samples])
    return fit_camera(pts, fov_y, aspect, best_side(pts, fov_y, aspect))


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`write_video` wrote (``camera``: the one camera pose, 4x4 world)."""

    path: str
    frames: int
    seconds: float
    speedup: float
    fps: int
    complete: bool  # False: stopped (Ctrl-C) while rendering; the file plays up to there
    camera: list[list[float]]


def write_video(
    path: str | os.PathLike[str],
    recorder: Recorder,
    walking: str = "physical",
    max_seconds: float = MAX_SECONDS,
    size: tuple[int, int] = (WIDTH, HEIGHT),
    progress: bool = False,
) -> VideoInfo:
    """Render the run ``recorder`` kept into an mp4 at ``path`` (written next to it and renamed:
    no half-written file is left; a Ctrl-C while rendering closes it with the frames done)."""
    import imageio.v2 as imageio

    from maniskill_recon.render.scene import SceneRenderer

    samples = recorder.samples
    if not samples:
        raise ValueError("nothing was recorded: no video to write")
    plan = playback(np.array([s.t for s in samples]), max_seconds=max_seconds)
    shown = [samples[i] for i in plan.indices]
    renderer = SceneRenderer(recorder.task, *size)
    camera = run_camera(shown, renderer.fov_y, size[0] / size[1])
    renderer.set_camera(camera)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=p.suffix or ".mp4", dir=p.parent)
    os.close(fd)
    done, complete = 0, True
    try:
        writer = imageio.get_writer(
            tmp, format="FFMPEG", mode="I", fps=plan.fps, codec="libx264", quality=7, macro_block_size=1,
            ffmpeg_log_level="error", output_params=["-pix_fmt", "yuv420p"],
        )  # fmt: skip
        try:
            bar = tqdm(shown, desc=f"render {p.name}", unit="frame", disable=not progress)
            for s in bar:
                renderer.show_sample(s)
                lines = overlay_lines(s.context, s.t, plan.speedup, recorder.task.name, walking)
                writer.append_data(draw_overlay(renderer.picture(), lines, renderer.colors))
                done += 1
        except KeyboardInterrupt:
            complete = False
        finally:
            writer.close()
        if done == 0:
            raise KeyboardInterrupt
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a video is for sharing
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return VideoInfo(str(p), done, done / plan.fps, plan.speedup, plan.fps, complete, camera.tolist())

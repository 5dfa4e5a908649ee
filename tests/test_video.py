"""The execution video: frames at the playback rate, one camera for the whole run, an overlay that
follows the moves, module types in distinct colours; a time limit or Ctrl-C leaves a playable file."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from maniskill_recon.assets import bundled_task
from maniskill_recon.model.files import load_plan
from maniskill_recon.motion.handling import L, pose_matrix
from maniskill_recon.render.camera import fit_camera, project
from maniskill_recon.render.overlay import draw_overlay, overlay_lines
from maniskill_recon.render.palette import TYPE_COLORS, palette
from maniskill_recon.render.recorder import Context, Recorder, Sample
from maniskill_recon.render.video import FPS, MAX_SECONDS, MIN_SPEEDUP, playback
from tests.conftest import SPACECRAFT


def synthetic_run(seconds: float = 30.0, dt: float = 0.1) -> Recorder:
    """A recorder of example-L4 filled without physics: the arm on top of module 0 swinging its
    joints, move 0 for the first half, move 1 for the second."""
    task = bundled_task("example-L4")
    cfg = task.initial
    rec = Recorder(task)
    structure = {m: pose_matrix(c, o) for m, c, o in zip(cfg.ids, cfg.cells, cfg.orientations, strict=True)}
    root = pose_matrix(cfg.cells[0], 0)
    root[:3, 3] += (0.0, 0.0, L / 2)
    n = int(seconds / dt) + 1
    for k in range(n):
        t = k * dt
        move = 0 if t < seconds / 2 else 1
        ctx = Context(move, 3, cfg.ids[move + 1], cfg.types[move + 1], (0, 0, 1 + move), move, move, "carry")
        q = np.array([0.5 * math.sin(t / 4), 0.4, 1.2 + 0.3 * math.sin(t / 3), 0.6, 0.0])
        rec.samples.append(Sample(t, root, q, np.eye(4), structure, None, ctx))
    rec.t = rec.samples[-1].t
    return rec


def read_frames(path: Path) -> list[np.ndarray]:
    """Every frame of an mp4, decoded by imageio's ffmpeg (the file plays)."""
    import imageio.v2 as imageio

    with imageio.get_reader(str(path), format="FFMPEG") as reader:
        return list(reader.iter_data())


def test_the_frame_count_follows_the_playback_rate() -> None:
    times = np.arange(0.0, 100.0 + 1e-9, 0.1)
    pb = playback(times)
    assert pb.speedup == MIN_SPEEDUP and len(pb.indices) == math.floor(100.0 * FPS / MIN_SPEEDUP) + 1
    # frame j shows the state at j * speedup / fps simulated seconds
    j = 37
    assert times[pb.indices[j]] == pytest.approx(j * pb.speedup / FPS, abs=1e-9)
    # a long run (default16: about 2,040 s simulated) speeds up to fit the longest playback
    times = np.arange(0.0, 2040.0, 0.1)
    long = playback(times)
    assert long.speedup > 17.0 and long.seconds <= MAX_SECONDS
    assert len(long.indices) == math.floor(times[-1] * FPS / long.speedup + 1e-9) + 1
    assert playback(np.array([])).indices == []


def test_the_fixed_camera_keeps_every_point_in_the_picture() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(400, 3)) * (3.0, 1.0, 0.5) + (5.0, -2.0, 1.0)
    fov, w, h = 0.9, 640, 480
    pose = fit_camera(pts, fov, w / h)
    px = project(pose, pts, fov, w, h)
    assert np.isfinite(px).all()
    assert (px[:, 0] >= 0).all() and (px[:, 0] <= w).all() and (px[:, 1] >= 0).all() and (px[:, 1] <= h).all()
    # and it is not needlessly far: some point comes near the border of the picture
    margin = np.minimum.reduce([px[:, 0], w - px[:, 0], px[:, 1], h - px[:, 1]])
    assert margin.min() < 0.1 * h
    # a point outside the fitted set can fall outside the picture (the check above can fail)
    far = project(pose, pts.mean(axis=0, keepdims=True) + (0.0, 0.0, 40.0), fov, w, h)
    assert not (0 <= far[0, 1] <= h)


def test_the_overlay_follows_the_move() -> None:
    rec = synthetic_run()
    first, second = rec.samples[0], rec.samples[-1]
    a = overlay_lines(first.context, first.t, 4.0, "example-L4")
    b = overlay_lines(second.context, second.t, 4.0, "example-L4")
    assert a[0] == "move 1/3: module 1 (power) -> (0,0,1)" and b[0].startswith("move 2/3: module 2 ")
    assert "carries 0" in a[1] and "carries 1" in b[1] and "4.0x real time" in a[2]
    frame = np.zeros((240, 320, 3), dtype=np.uint8)
    legend = palette(rec.task.initial.types)
    img_a, img_b = draw_overlay(frame, a, legend), draw_overlay(frame, b, legend)
    assert not np.array_equal(img_a, img_b)
    assert np.array_equal(img_a, draw_overlay(frame, a, legend))  # the same text draws the same


def test_module_types_have_distinct_colours() -> None:
    colors = list(TYPE_COLORS.values())
    assert len(set(colors)) == len(colors)
    mixed = palette(["power", "alien", "camera", "zeta"])
    assert len(set(mixed.values())) == 4 and mixed["power"] == TYPE_COLORS["power"]


def _mean_colour(img: np.ndarray, background: np.ndarray) -> np.ndarray:
    lit = np.abs(img.astype(int) - background).sum(axis=2) > 30
    assert lit.sum() > 200, "the module is in the picture"
    return img[lit].mean(axis=0)


def test_rendered_modules_differ_by_type_and_the_camera_stays() -> None:
    """One module of each type of example-L4 rendered alone: the mean colours differ; a video of
    the synthetic run sets its camera once, and consecutive frames differ far less than two
    camera poses would."""
    from maniskill_recon.render.scene import SceneRenderer

    task = bundled_task("example-L4")
    cfg = task.initial
    r = SceneRenderer(task, 160, 120)
    r.set_camera(fit_camera(np.array([[-0.5, -0.5, -0.5], [0.5, 0.5, 0.5]]), r.fov_y, 4 / 3))
    r.show({})
    background = r.picture()[0, 0].astype(int)
    means = {}
    for mid, mtype in zip(cfg.ids, cfg.types, strict=True):
        r.show({mid: np.eye(4)})
        means.setdefault(mtype, _mean_colour(r.picture(), background))
    assert len(means) >= 3
    keys = sorted(means)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            assert np.abs(means[a] - means[b]).max() > 20, (a, b, means[a], means[b])


def test_a_video_has_one_camera_and_plays(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from maniskill_recon.render import scene, video

    poses: list[np.ndarray] = []
    real = scene.SceneRenderer.set_camera
    monkeypatch.setattr(scene.SceneRenderer, "set_camera", lambda self, p: (poses.append(p), real(self, p)))
    rec = synthetic_run(seconds=4.0)
    info = video.write_video(tmp_path / "v.mp4", rec, size=(160, 120))
    assert len(poses) == 1 and np.allclose(info.camera, poses[0])
    assert info.frames == len(playback(np.array([s.t for s in rec.samples])).indices) == 21
    frames = read_frames(tmp_path / "v.mp4")
    assert len(frames) == info.frames and frames[0].shape == (120, 160, 3)
    # no cuts: the arm moves a little between frames; another viewpoint changes the picture more
    steps = [np.abs(a.astype(int) - b).mean() for a, b in zip(frames[:-1], frames[1:], strict=True)]
    r = scene.SceneRenderer(rec.task, 160, 120)
    r.set_camera(poses[0])
    r.show_sample(rec.samples[0])
    here = r.picture()
    moved = np.array(poses[0])
    moved[:3, 3] += moved[:3, 1] * 1.5  # the camera 1.5 m to its left
    r.set_camera(moved)
    cut = np.abs(r.picture().astype(int) - here).mean()
    assert max(steps) < cut / 2, (max(steps), cut)


def test_ctrl_c_while_rendering_closes_a_playable_partial_video(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from maniskill_recon.render import scene, video

    real, calls = scene.SceneRenderer.picture, []

    def interrupted(self):  # noqa: ANN001, ANN202
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(scene.SceneRenderer, "picture", interrupted)
    info = video.write_video(tmp_path / "v.mp4", synthetic_run(), size=(160, 120))
    assert not info.complete and info.frames == 5
    assert len(read_frames(tmp_path / "v.mp4")) == 5
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]  # no temporary file left


def test_a_time_limit_gives_a_partial_report_and_a_playable_video(tmp_path: Path) -> None:
    from maniskill_recon.cli import main

    task, plan = SPACECRAFT / "example-L4.task.json", SPACECRAFT / "example-L4.plan.json"
    report, mp4 = tmp_path / "r.json", tmp_path / "v.mp4"
    args = ["execute", str(task), str(plan), "--video", str(mp4), "--report", str(report)]
    assert main([*args, "--time-limit", "2", "--walking", "kinematic", "--video-seconds", "2"]) == 1
    rep = json.loads(report.read_text())
    assert rep["format"] == "recon-execution/1" and not rep["success"]
    assert rep["reason"].startswith("time limit: 2 s reached") and rep["moves_done"] < rep["moves_total"]
    frames = read_frames(mp4)
    assert len(frames) == rep["video"]["frames"] > 0 and rep["video"]["complete"]
    # the video covers what was simulated up to the stop, at its speed-up
    assert rep["video"]["seconds"] == pytest.approx(len(frames) / FPS) and rep["video"]["seconds"] <= 2.0
    assert rep["video"]["speedup"] >= rep["totals"]["sim_time_s"] / 2.0
    assert len(load_plan(plan).moves) == rep["moves_total"]


def test_the_recorder_keeps_the_context_of_each_sample() -> None:
    rec = synthetic_run(seconds=2.0)
    rec.finish()
    last = rec.samples[-1]
    assert last.context.phase == "done" and last.t == rec.t
    moved = replace(rec.samples[0], carried=(2, pose_matrix((5, 5, 5), 0)))
    assert np.allclose(moved.module_poses()[2][:3, 3], np.array([5, 5, 5]) * L)
    assert np.allclose(rec.samples[0].ghost()[:3, 3], (0.0, 0.0, L))


def test_recorded_states_round_trip_through_a_file(tmp_path: Path) -> None:
    from maniskill_recon.model.errors import ReconError
    from maniskill_recon.render.recorder import load_samples, save_samples

    rec = synthetic_run(seconds=3.0)
    rec.samples[5] = replace(rec.samples[5], carried=(2, pose_matrix((1, 2, 3), 0)))
    rec.finish()
    save_samples(tmp_path / "s.npz", rec.task, rec.samples)
    back = load_samples(tmp_path / "s.npz", rec.task)
    assert len(back) == len(rec.samples) and [s.context for s in back] == [s.context for s in rec.samples]
    for a, b in zip(rec.samples, back, strict=True):
        assert a.t == b.t and np.array_equal(a.q, b.q) and np.array_equal(a.root, b.root)
        assert (a.carried is None) == (b.carried is None)
        pa, pb = a.module_poses(), b.module_poses()
        assert pa.keys() == pb.keys() and all(np.array_equal(pa[k], pb[k]) for k in pa)
    with pytest.raises(ReconError, match="states of task 'example-L4', not 'default16'"):
        load_samples(tmp_path / "s.npz", bundled_task("default16"))


def test_pictures_and_maniskill_envs_share_one_process() -> None:
    """A process holds one render device: a picture drawn before an env is made (a video, then a
    demo dataset, in one test session) must not make the env fail, nor the other way round."""
    import subprocess
    import sys

    code = (
        "from maniskill_recon.assets import bundled_task\n"
        "from maniskill_recon.render.scene import SceneRenderer\n"
        "from maniskill_recon.sim.demos import make_demo_env\n"
        "SceneRenderer(bundled_task('example-L4'), 32, 24).picture()\n"
        "make_demo_env('SpacecraftHandling-v1').close()\n"
        "SceneRenderer(bundled_task('example-L4'), 32, 24).picture()\n"
        "print('both')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("both"), out.stderr[-2000:]

"""A short clip of one randomised episode of a ManiSkill task, solved by its scripted controller.

``recon demos clip --env SpacecraftHandling-v1 --seed 3 --out clip.mp4`` makes the env as a user
would (``gym.make`` with the default task source), resets it with the seed, plays
``scripted_actions()`` in ``pd_joint_pos`` and films it with the project's video renderer
(:mod:`.video`: one fixed camera fitted to the whole episode, module types in colour with a legend,
the carry's target cell as a ghost, an overlay with the phase and the clock). The physics is the
env's own; only the picture is drawn after the run, from the states recorded every control step.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from maniskill_recon.render.recorder import Recorder
from maniskill_recon.render.video import VideoInfo, write_video

ENVS = ("SpacecraftHandling-v1", "SpacecraftWalkStep-v1")


@dataclass(frozen=True)
class ClipInfo:
    """What :func:`task_clip` played and wrote."""

    env_id: str
    seed: int
    steps: int
    success: bool
    video: VideoInfo


def task_clip(
    env_id: str,
    seed: int,
    out: str | os.PathLike[str],
    max_seconds: float = 20.0,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
) -> ClipInfo:
    """Play the scripted solution of ``env_id``'s episode ``seed`` and write its clip to ``out``."""
    if env_id not in ENVS:
        raise ValueError(f"unknown env {env_id!r} (choose from {', '.join(ENVS)})")
    import gymnasium as gym

    import maniskill_recon  # noqa: F401  (registers the envs)

    env = gym.make(env_id, obs_mode="state", control_mode="pd_joint_pos", **(env_kwargs or {}))
    try:
        env.reset(seed=seed)
        u = env.unwrapped
        recorder = Recorder(u.task, every=1)
        move = getattr(u, "setup", None)
        if move is not None:  # a carry: the overlay names the module and its target cell
            config = u.task.initial
            recorder.start_move(0, 1, config, move.move, 0)
        recorder.begin(u, "carry" if move is not None else "walk")
        steps, success = 0, False
        for action in u.scripted_actions():
            _, _, terminated, truncated, info = env.step(action)
            recorder.step(u)
            steps += 1
            success = bool(info["success"][0])
            if bool(terminated[0]) or bool(truncated[0]):
                break
        recorder.end(landed=move is None and success, carried=move is not None and success)
        recorder.finish()
    finally:
        env.close()
    walking = "none" if move is not None else "physical"
    video = write_video(out, recorder, walking, max_seconds=max_seconds, progress=progress)
    return ClipInfo(env_id, seed, steps, success, video)

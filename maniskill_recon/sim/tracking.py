"""A tracked motion of a simulated episode, measured: :func:`track` plays joint targets in a
``SpacecraftHandling-v1`` or ``SpacecraftWalkStep-v1`` episode and measures joint tracking, foot_b's
deviation from its planned path, every contact by class (:mod:`maniskill_recon.contacts`) and, on
a free bus, the momentum; :func:`motion_error` says why a tracked motion fails its move. The
episodes themselves: :mod:`maniskill_recon.sim.episodes`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import maniskill_recon.sim  # noqa: F401  (registers walker5 and the two task envs)
from maniskill_recon import contacts
from maniskill_recon.kinematics import fk_batch
from maniskill_recon.model import Configuration
from maniskill_recon.motion.arm_geometry import PLANNING_CLEARANCE_M
from maniskill_recon.motion.collision import point_segment_distance
from maniskill_recon.motion.handling import L
from maniskill_recon.render.recorder import Recorder
from maniskill_recon.sim.fast_reads import MatrixMemo, raw_pose_of

#: A tracked motion fails its move when foot_b leaves its planned path by more than the planner's
#: clearance (the margin every planned path keeps from the structure).
PATH_TOL_MM = PLANNING_CLEARANCE_M * 1e3


def module_under(config: Configuration, face: np.ndarray) -> str | None:
    """Name of the module whose face the foot frame ``face`` (4x4, world) sits on, if any."""
    cell = tuple(int(v) for v in np.round((face[:3, 3] - face[:3, 2] * (L / 2)) / L))
    n = config.occupant().get(cell)
    return None if n is None else f"module_{config.ids[n]}"


#: ``context(env) -> (carried name, carried window, feet_on)`` for :func:`step_contacts`.
Context = Callable[[Any], tuple[str | None, bool, dict[str, set[str]]]]


def track(
    env: gym.Env,
    targets: np.ndarray,
    recorder: Recorder | None,
    context: Context,
    until_success: bool = True,
) -> dict[str, Any]:
    """Send ``targets`` (``pd_joint_pos_vel`` rows) until they end (or, ``until_success``, the
    episode terminates); measure joint tracking, foot_b's deviation from its planned path (the
    forward kinematics of the targets), every contact by class and foot_b's path length; on a
    handling env whose latch closes during them, ``latch_q``: the measured joints at that step.
    ``recorder`` (optional) is told of every step (it keeps the states a video needs)."""
    u = env.unwrapped
    track = deviation = foot_path = 0.0
    tally = contacts.new_tally()
    steps = 0
    # foot_b's path in foot_a's frame: the same on a fixed structure, and on a free one the path
    # relative to the structure (foot_a is welded to it)
    planned = fk_batch(targets[:, :5].astype(float))[:, :3, 3]
    moving = np.linalg.norm(planned[1:] - planned[:-1], axis=1) > 1e-12  # the path's segments
    foot_b_in_foot_a = _FootReader(u)
    foot = foot_b_in_foot_a()
    module_at = u.module_at if u.free_bus else None
    momentum = _Momentum() if u.free_bus else None
    info: dict = {}
    first: dict[str, Any] | None = None  # the first unexpected contact, to name it in a failure
    # the joints when the latch reports it closed (the step it turns from open to closed)
    latched: bool | None = None
    latch_q: np.ndarray | None = None
    for steps, a in enumerate(targets.astype(np.float32), start=1):
        _, _, terminated, _, info = env.step(a)
        q = u.agent.robot.get_qpos()[0].numpy()
        track = max(track, float(np.abs(q - a[:5]).max()))
        if "is_grasped" in info:
            now = bool(info["is_grasped"][0])
            if now and latched is False:
                latch_q = q.astype(float)
            latched = now
        hits: list[dict[str, Any]] | None = [] if first is None else None
        contacts.add(
            tally, contacts.step_contacts(u.scene, *context(u), module_at=module_at, unexpected=hits)
        )
        if hits:
            first = dict(max(hits, key=lambda h: h["depth_mm"]), step=steps, of_steps=len(targets))
        p = foot_b_in_foot_a()
        deviation = max(deviation, _path_distance(p, planned, steps - 1, moving))
        foot_path, foot = foot_path + float(np.linalg.norm(p - foot)), p
        if momentum is not None:
            momentum.add(*u.momentum_check())
        if recorder is not None:
            recorder.step(u)
        if until_success and bool(terminated[0]):
            break
    bus = dict(
        bus_pose=u.bus_pose().to_transformation_matrix()[0].numpy().astype(float).tolist(),
        bus_twist=u.bus_twist_now().tolist(),
    )
    if momentum is not None:
        bus.update(momentum.summary())
    return dict(
        bus,
        steps=steps,
        sim_time_s=steps / u.CONTROL_FREQ,
        max_tracking_error_rad=track,
        max_path_deviation_mm=deviation * 1e3,
        contacts=tally,
        unexpected_contact_steps=contacts.unexpected_steps(tally),
        **({} if first is None else {"first_unexpected_contact": first}),
        **({} if latch_q is None else {"latch_q": latch_q}),
        foot_b_path_m=foot_path,
        joint_travel_rad=float(np.abs(np.diff(targets[:steps, :5], axis=0)).sum()),
        q_end=u.agent.robot.get_qpos()[0].numpy().astype(float),
        qd_end=u.agent.robot.get_qvel()[0].numpy().astype(float),
        info=info,
    )


class _FootReader:
    """foot_b's position in foot_a's frame now (env 0), read straight from the bodies; foot_a's
    transform is recomputed only when foot_a moved (never, on a world-fixed structure)."""

    def __init__(self, u: Any) -> None:
        self.foot_a, self.foot_b, self.matrix = u.agent.foot_a, u.agent.foot_b, MatrixMemo()

    def __call__(self) -> np.ndarray:
        a = self.matrix(raw_pose_of(self.foot_a))
        b = raw_pose_of(self.foot_b)[:3].astype(float)
        return a[:3, :3].T @ (b - a[:3, 3])


class _Momentum:
    """Total linear momentum over an episode: its drift from the first step (internal forces
    only: it should not move) against the arm's largest link momentum (``momentum_ratio``) and
    against the largest momentum of any one body but the bus (``body_momentum_ratio``: a held
    module's, in a carry, is some 30 times any link's; PhysX's float32 velocities of a body
    that heavy are what the drift of a carry is made of)."""

    def __init__(self) -> None:
        self.first: np.ndarray | None = None
        self.last = np.zeros(3)
        self.drift = self.peak = self.body_peak = 0.0

    def add(self, total: np.ndarray, peak: float, body_peak: float | None = None) -> None:
        if self.first is None:
            self.first = total
        self.last = total
        self.drift = max(self.drift, float(np.linalg.norm(total - self.first)))
        self.peak = max(self.peak, peak)
        self.body_peak = max(self.body_peak, peak if body_peak is None else body_peak)

    def summary(self) -> dict[str, Any]:
        return dict(
            momentum_first=None if self.first is None else self.first.tolist(),
            momentum_last=self.last.tolist(),
            momentum_drift=self.drift,
            peak_link_momentum=self.peak,
            momentum_ratio=self.drift / self.peak if self.peak > 0 else 0.0,
            peak_body_momentum=self.body_peak,
            body_momentum_ratio=self.drift / self.body_peak if self.body_peak > 0 else 0.0,
        )


#: Planned samples either side of the current one searched for the nearest point of the path.
PATH_WINDOW = 40


def _path_distance(p: np.ndarray, path: np.ndarray, k: int, moving: np.ndarray | None = None) -> float:
    """Distance from ``p`` to the planned polyline ``path`` (``(N, 3)``) near sample ``k``: how far
    the foot is off its path (a lag along the path is no deviation from it). ``moving``: which of
    the path's ``N - 1`` segments have a length (computed here when not given; a tracked path
    gives it once for all its steps)."""
    lo, hi = max(0, k - PATH_WINDOW), min(len(path), k + PATH_WINDOW + 1)
    a, b = path[lo : hi - 1], path[lo + 1 : hi]
    if len(a) == 0:
        return float(np.linalg.norm(p - path[k]))
    moving = np.linalg.norm(b - a, axis=1) > 1e-12 if moving is None else moving[lo : hi - 1]
    d = [np.linalg.norm(path[lo:hi] - p, axis=1).min()]
    if moving.any():
        d.append(point_segment_distance(p, a[moving], b[moving]).min())
    return float(min(d))


def motion_error(res: dict[str, Any]) -> str | None:
    """Why a tracked motion fails its move: an unexpected contact, or foot_b farther from its
    planned path than the planner's clearance."""
    if res["unexpected_contact_steps"] > 0:
        hit = {c: int(t["steps"]) for c, t in res["contacts"].items() if t["steps"]}
        out = "unexpected contact: " + ", ".join(f"contacts.{c} in {n} steps" for c, n in hit.items())
        first = res.get("first_unexpected_contact")
        if first is not None:
            out += (
                f" (first: {' / '.join(first['bodies'])}, {first['depth_mm']:.1f} mm deep, "
                f"step {first['step']} of {first['of_steps']}, at {np.round(first['point'], 3).tolist()} m)"
            )
        return out
    if res["max_path_deviation_mm"] > PATH_TOL_MM:
        return (
            f"tracking: foot_b left its planned path by {res['max_path_deviation_mm']:.1f} mm "
            f"(the planner's clearance is {PATH_TOL_MM:.0f} mm)"
        )
    return None

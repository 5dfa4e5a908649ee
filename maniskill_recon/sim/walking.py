"""Walking between carries: foothold swings, their trajectories, and the role swap.

A step lifts the free foot off its face along the normal, swings it on quintic joint trajectories
(eq. 6) and lowers it along the next face's normal onto a collision-free closed-form IK solution
there. Of all rolls and IK branches at the next face, the swing with the fewest colliding samples
(links as capsules against the cubes, and against each other) wins, then the least joint travel;
higher lifts, then via postures, are tried only while every simpler swing touches something.
After the step comes the **role swap**: walker5 is symmetric (a1 = a4, a2 = a3), so the arm seen
from its other end is again a walker5 chain; :func:`reroot` gives its joint vector.

:func:`walk` plans the steps; with a ``run`` callback (:func:`maniskill_recon.sim.execute
.execute_plan` passes one that plays a ``SpacecraftWalkStep-v1`` episode) every swing is also
simulated, and a foot that misses its foothold stops the walk.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk, ik
from maniskill_recon.model import Configuration
from maniskill_recon.motion import chain_collides, joint_positions, quintic, quintic_eval
from maniskill_recon.motion.surface_map import COLLISION_MARGIN_M, SurfaceMap
from maniskill_recon.motion.trajectory import _sample_times, cartesian_line, translated
from maniskill_recon.sim.handling_plan import L, _duration, _inv, self_collides

#: Lift heights of the free foot, tried in turn until a swing clears the structure.
LIFTS_M = (L, 2 * L, 3 * L)
#: Joint-position match required by the role swap (the reversed chain must be the same arm).
REROOT_TOL_M = 1e-6
#: Clearance preferred (not required) beyond the collision model's margin.
SWING_CLEARANCE_M = 0.03
#: Detours (A* without a step whose swing touches something) tried in one walk.
MAX_DETOURS = 4
#: Control steps holding the last target at the end of a simulated swing (the PD loop settles).
SETTLE_STEPS = 10


class WalkError(RuntimeError):
    """No collision-free step, a failed role swap, or a simulated foot that missed its foothold."""


@dataclass(frozen=True)
class Swing:
    """A free-foot motion: Cartesian lines ``("line", samples, T)`` and quintic joint segments
    ``("quintic", (a, b), T)``, in order; ``samples`` (all of them, quintics at 20 Hz) are what the
    collision model checks."""

    parts: tuple[tuple[str, Any, float], ...]
    samples: np.ndarray
    duration: float

    def targets(self, dt: float) -> np.ndarray:
        """``(N, 10)`` ``pd_joint_pos_vel`` targets at the control step ``dt``: each line re-timed
        with a quintic time scaling (at rest at both ends), each quintic evaluated exactly; then
        :data:`SETTLE_STEPS` holding the end."""
        qs, qds = [], []
        for kind, data, T in self.parts:
            if T <= 0.0:
                continue
            t = _sample_times(T, dt)[1:]
            if kind == "quintic":
                q, qd, _ = quintic_eval(quintic(data[0], data[1], T), t)
            else:
                s, sd, _ = quintic_eval(quintic(0.0, 1.0, T), t)
                u = np.linspace(0.0, 1.0, len(data))
                q = np.stack([np.interp(s, u, data[:, j]) for j in range(5)], -1)
                dq = np.gradient(data, u, axis=0)
                qd = np.stack([np.interp(s, u, dq[:, j]) for j in range(5)], -1) * sd[:, None]
            qs.append(q)
            qds.append(qd)
        end = self.samples[-1]
        q = np.concatenate([*qs, np.repeat(end[None], SETTLE_STEPS, 0)])
        qd = np.concatenate([*qds, np.zeros((SETTLE_STEPS, 5))])
        return np.hstack([q, qd])


def _world_joints(root: np.ndarray, q: np.ndarray) -> np.ndarray:
    return joint_positions(q) @ root[:3, :3].T + root[:3, 3]


def reroot(q: np.ndarray, root: np.ndarray, new_root: np.ndarray) -> np.ndarray:
    """The role swap: joint vector of the same arm rooted at its other foot, frame ``new_root``.

    ``root``: world frame of the current root foot; ``new_root``: world frame of the face the other
    foot is docked on (any roll). Raises :class:`WalkError` when no IK branch reproduces the arm's
    shape.
    """
    target = _world_joints(root, q)[::-1]
    sols = ik(_inv(new_root) @ root, q_ref=[q[-1]])
    errs = [float(np.abs(_world_joints(new_root, s) - target).max()) for s in sols]
    if not errs or min(errs) > REROOT_TOL_M:
        raise WalkError(f"re-rooting failed (joint mismatch {min(errs, default=math.inf):.2e} m)")
    return sols[int(np.argmin(errs))]


def lift(q: np.ndarray, height: float = L) -> np.ndarray:
    """Joint samples lifting foot_b (at ``fk(q)``) straight off its face by ``height`` along its
    normal, on ``q``'s IK branch; just ``q`` when the line leaves the reachable set."""
    T = fk(q)
    try:
        return cartesian_line(T, translated(T, height * T[:3, 2]), 10, q)
    except ValueError:
        return q[None]


def make_swing(
    q0: np.ndarray, q1: np.ndarray, height: float = L, via: np.ndarray | None = None, land: bool = True
) -> Swing:
    """Lift off at ``q0`` by ``height``, quintic swing (two, at rest at ``via``, when given), then
    approach ``q1`` along its face normal (``land``; otherwise end at ``q1`` itself)."""
    up = lift(q0, height)
    down = lift(q1, height)[::-1] if land else q1[None]
    knots = [up[-1], down[0]] if via is None else [up[-1], via, down[0]]
    parts: list[tuple[str, Any, float]] = [("line", up, _duration(up) if len(up) > 1 else 0.0)]
    samples = [up]
    for a, b in zip(knots[:-1], knots[1:], strict=True):
        T = _duration(np.stack([a, b]))
        parts.append(("quintic", (a, b), T))
        samples.append(quintic_eval(quintic(a, b, T), np.linspace(0.0, T, max(2, math.ceil(T * 20) + 1)))[0])
    parts.append(("line", down, _duration(down) if len(down) > 1 else 0.0))
    samples.append(down)
    return Swing(tuple(parts), np.concatenate(samples), sum(T for _, _, T in parts))


def via_points(a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Candidate rest postures between two swing ends: the arm straight out along the base normal
    (into the free cell in front of the base face, away from the structure) with either end's
    yaw and roll, then the mid posture with the pitch joints folded or stretched; a fixed set."""
    mid = (a + b) / 2
    out = [np.array([e[0], 0.0, 0.0, 0.0, e[4]]) for e in (a, b)]
    for d2 in (-0.6, -0.3, 0.0, 0.3, 0.6):
        for d3 in (-1.2, -0.6, 0.6, 1.2):
            v = mid.copy()
            v[1] += d2
            v[2] += d3
            v[3] -= d2 + d3  # keep the foot's pitch roughly where the mid posture had it
            out.append(np.clip(v, *np.asarray(JOINT_LIMITS_RAD).T))
    return out


def plan_swing(
    root: np.ndarray, q0: np.ndarray, ends: list[tuple[int, np.ndarray]], cubes: np.ndarray, land: bool
) -> tuple[int, np.ndarray, Swing]:
    """The swing from ``q0`` to one of ``ends`` (``(roll, q)``) with the fewest colliding samples,
    then the least joint travel: ``(colliding samples, q_end, swing)``."""
    options = []

    def add(q1: np.ndarray, height: float, via: np.ndarray | None = None) -> None:
        sw = make_swing(q0, q1, height, via, land)
        inner = sw.samples[1:-1]
        selfish = self_collides(inner)
        hits = int((chain_collides(root, inner, cubes) | selfish).sum())
        # tie-break: fewer samples within SWING_CLEARANCE_M more (the PD loop lags ~2 cm at the tip)
        near = int(
            (chain_collides(root, inner, cubes, COLLISION_MARGIN_M + SWING_CLEARANCE_M) | selfish).sum()
        )
        travel = float(np.abs(np.diff(sw.samples, axis=0)).sum())
        options.append((hits, near, travel, len(options), q1, sw))

    for height in LIFTS_M:
        for _, q1 in ends:
            add(q1, height)
        if min(o[0] for o in options) == 0:
            break
    if min(o[0] for o in options) > 0:  # every direct swing touches: rest at a via posture
        for *_, q1, _ in sorted(options, key=lambda o: o[:4])[:3]:
            for via in via_points(lift(q0)[-1], lift(q1)[-1] if land else q1):
                add(q1, L, via)
    hits, _, _, _, q_end, sw = min(options, key=lambda o: o[:4])
    return hits, q_end, sw


Run = Callable[[np.ndarray, np.ndarray, Swing, np.ndarray, bool], dict[str, Any]]


def new_stats(nodes: list[int]) -> dict[str, Any]:
    return dict(
        steps=0,
        nodes=list(nodes),
        time_s=0.0,
        joint_travel_rad=0.0,
        collision_samples=0,
        self_collision_samples=0,
        physics=[],
    )


def account(
    stats: dict[str, Any], root: np.ndarray, cubes: np.ndarray, swing: Swing, physics: dict[str, Any] | None
) -> None:
    """Add a swing to a walk's statistics: time, joint travel, samples of the arm model touching
    the structure (``collision_samples``) or itself (``self_collision_samples``), physics."""
    inner = swing.samples[1:-1]
    stats["time_s"] += swing.duration
    stats["joint_travel_rad"] += float(np.abs(np.diff(swing.samples, axis=0)).sum())
    stats["collision_samples"] += int(chain_collides(root, inner, cubes).sum())
    stats["self_collision_samples"] += int(self_collides(inner).sum())
    if physics is not None:
        stats["physics"].append(physics)


def walk(
    config: Configuration,
    smap: SurfaceMap,
    nodes: list[int],
    q: np.ndarray,
    root: np.ndarray,
    run: Run | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Walk the footholds ``nodes`` (``nodes[0]``: the root's face), simulating each swing with
    ``run(root, q0, swing, foothold_pose, dock)`` when given. Returns the final joint vector, the
    final root frame (the last node's canonical face frame) and the walk statistics (``steps``,
    ``nodes``, ``time_s``, ``joint_travel_rad``, ``collision_samples``, ``physics``: one dict per
    simulated swing)."""
    cubes = np.asarray(config.cells, dtype=float) * L
    path, k = list(nodes), 0
    stats = new_stats(nodes)

    def step_onto(b: int) -> tuple[int, np.ndarray, Swing] | None:
        ends = [
            (r, q_step)
            for r in range(4)
            for q_step in ik(_inv(root) @ smap.foothold(b, r))
            if not chain_collides(root, q_step, cubes)
        ]
        return plan_swing(root, q, ends, cubes, land=True) if ends else None

    detours = 0
    while k + 1 < len(path):
        a = path[k]
        # the planned step, or when its swing touches something, the best first step of a detour;
        # a detour never leads back onto the face the other foot stands on (that is no step)
        best, candidate = None, path
        avoid = {(a, path[k - 1]), (path[k - 1], a)} if k > 0 else set()
        while True:
            b = candidate[k + 1]
            got = step_onto(b)
            if got is not None and (best is None or got[0] < best[0][0]):
                best = (got, candidate)
            if (best is not None and best[0][0] == 0) or detours >= MAX_DETOURS:
                break
            detours += 1
            avoid |= {(a, b), (b, a)}
            try:
                candidate = path[:k] + smap.path(a, path[-1], avoid=avoid)
            except nx.NetworkXNoPath:
                break
        if best is None:
            raise WalkError(f"no collision-free step from surface node {a}")
        (_, q_step, sw), path = best
        account(stats, root, cubes, sw, run(root, q, sw, root @ fk(q_step), True) if run else None)
        new_root = smap.foothold(path[k + 1], 0)
        q, root = reroot(q_step, root, new_root), new_root
        stats["steps"] += 1
        k += 1
    stats["nodes"] = path
    return q, root, stats

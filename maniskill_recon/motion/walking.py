"""Walking between carries: the walks of foothold steps and the role swap.

Each step is a swing of :mod:`maniskill_recon.motion.swing_plan` (lift, quintic swing, lower;
ranked against the arm model's collisions). After the step comes the **role swap**: walker5 is
symmetric (a1 = a4, a2 = a3), so the arm seen from its other end is again a walker5 chain;
:func:`reroot` gives its joint vector.

:func:`walk` plans the steps; with a ``run`` callback (:func:`maniskill_recon.sim.execute
.execute_plan` passes one that plays a ``SpacecraftWalkStep-v1`` episode) every swing is also
simulated, and a foot that misses its foothold stops the walk. A step whose every swing
touches something is never taken: the walk detours; when no detour helps either, the same
routes are tried again with the escape, and :class:`WalkError` is raised when that fails too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from maniskill_recon.kinematics import fk, ik
from maniskill_recon.model import Configuration
from maniskill_recon.motion import chain_clearance, chain_collides, joint_positions
from maniskill_recon.motion.arm_geometry import COLLISION_MARGIN_M
from maniskill_recon.motion.handling import L, _inv
from maniskill_recon.motion.self_collision import self_collides
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.swing_plan import Swing, WalkError, plan_swing
from maniskill_recon.motion.walk_model import FOOT_B_MARGIN_M, ArmModel

#: A 5-DOF arm reaches only poses whose foot_b axis lies in its arm plane. Seen from a measured
#: root (a few micrometres and microradians off its face in practice), a face is generally off
#: that set by about as much: IK then takes the nearest reachable pose, within this (out of plane
#: in metres and in the axis' component), and the simulated foot is judged against the face
#: itself. Above the success tolerance the foot could not dock anyway.
MEASURED_REACH_TOL_M = 2e-3
#: Joint-position match required by the role swap (the reversed chain must be the same arm).
REROOT_TOL_M = 1e-6
#: Detours (A* without a step whose swing touches something) tried in one walk.
MAX_DETOURS = 8


def _world_joints(root: np.ndarray, q: np.ndarray) -> np.ndarray:
    return joint_positions(q) @ root[:3, :3].T + root[:3, 3]


def reroot(q: np.ndarray, root: np.ndarray, new_root: np.ndarray) -> np.ndarray:
    """The role swap: joint vector of the same arm rooted at its other foot, frame ``new_root``.

    ``root``: world frame of the current root foot; ``new_root``: world frame of the face the other
    foot is docked on (any roll). Raises :class:`WalkError` when no IK branch reproduces the arm's
    shape.
    """
    target = _world_joints(root, q)[::-1]
    sols = ik(_inv(new_root) @ root, q_ref=[q[-1]], tol=REROOT_TOL_M)
    errs = [float(np.abs(_world_joints(new_root, s) - target).max()) for s in sols]
    if not errs or min(errs) > REROOT_TOL_M:
        raise WalkError(f"re-rooting failed (joint mismatch {min(errs, default=math.inf):.2e} m)")
    # Both j1 branches put the joints where they are (j1 + pi with the pitches negated): take
    # the one whose pitches are the old ones reversed and negated (the reversed chain turns each
    # joint the other way), the same rule at every swap, so that joint rates carry over.
    fits = [s for s, e in zip(sols, errs, strict=True) if e <= REROOT_TOL_M]
    return min(fits, key=lambda s: float(np.abs(s[1:4] + q[3:0:-1]).sum()))


@dataclass(frozen=True)
class ArmState:
    """Where the arm is: ``root`` the world frame of the foot that stands (foot_a), ``q`` the
    joints, ``qd`` their velocities (rad/s). A simulated walk hands on the measured state."""

    root: np.ndarray
    q: np.ndarray
    qd: np.ndarray = field(default_factory=lambda: np.zeros(5))
    #: Whether ``root`` is measured (a hair off its face) rather than a face frame: footholds are
    #: then reached by the nearest pose the 5-DOF arm can reach (:data:`MEASURED_REACH_TOL_M`).
    measured: bool = False

    @property
    def reach_tol(self) -> float:
        """The IK reachability tolerance for targets seen from this root."""
        return MEASURED_REACH_TOL_M if self.measured else 1e-9

    def swapped(self, new_root: np.ndarray) -> ArmState:
        """The role swap: rooted at ``new_root`` (the frame foot_b stands at, any roll about its
        normal), the same arm (:func:`reroot`) in the same relative motion: the reversed chain's
        joint rates are the time derivative of its joints while foot_b moves with the arm."""
        q = reroot(self.q, self.root, new_root)
        speed = float(np.abs(self.qd).max())
        if speed == 0.0:
            return ArmState(new_root, q, measured=self.measured)
        # new_root rides on foot_b: at q + t qd it is root @ fk(q + t qd) @ C
        C = _inv(self.root @ fk(self.q)) @ new_root
        h = 1e-6 / speed

        def at(t: float) -> np.ndarray:
            qt = self.q + t * self.qd
            return reroot(qt, self.root, self.root @ fk(qt) @ C)

        # a roll joint at its +-pi stop reads on either side of the wrap: the difference wrapped
        # (a rate of 2 pi / 2h would whip the arm round at the next episode's start)
        d = at(h) - at(-h)
        return ArmState(new_root, q, ((d + np.pi) % (2 * np.pi) - np.pi) / (2 * h), self.measured)


#: ``run(state, swing, target, dock)``: simulate ``swing`` from ``state`` towards the world pose
#: ``target`` (docking there, or with ``dock=False`` stopping there); the returned dict has the
#: measured end state (``q_end``, ``qd_end``).
Run = Callable[["ArmState", Swing, np.ndarray, bool], dict[str, Any]]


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
    model = ArmModel.for_swing(root, cubes, [swing.samples[0], swing.samples[-1]])
    stats["time_s"] += swing.duration
    stats["joint_travel_rad"] += float(np.abs(np.diff(swing.samples, axis=0)).sum())
    structure = np.minimum(
        chain_clearance(root, inner, cubes) - COLLISION_MARGIN_M,
        model.foot_clearance(inner) - FOOT_B_MARGIN_M,
    )
    stats["collision_samples"] += int((structure < 0.0).sum())
    stats["self_collision_samples"] += int(self_collides(inner).sum())
    if physics is not None:  # the measurements; the end state goes on to the next episode
        stats["physics"].append({k: v for k, v in physics.items() if k not in ("q_end", "qd_end")})


def walk(
    config: Configuration,
    smap: SurfaceMap,
    nodes: list[int],
    state: ArmState,
    run: Run | None = None,
    finish: Callable[[ArmState], bool] | None = None,
) -> tuple[ArmState, dict[str, Any]]:
    """Walk the footholds ``nodes`` (``nodes[0]``: the root's face) from ``state``, simulating each
    swing with ``run`` when given. Every step is planned from the state the last one ended in:
    planned only, the foot lands exactly and the next root is the face's canonical frame; simulated,
    the role swap happens where foot_b really is, at the measured joints and joint rates, so the
    errors accumulate as they would on the real arm. ``finish(state)``: whether the arm can go on
    from a planned end state (e.g. reach a carry's start): the last step lands with the first roll
    and IK branch whose end passes it (the best swing when none does). Returns the final state and
    the walk statistics (``steps``, ``nodes``, ``time_s``, ``joint_travel_rad``,
    ``collision_samples``, ``physics``: one dict per simulated swing)."""
    cubes = np.asarray(config.cells, dtype=float) * L
    path, k = list(nodes), 0
    stats = new_stats(nodes)

    def step_onto(
        b: int, route: list[int], escape: bool = False
    ) -> tuple[int, np.ndarray, Swing, np.ndarray] | None:
        """(colliding samples, landing joints, swing, the foothold's frame with its roll); the swing
        may leave a stretched start by an escape (``escape``, see :func:`plan_swing`)."""
        ends = [
            (r, q_step)
            for r in range(4)
            for q_step in ik(_inv(state.root) @ smap.foothold(b, r), tol=state.reach_tol)
            if not chain_collides(state.root, q_step, cubes)
        ]
        if not ends:
            return None
        hits, q_end, sw = plan_swing(state.root, state.q, ends, cubes, land=True, escape=escape)
        roll = next(r for r, q_step in ends if q_step is q_end)

        def goes_on(q: np.ndarray, r: int) -> bool:
            """Whether ``finish`` passes the planned end: landed at ``q`` (roll ``r``), swapped onto
            the face's canonical frame as seen from this (perhaps measured) root."""
            if finish is None:
                return True
            landed = state.root @ fk(q) @ _inv(smap.foothold(b, r))
            try:
                return finish(
                    ArmState(state.root, q, measured=state.measured).swapped(landed @ smap.foothold(b, 0))
                )
            except WalkError:
                return False

        # only a free last step is checked: the joint search above already has the fewest hits
        if b != route[-1] or finish is None or hits > 0 or goes_on(q_end, roll):
            return hits, q_end, sw, smap.foothold(b, roll)
        # the last step: a landing the arm can go on from (a folded end can leave it stuck)
        for r, q_step in sorted(ends, key=lambda e: float(np.abs(e[1] - state.q).sum())):
            if q_step is q_end:
                continue
            h, q_alt, sw_alt = plan_swing(state.root, state.q, [(r, q_step)], cubes, land=True, rrt=False)
            if h == 0 and goes_on(q_alt, r):
                return h, q_alt, sw_alt, smap.foothold(b, r)
        # free, but a dead end: a detour may end better; kept if none does
        stuck.append(((hits, q_end, sw, smap.foothold(b, roll)), route))
        return None

    stuck: list[tuple[tuple[int, np.ndarray, Swing, np.ndarray], list[int]]] = []

    detours = 0
    while k + 1 < len(path):
        a = path[k]
        # the planned step, or when its swing touches something, the best first step of a detour;
        # a detour never leads back onto the face the other foot stands on (that is no step)
        best, candidate = None, path
        stuck.clear()
        avoid = {(a, path[k - 1]), (path[k - 1], a)} if k > 0 else set()
        tried: list[list[int]] = []
        while True:
            b = candidate[k + 1]
            tried.append(candidate)
            got = step_onto(b, candidate)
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
        if (best is None or best[0][0] > 0) and not stuck:
            # the last resort, only where the walk would stop here (so that every walk found
            # without it stays the same): the routes again, each swing allowed an escape
            for candidate in tried:
                got = step_onto(candidate[k + 1], candidate, escape=True)
                if got is not None and got[0] == 0:
                    best = (got, candidate)
                    break
        if (best is None or best[0][0] > 0) and stuck:
            best = stuck[0][0], stuck[0][1]  # the free last step after all (the carry start decides)
        if best is None or best[0][0] > 0:
            raise WalkError(f"no collision-free step from surface node {a}")
        (_, q_step, sw, foothold), path = best
        physics = run(state, sw, foothold, True) if run else None
        account(stats, state.root, cubes, sw, physics)
        if physics is None:  # planned only: the foot is on the face, rooted at its canonical frame
            state = ArmState(state.root, q_step).swapped(smap.foothold(path[k + 1], 0))
        else:  # where it landed: the canonical frame moved by the measured landing error
            landed = ArmState(state.root, physics["q_end"], physics["qd_end"], measured=True)
            error = landed.root @ fk(landed.q) @ _inv(foothold)
            state = landed.swapped(error @ smap.foothold(path[k + 1], 0))
        stats["steps"] += 1
        k += 1
    stats["nodes"] = path
    return state, stats

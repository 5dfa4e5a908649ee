"""Swing planning of the walking arm: one step of the free foot from face to face.

A step lifts the free foot off its face along the normal, swings it on quintic joint trajectories
(eq. 6) and lowers it along the next face's normal onto a collision-free closed-form IK solution
there. Of all rolls and IK branches at the next face, the swing with the fewest colliding samples
(links as capsules against the cubes, and against each other: :mod:`maniskill_recon.motion
.self_collision`) wins, then the least joint travel; higher lifts are tried only while every
lower swing touches something; when every direct swing does, the arm stands up straight between
the lifted ends (rests upright, turns, bends down), and when that touches too, RRT-Connect
(:mod:`maniskill_recon.motion.joint_planner`) finds rest postures between them. Only where a
walk would stop for want of a free step is its last resort tried: from a stretched start, whose
foot cannot be lifted along the normal, a short escape off the face, then RRT-Connect
(:mod:`maniskill_recon.motion.walk_escape`).
Candidates are ranked lazily (:func:`plan_swing`): each is scored only until it is sure to lose,
which gives the same swing as scoring them all at about a third of the cost. The walks made of
these steps, and the role swap after each: :mod:`maniskill_recon.motion.walking`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from maniskill_recon.kinematics import JOINT_LIMITS_RAD, fk
from maniskill_recon.motion.arm_geometry import PLANNING_CLEARANCE_M
from maniskill_recon.motion.collision import swept_samples
from maniskill_recon.motion.handling import ARM_REACH_M, PLATE_CORNERS, L, dense_line
from maniskill_recon.motion.joint_planner import edge_free, rrt_connect
from maniskill_recon.motion.quintic import quintic, quintic_eval, sample_times
from maniskill_recon.motion.timing import velocity_time
from maniskill_recon.motion.trajectory import translated
from maniskill_recon.motion.walk_escape import escape_vias
from maniskill_recon.motion.walk_model import SWING_CLEARANCE_M, ArmModel

#: Lift heights of the free foot, tried in turn until a swing clears the structure.
LIFTS_M = (L, 2 * L, 3 * L)
#: Largest distance a point of the bare arm travels between two checked samples of a walking
#: swing: one clearance, so every point between two samples is within half a clearance of one and
#: a swing clear of the margins at its samples stays 5 mm clear between them: room for the walks'
#: measured tracking error (under 2 mm at foot_b), which at the carries' step of two clearances
#: could bring a plate into contact between two samples.
WALK_STEP_M = PLANNING_CLEARANCE_M
#: ``collides(qs)``: ``(N, 5)`` postures -> ``(N,)`` bools.
Collides = Callable[[np.ndarray], np.ndarray]
#: Swing ends (the direct swings' best) handed to RRT-Connect when every direct swing touches.
RRT_ENDS = 3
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
            t = sample_times(T, dt)[1:]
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


def lift(q: np.ndarray, height: float = L) -> np.ndarray:
    """Joint samples lifting foot_b (at ``fk(q)``) straight off its face along its normal, on
    ``q``'s IK branch (``q`` clipped into the joint limits): by ``height``, or where that line
    leaves the reachable set by the largest ninth of it that stays in reach; just ``q`` when even
    a ninth does not (a swing then starts sideways, dragging the plate over its face, which the
    collision model refuses away from the face). Read-only: the answers are memoised (a swing's
    planning asks for the same start's lift once per candidate end)."""
    q = np.asarray(q, dtype=float)
    return _lift(q.tobytes(), float(height))


@lru_cache(maxsize=1024)
def _lift(q_bytes: bytes, height: float) -> np.ndarray:
    out = np.array(_compute_lift(np.frombuffer(q_bytes, dtype=float), height))  # our own copy
    out.setflags(write=False)
    return out


def _compute_lift(q: np.ndarray, height: float) -> np.ndarray:
    # a measured roll joint may sit a hair beyond +-pi, where the nearest IK branch is the other one
    q = np.clip(q, *np.asarray(JOINT_LIMITS_RAD).T)
    T = fk(q)
    for k in range(9, 0, -1):
        try:
            # the walks leave a roll joint at its +-pi stop (a re-rooted posture): it may stay there
            line = dense_line(
                T,
                translated(T, height * k / 9 * T[:3, 2]),
                q,
                PLATE_CORNERS,
                roll_stops=True,
                step_m=WALK_STEP_M,
            )
            break
        except ValueError:
            continue
    else:
        return q[None]
    if np.abs(line[0] - q).max() > 1e-6:
        raise WalkError(f"the lift line starts on another IK branch than {np.round(q, 4).tolist()}")
    return line


def make_swing(
    q0: np.ndarray,
    q1: np.ndarray,
    height: float | tuple[float, float] = L,
    vias: Sequence[np.ndarray] = (),
    land: bool = True,
) -> Swing:
    """Lift off at ``q0`` by ``height`` (or ``(lift, approach)`` heights; a lift of 0: none, the
    swing leaves ``q0`` by its first quintic), quintic swings at rest at each of ``vias``, then
    approach ``q1`` along its face normal (``land``; otherwise end at ``q1`` itself)."""
    up_h, down_h = (height, height) if np.isscalar(height) else height
    up = lift(q0, up_h) if up_h > 0.0 else q0[None]
    down = lift(q1, down_h)[::-1] if land else q1[None]
    knots = [up[-1], *vias, down[0]]
    parts: list[tuple[str, Any, float]] = [("line", up, velocity_time(up) if len(up) > 1 else 0.0)]
    samples = [up]
    for a, b in zip(knots[:-1], knots[1:], strict=True):
        T = velocity_time(np.stack([a, b]))
        parts.append(("quintic", (a, b), T))
        # a quintic at rest at both ends moves each joint monotonically at up to 15/8 of its mean
        # speed: sampled at the straight line's count times 15/8, no point moves more than a
        # sweep step between two samples
        n = math.ceil(1.875 * (len(swept_samples(a, b, ARM_REACH_M, WALK_STEP_M)) - 1)) + 1
        samples.append(quintic_eval(quintic(a, b, T), np.linspace(0.0, T, max(n, math.ceil(T * 20) + 1)))[0])
    parts.append(("line", down, velocity_time(down) if len(down) > 1 else 0.0))
    samples.append(down)
    return Swing(tuple(parts), np.concatenate(samples), sum(T for _, _, T in parts))


def free_lift(q: np.ndarray, collides: Collides, height: float = L) -> float | None:
    """The highest lift (up to ``height``, in ninths of it) of foot_b off its face at ``q`` whose
    line ``collides`` nowhere; None when even the first ninth collides or the line leaves reach."""
    up = lift(q, height)
    if len(up) == 1:
        return None
    bad = collides(up[1:])
    k = len(bad) if not bad.any() else int(np.argmax(bad))
    return height * k / len(bad) if k else None


def _upright(q: np.ndarray) -> np.ndarray:
    """The arm straight out along the base normal, away from the structure, with ``q``'s rolls:
    between two of these only the rolls turn, and the arm sweeps nothing."""
    return np.array([q[0], 0.0, 0.0, 0.0, q[4]])


#: Samples scored at a time while ranking candidate swings (a candidate stops being scored as soon
#: as its counts so far show it cannot win).
SCORE_CHUNK = 256


class _Option:
    """A candidate swing of :func:`plan_swing`, ranked by ``(hits, near, travel, index)``:
    colliding samples, samples within :data:`SWING_CLEARANCE_M` of a collision (the tie-break),
    joint travel, order of proposal. ``hits`` and ``near`` count the samples scored so far:
    lower bounds until ``done``."""

    def __init__(self, index: int, q1: np.ndarray, swing: Swing, model: ArmModel) -> None:
        self.index, self.q1, self.swing, self.model = index, q1, swing, model
        self.travel = float(np.abs(np.diff(swing.samples, axis=0)).sum())
        self.inner = swing.samples[1:-1]
        self.hits = self.near = self.scored = 0
        # every sample is near the cube foot_a stands on (see ArmModel.always_near): known unscored
        self.near_known = model.always_near
        if self.near_known:
            self.near = len(self.inner)
        self.done = len(self.inner) == 0

    def key(self) -> tuple[int, int, float, int]:
        return self.hits, self.near, self.travel, self.index

    def score_chunk(self) -> None:
        """Score the next :data:`SCORE_CHUNK` samples."""
        chunk = self.inner[self.scored : self.scored + SCORE_CHUNK]
        clear = self.model.counted_clearance(chunk)
        self.hits += int((clear < 0.0).sum())
        if not self.near_known:
            self.near += int((clear < SWING_CLEARANCE_M).sum())
        self.scored += len(chunk)
        self.done = self.scored == len(self.inner)

    def score(self, best: _Option | None = None) -> None:
        """Score the remaining samples; stop early once the counts so far show that this option
        cannot rank before ``best`` (counts only grow; ``best`` is done)."""
        while not self.done and (best is None or self.key() < best.key()):
            self.score_chunk()


def _leaders(options: list[_Option], k: int) -> list[_Option]:
    """The ``k`` best of ``options``, in rank order, exactly: best first, the option with the
    least key so far is scored on until it is done (its key is then final and below every other's
    lower bound)."""
    pool, out = list(options), []
    while pool and len(out) < k:
        o = min(pool, key=_Option.key)
        if o.done:
            out.append(o)
            pool.remove(o)
        else:
            o.score_chunk()
    return out


def plan_swing(
    root: np.ndarray,
    q0: np.ndarray,
    ends: list[tuple[int, np.ndarray]],
    cubes: np.ndarray,
    land: bool,
    rrt: bool = True,
    escape: bool = False,
) -> tuple[int, np.ndarray, Swing]:
    """The swing from ``q0`` to one of ``ends`` (``(roll, q)``) with the fewest colliding samples,
    then the least joint travel: ``(colliding samples, q_end, swing)``. Direct swings first, then
    through the upright arm, then (``rrt``, the costly last resort: seconds) RRT-Connect; with
    ``escape`` too, when all of those touch, RRT-Connect from an escape posture off a stretched
    start (:mod:`maniskill_recon.motion.walk_escape`). Without ``escape`` (the default) the stages
    and their swings are exactly those of the planner before the escape existed.

    Candidates are scored lazily (most promising first, each only until it is sure to lose): the
    same swing as scoring every sample of every candidate, at a fraction of the cost."""
    options: list[_Option] = []
    best: list[_Option] = []  # the best done option so far (an empty list before the first)
    models: dict[bytes, ArmModel] = {}

    def model_to(q1: np.ndarray) -> ArmModel:
        key = q1.tobytes()
        if key not in models:
            models[key] = ArmModel.for_swing(root, cubes, [q0, q1])
        return models[key]

    def rank(new: list[_Option]) -> None:
        for o in sorted(new, key=_Option.key):  # the most promising first: the rest lose soonest
            o.score(best[0] if best else None)
            if o.done and (not best or o.key() < best[0].key()):
                best[:] = [o]

    def propose(
        q1: np.ndarray, height: float | tuple[float, float], vias: Sequence[np.ndarray] = ()
    ) -> _Option:
        o = _Option(len(options), q1, make_swing(q0, q1, height, vias, land), model_to(q1))
        options.append(o)
        return o

    def leaders() -> list[_Option]:
        """The :data:`RRT_ENDS` best options, exactly ranked; only their ends matter, so with a
        single end any options will do."""
        if all(o.q1 is options[0].q1 for o in options):
            return options[:RRT_ENDS]
        return _leaders(options, RRT_ENDS)

    for height in LIFTS_M:
        rank([propose(q1, height) for _, q1 in ends])
        if best[0].hits == 0:
            break
    if best[0].hits > 0:  # every direct swing touches: stand up straight between
        rank(
            [
                propose(o.q1, L, [_upright(lift(q0)[-1]), _upright(lift(o.q1)[-1] if land else o.q1)])
                for o in leaders()
            ]
        )
    if rrt and best[0].hits > 0:  # that touches too: rest postures from RRT-Connect
        limits = np.asarray(JOINT_LIMITS_RAD)
        for k, lead in enumerate(leaders()):
            q1 = lead.q1
            model = model_to(q1)
            h0, h1 = free_lift(q0, model.collides), free_lift(q1, model.collides) if land else 0.0
            if h0 is None or h1 is None or (not land and bool(model.collides(q1[None])[0])):
                continue
            b = lift(q1, h1)[-1] if land else q1
            # from a folded start a lower lift can leave more room than the highest free one: a
            # straight joint line from a lower one first (cheap), then RRT-Connect from the highest
            low = next((h for h in (h0 / 2, h0 / 4) if edge_free(model.blocked(), lift(q0, h)[-1], b)), None)
            if low is not None:
                rank([propose(q1, (low, h1))])
                if options[-1].hits == 0:  # a lower bound, > 0 wherever scoring stopped early
                    break
            a = lift(q0, h0)[-1]
            for blocked in (model.blocked_away_from(a, b), model.blocked()):
                path = rrt_connect(blocked, a, b, limits, seed=k)
                if path is not None:
                    rank([propose(q1, (h0, h1), path[1:-1])])
                    break
            if options[-1].hits == 0:
                break
    if escape and rrt and best[0].hits > 0:  # that touches too: leave the start by an escape
        for k, lead in enumerate(leaders()):
            q1 = lead.q1
            model = model_to(q1)
            h1 = free_lift(q1, model.collides) if land else 0.0
            if h1 is None or (not land and bool(model.collides(q1[None])[0])):
                continue
            vias = escape_vias(model, q0, _upright(q0), lift(q1, h1)[-1] if land else q1, seed=k)
            if vias is not None:
                rank([propose(q1, (0.0, h1), vias)])
                if options[-1].hits == 0:
                    break
    win = best[0]
    return win.hits, win.q1, win.swing

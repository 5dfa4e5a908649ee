"""Self-collision of walker5, from exact distances between its link axes, hubs and foot plates.

The links' collision shapes are tubes of radius ``LINK_RADIUS_M`` around the axes j_k -> j_k+1,
with hubs of the same radius around the pitch axes at j2..j4 (perpendicular to the arm's plane
through the joint: against another link, which lies in that plane, a hub is a disc around the
joint that the axis segment covers; against a foot plate, which a roll joint can turn out of the
plane, it is its own segment). Two links collide when their axes come closer than two radii; a
foot plate is 3 x 3 spheres, one around each tile of it. Neighbouring links are never checked: their joint
keeps them apart, and PhysX filters jointed pairs the same way.

Distances are exact (closed-form segment-segment and point-segment), so no near miss between
axis samples slips through; :data:`SELF_GAP_M` is the extra clearance asked for.

The planners only compare the clearance with a few thresholds, and most postures are far from
touching themselves: with ``exact_m``, :func:`self_clearance` first bounds each of its four
parts from below with a handful of point-segment distances (:func:`part_bounds`) and evaluates
a part exactly only where its bound comes below ``exact_m``: the same values bit for bit where
the clearance is below ``exact_m``, a lower bound of at least ``exact_m`` elsewhere.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.kinematics import fk_batch
from maniskill_recon.kinematics.constants import HUB_LENGTH_M, LINK_LENGTHS_M, LINK_RADIUS_M
from maniskill_recon.motion.arm_geometry import FOOT_TILE_RADIUS_M, FOOT_TILES, joint_positions, pitch_axis
from maniskill_recon.motion.collision import point_segment_distance, segment_distance

#: Extra clearance between two parts of the arm beyond their radii.
SELF_GAP_M = 0.01
#: Link pairs (0..3 = link1..link4) that are not jointed to each other.
LINK_PAIRS = ((0, 2), (0, 3), (1, 3))
#: Links checked against each foot: foot_a against link2..4, foot_b against link1..3.
FOOT_LINKS = ((1, 2, 3), (0, 1, 2))
#: Hubs (at j2..j4 = joint index 1..3) checked against each foot: not the one of the foot's own link.
FOOT_HUBS = ((1, 2, 3), (1, 2))
#: Largest distance of a foot's tile centre from the foot's origin (j1 for foot_a, j5 for foot_b),
#: whatever the foot's orientation.
FOOT_TILE_REACH_M = float(np.linalg.norm(FOOT_TILES[:, :3], axis=1).max())
#: A part is left out only where its bound exceeds ``exact_m`` by this much: room for the rounding
#: of the bound and of the exact distance (both ~1e-16 m).
BOUND_SLACK_M = 1e-9

_LINKS = np.asarray(LINK_LENGTHS_M, dtype=float)
_PAIR_I, _PAIR_K = (np.array(x) for x in zip(*LINK_PAIRS, strict=True))
#: The feet's origins as joint indices: foot_a at j1, foot_b at j5.
_FOOT_JOINTS = (0, 4)


def _bound_queries() -> tuple[np.ndarray, ...]:
    """The queries of :func:`part_bounds` as joint indices: points ``(J[P0] + J[P1]) / 2``
    against segments ``J[S0] -> J[S1]`` (the three link pairs, then each foot against its
    links), and points ``J[A]`` against points ``J[B]`` (each foot against its hubs, then the
    feet)."""
    p, s = [], []
    for i, k in LINK_PAIRS:
        # the shorter link's midpoint against the other link's axis
        short, other = (i, k) if _LINKS[i] <= _LINKS[k] else (k, i)
        p.append((short, short + 1))
        s.append((other, other + 1))
    pairs = []
    for foot, links, hubs in zip(_FOOT_JOINTS, FOOT_LINKS, FOOT_HUBS, strict=True):
        p += [(foot, foot)] * len(links)
        s += [(k, k + 1) for k in links]
        pairs += [(foot, h) for h in hubs]
    pairs.append(_FOOT_JOINTS)
    (p0, p1), (s0, s1), (a, b) = (np.array(x).T for x in (p, s, pairs))
    return p0, p1, s0, s1, a, b


_P0, _P1, _S0, _S1, _A, _B = _bound_queries()
_N_LINKS = tuple(len(x) for x in FOOT_LINKS)
_N_HUBS = tuple(len(x) for x in FOOT_HUBS)
#: A foot's tile spheres lie within this of its origin.
_FOOT_REACH_M = FOOT_TILE_REACH_M + FOOT_TILE_RADIUS_M
#: What each query's distance loses to its part's exact distance: a link pair's tubes and the
#: half length of the link whose midpoint stands for it; a foot's reach and a tube's radius (and
#: against a hub, which ends within half its length of its joint, that half length); two feet's
#: reaches.
_SEGMENT_OFFSETS = np.array(
    [0.5 * min(_LINKS[i], _LINKS[k]) + 2 * LINK_RADIUS_M for i, k in LINK_PAIRS]
    + [_FOOT_REACH_M + LINK_RADIUS_M] * sum(_N_LINKS)
)
_POINT_OFFSETS = np.array(
    [_FOOT_REACH_M + HUB_LENGTH_M / 2 + LINK_RADIUS_M] * sum(_N_HUBS) + [2 * _FOOT_REACH_M]
)


def part_bounds(J: np.ndarray) -> np.ndarray:
    """``(4, N)`` lower bounds of the four parts of :func:`self_clearance` (the link pairs, foot_a
    against the links and hubs, foot_b against them, the two feet) from the joint positions ``J``
    (``(N, 5, 3)``): for each pair of shapes, a point within a known distance of every point of
    one of them against the other's axis (or a point within a known distance of all of it)."""
    seg = point_segment_distance(0.5 * (J[:, _P0] + J[:, _P1]), J[:, _S0], J[:, _S1]) - _SEGMENT_OFFSETS
    pts = np.linalg.norm(J[:, _A] - J[:, _B], axis=-1) - _POINT_OFFSETS
    n = len(LINK_PAIRS)
    la, ha = n + _N_LINKS[0], _N_HUBS[0]
    return np.vstack(
        [
            seg[:, :n].min(axis=1),
            np.minimum(seg[:, n:la].min(axis=1), pts[:, :ha].min(axis=1)),
            np.minimum(seg[:, la:].min(axis=1), pts[:, ha:-1].min(axis=1)),
            pts[:, -1],
        ]
    )


def _link_pairs(J: np.ndarray) -> np.ndarray:
    i, k = _PAIR_I, _PAIR_K
    return segment_distance(J[:, i], J[:, i + 1], J[:, k], J[:, k + 1]).min(axis=1) - 2 * LINK_RADIUS_M


def _foot_parts(tiles: np.ndarray, J: np.ndarray, half_hub: np.ndarray, foot: int) -> np.ndarray:
    """One foot's tiles (``(N, 9, 3)``) against the links and the hubs (out of the links' plane,
    where a rolled foot_b plate can reach them) near it, as one batch of segments (N, S, 3)."""
    links, hubs = list(FOOT_LINKS[foot]), list(FOOT_HUBS[foot])
    a = np.concatenate([J[:, links], J[:, hubs] - half_hub], axis=1)
    b = np.concatenate([J[:, [n + 1 for n in links]], J[:, hubs] + half_hub], axis=1)
    d = point_segment_distance(tiles[:, None], a[:, :, None], b[:, :, None])
    return d.min(axis=(1, 2)) - FOOT_TILE_RADIUS_M - LINK_RADIUS_M


def _parts(q: np.ndarray, J: np.ndarray, which: tuple[bool, bool, bool, bool]) -> dict[int, np.ndarray]:
    """The exact parts of :func:`self_clearance` (index as in :func:`part_bounds`) named by
    ``which``, for the postures ``q`` with joint positions ``J``."""
    out = {}
    if which[0]:
        out[0] = _link_pairs(J)
    feet = [np.broadcast_to(FOOT_TILES[:, :3], (len(q), 9, 3)), None]
    if which[2] or which[3]:
        feet[1] = (fk_batch(q) @ FOOT_TILES.T)[:, :3].swapaxes(1, 2)
    if which[1] or which[2]:
        half_hub = (HUB_LENGTH_M / 2) * pitch_axis(q)[:, None]
        for foot in (0, 1):
            if which[1 + foot]:
                out[1 + foot] = _foot_parts(feet[foot], J, half_hub, foot)
    if which[3]:
        between = np.linalg.norm(feet[0][:, :, None] - feet[1][:, None], axis=-1)
        out[3] = between.min(axis=(1, 2)) - 2 * FOOT_TILE_RADIUS_M
    return out


def self_clearance(q: np.ndarray, exact_m: float | None = None) -> np.ndarray:
    """``(N,)`` smallest surface distance between two non-jointed parts of the arm at each ``q``
    (``(N, 5)``): negative when they overlap.

    With ``exact_m``, exact (bit for bit the value without it) only where it is below
    ``exact_m``; elsewhere a lower bound of it that is at least ``exact_m`` (cheaper: a part is
    evaluated only where :func:`part_bounds` cannot place it beyond ``exact_m``)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    J = joint_positions(q)
    if exact_m is None:
        return np.min(np.stack(list(_parts(q, J, (True,) * 4).values())), axis=0)
    values = part_bounds(J)
    need = values < exact_m + BOUND_SLACK_M
    # foot_b's part and the feet's share foot_b's tiles: evaluated on the same rows
    need[2] = need[3] = need[2] | need[3]
    groups: dict[bytes, list[int]] = {}
    for g in range(4):  # the parts that need the same rows are evaluated in one batch
        if need[g].any():
            groups.setdefault(need[g].tobytes(), []).append(g)
    for parts in groups.values():
        rows = np.nonzero(need[parts[0]])[0]
        for g, v in _parts(q[rows], J[rows], tuple(g in parts for g in range(4))).items():
            values[g, rows] = v
    return values.min(axis=0)


def self_collides(q: np.ndarray, gap: float = SELF_GAP_M) -> np.ndarray:
    """``(N,)`` whether each configuration of ``q`` (``(N, 5)``) brings two links, a foot and a
    link, or the two feet closer than ``gap`` (neighbouring links excepted)."""
    return self_clearance(q, exact_m=gap) < gap

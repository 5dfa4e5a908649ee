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
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.kinematics import fk_batch
from maniskill_recon.kinematics.constants import HUB_LENGTH_M, LINK_RADIUS_M
from maniskill_recon.motion.collision import point_segment_distance, segment_distance
from maniskill_recon.motion.surface_map import FOOT_TILE_RADIUS_M, FOOT_TILES, joint_positions, pitch_axis

#: Extra clearance between two parts of the arm beyond their radii.
SELF_GAP_M = 0.01
#: Link pairs (0..3 = link1..link4) that are not jointed to each other.
LINK_PAIRS = ((0, 2), (0, 3), (1, 3))
#: Links checked against each foot: foot_a against link2..4, foot_b against link1..3.
FOOT_LINKS = ((1, 2, 3), (0, 1, 2))
#: Hubs (at j2..j4 = joint index 1..3) checked against each foot: not the one of the foot's own link.
FOOT_HUBS = ((1, 2, 3), (1, 2))


def self_clearance(q: np.ndarray) -> np.ndarray:
    """``(N,)`` smallest surface distance between two non-jointed parts of the arm at each ``q``
    (``(N, 5)``): negative when they overlap."""
    q = np.atleast_2d(q)
    J = joint_positions(q)
    r, rt = LINK_RADIUS_M, FOOT_TILE_RADIUS_M
    feet = (
        np.broadcast_to(FOOT_TILES[:, :3], (len(q), 9, 3)),
        (fk_batch(q) @ FOOT_TILES.T)[:, :3].swapaxes(1, 2),
    )
    i, k = (np.array(x) for x in zip(*LINK_PAIRS, strict=True))
    gaps = [segment_distance(J[:, i], J[:, i + 1], J[:, k], J[:, k + 1]).min(axis=1) - 2 * r]
    half_hub = (HUB_LENGTH_M / 2) * pitch_axis(q)[:, None]
    for tiles, links, hubs in zip(feet, FOOT_LINKS, FOOT_HUBS, strict=True):
        # the links and the hubs (out of the links' plane, where a rolled foot_b plate can reach
        # them) near this foot, as one batch of segments (N, S, 3)
        links, hubs = list(links), list(hubs)
        a = np.concatenate([J[:, links], J[:, hubs] - half_hub], axis=1)
        b = np.concatenate([J[:, [n + 1 for n in links]], J[:, hubs] + half_hub], axis=1)
        d = point_segment_distance(tiles[:, None], a[:, :, None], b[:, :, None])
        gaps.append(d.min(axis=(1, 2)) - rt - r)
    between = np.linalg.norm(feet[0][:, :, None] - feet[1][:, None], axis=-1)
    gaps.append(between.min(axis=(1, 2)) - 2 * rt)
    return np.min(np.stack(gaps), axis=0)


def self_collides(q: np.ndarray, gap: float = SELF_GAP_M) -> np.ndarray:
    """``(N,)`` whether each configuration of ``q`` (``(N, 5)``) brings two links, a foot and a
    link, or the two feet closer than ``gap`` (neighbouring links excepted)."""
    return self_clearance(q) < gap

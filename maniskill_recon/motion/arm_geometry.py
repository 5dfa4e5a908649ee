"""The walking arm's collision geometry: its joints, the segments checked against the modules, their
exact clearance to the module cubes, and foot_b's plate and tube end.

The arm is modelled as its axis (a polyline through j1..j5) and its pitch hubs (segments across
j2..j4) swept by a sphere of radius ``LINK_RADIUS_M``; foot plates are 3 x 3 tile spheres. Every
distance is exact (segment-box and sphere-box, :mod:`~maniskill_recon.motion.collision`), with the
one planning clearance :data:`PLANNING_CLEARANCE_M` on top. The surface map
(:mod:`~maniskill_recon.motion.surface_map`), the handling paths and the walking swings all test
their postures with these.
"""

from __future__ import annotations

import math

import numpy as np

from maniskill_recon.kinematics import LINK_LENGTHS_M, MODULE_EDGE_M, fk_batch
from maniskill_recon.kinematics.constants import FOOT_PLATE_SIZE_M, HUB_LENGTH_M, LINK_RADIUS_M, PLATE_GAP_M
from maniskill_recon.model.lattice import Cell
from maniskill_recon.motion.collision import cell_pairs, cell_ranges, point_box_distance, segment_box_distance

L = MODULE_EDGE_M
A1 = LINK_LENGTHS_M[0]
_LINKS = np.asarray(LINK_LENGTHS_M, dtype=float)
#: The one clearance the planners ask of every part of the arm (and of a carried module) from
#: every module, beyond the parts' own radii, on top of exact distances.
PLANNING_CLEARANCE_M = 0.01
#: A link tube collides with a cube when its axis comes closer than this (exact segment-box distance).
COLLISION_MARGIN_M = LINK_RADIUS_M + PLANNING_CLEARANCE_M
#: Spacing of the points :func:`chain_samples` puts along the arm (for callers that need points).
SAMPLE_SPACING_M = 0.02
#: The first/last part of the chain (arc length) that is not checked: there the links leave the
#: plate, which touches its own module by design. Links 1 and 4 run along the face normals into the
#: free cells, so beyond this distance they are checked like the rest.
FOOT_CLEARANCE_M = LINK_RADIUS_M + SAMPLE_SPACING_M


def joint_positions(q: np.ndarray) -> np.ndarray:
    """Positions of j1..j5 (``(..., 5, 3)``, foot_a frame) for joint vectors ``q`` (``(..., 5)``).

    Mirrors the chain of :func:`~maniskill_recon.kinematics.fk`:
    ``Rz(q1) Tz(a1) Ry(q2) Tz(a2) Ry(q3) Tz(a3) Ry(q4) Tz(a4) Rz(q5) Rx(pi)``; the pitch joints are
    parallel, so link k points along ``sin(phi_k) u + cos(phi_k) z`` with ``u = (cos q1, sin q1, 0)``
    and ``phi_k`` the cumulative pitch. j1 is foot_a's origin, j5 foot_b's.
    """
    q = np.asarray(q, dtype=float)
    u = np.stack([np.cos(q[..., 0]), np.sin(q[..., 0]), np.zeros_like(q[..., 0])], axis=-1)
    z = np.array([0.0, 0.0, 1.0])
    phi = np.cumsum(q[..., 1:4], axis=-1)
    dirs = np.sin(phi)[..., None] * u[..., None, :] + np.cos(phi)[..., None] * z
    first = np.broadcast_to(A1 * z, (*q.shape[:-1], 1, 3))
    segments = np.concatenate([first, _LINKS[1:, None] * dirs], axis=-2)
    origin = np.zeros((*q.shape[:-1], 1, 3))
    return np.concatenate([origin, np.cumsum(segments, axis=-2)], axis=-2)


def pitch_axis(q: np.ndarray) -> np.ndarray:
    """Unit direction ``(..., 3)`` (foot_a frame) of the parallel pitch axes j2..j4: normal to the
    plane the links lie in, ``z x u`` with ``u = (cos q1, sin q1, 0)``."""
    q = np.asarray(q, dtype=float)
    return np.stack([-np.sin(q[..., 0]), np.cos(q[..., 0]), np.zeros_like(q[..., 0])], axis=-1)


def chain_segments(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The checked part of the arm as segments ``(start, end)``, each ``(..., 7, 3)`` in foot_a's
    frame: the axis of link1..link4 without the first and last ``FOOT_CLEARANCE_M`` of it, then
    the hubs of j2..j4 (along the pitch axis, out of the links' plane)."""
    J = joint_positions(q)
    start, end = J[..., :4, :].copy(), J[..., 1:, :].copy()
    d1 = (J[..., 1, :] - J[..., 0, :]) / _LINKS[0]
    d4 = (J[..., 4, :] - J[..., 3, :]) / _LINKS[3]
    start[..., 0, :] += FOOT_CLEARANCE_M * d1
    end[..., 3, :] -= FOOT_CLEARANCE_M * d4
    half_hub = (HUB_LENGTH_M / 2) * pitch_axis(q)[..., None, :]
    hubs = J[..., 1:4, :]
    return (
        np.concatenate([start, hubs - half_hub], axis=-2),
        np.concatenate([end, hubs + half_hub], axis=-2),
    )


def chain_clearance(
    P_a: np.ndarray, q: np.ndarray, cube_centres: np.ndarray, exact_m: float | None = None
) -> np.ndarray:
    """``(...)`` smallest distance from the arm's checked segments (see :func:`chain_collides`)
    to a module cube (exact segment-box distance; 0 touching or inside, ``inf`` without cubes).

    ``exact_m``: the distance up to which the answer must be exact; beyond it a posture may get
    any value above ``exact_m`` (``inf``). None (the default) keeps every pair a generous sphere
    test passes (exact to at least ``COLLISION_MARGIN_M + 0.1``); a small ``exact_m`` also skips
    the pairs whose bounding boxes are that far apart (the swing planner's counts need only a few
    centimetres, and most (segment, cube) pairs pass the sphere test but not the box test)."""
    P_a = np.asarray(P_a, dtype=float)
    a, b = chain_segments(q)
    R, t = np.swapaxes(P_a[..., :3, :3], -1, -2), P_a[..., None, :3, 3]
    a, b = a @ R + t, b @ R + t
    cubes = np.asarray(cube_centres, dtype=float).reshape(-1, 3)
    shape = a.shape[:-2]
    a, b = a.reshape(-1, a.shape[-2], 3), b.reshape(-1, b.shape[-2], 3)
    best = np.full(len(a), np.inf)
    # broad phase: a segment farther from a cube's centre than its half length plus the cube's
    # half diagonal plus the margin cannot be near it; the near (posture, segment, cube) triples
    # then go to the exact distance in one batch
    mid, half_len = (a + b) / 2, np.linalg.norm(b - a, axis=-1) / 2
    slack = COLLISION_MARGIN_M + 0.1 if exact_m is None else exact_m
    reach = half_len + math.sqrt(3) * L / 2 + slack
    gap = mid[:, :, None, :] - cubes
    near = np.einsum("nkci,nkci->nkc", gap, gap) < (reach * reach)[:, :, None]
    if exact_m is not None:
        # the gap between the segment's bounding box and the cube bounds their distance below
        half_ext = np.abs(b - a) / 2 + L / 2
        box_gap = np.maximum(np.abs(gap) - half_ext[:, :, None, :], 0.0)
        near &= np.einsum("nkci,nkci->nkc", box_gap, box_gap) < exact_m * exact_m
    n, k, c = np.nonzero(near)
    if len(n):
        d = segment_box_distance(a[n, k] - cubes[c], b[n, k] - cubes[c], L / 2)
        np.minimum.at(best, n, d)
    return best.reshape(shape)


def chain_hit_cells(
    P_a: np.ndarray, q: np.ndarray, margin: float = COLLISION_MARGIN_M
) -> list[frozenset[Cell]]:
    """Per posture of ``q`` (``(N, 5)``, rooted at ``P_a``): the lattice cells whose cube its
    checked segments come closer to than ``margin``, i.e. the cubes :func:`chain_collides` would
    report it colliding with (the same exact segment-box distances, cube by cube)."""
    a, b = chain_segments(np.atleast_2d(q))
    n, per = a.shape[:2]
    R, t = P_a[:3, :3], P_a[:3, 3]
    a, b = (a @ R.T + t).reshape(-1, 3), (b @ R.T + t).reshape(-1, 3)
    item, cells = cell_pairs(*cell_ranges(np.minimum(a, b), np.maximum(a, b), margin, L))
    out: list[set[Cell]] = [set() for _ in range(n)]
    if len(item):
        c = cells * L
        hit = segment_box_distance(a[item] - c, b[item] - c, L / 2) < margin
        for k, cell in zip((item[hit] // per).tolist(), cells[hit].tolist(), strict=True):
            out[k].add(tuple(cell))
    return [frozenset(x) for x in out]


def chain_collides(
    P_a: np.ndarray, q: np.ndarray, cube_centres: np.ndarray, margin: float = COLLISION_MARGIN_M
) -> np.ndarray:
    """Collision test of arm configurations against the module cubes.

    The arm is modelled as its axis (a polyline through j1..j5) and its pitch hubs (segments
    across j2..j4) swept by a sphere of radius ``LINK_RADIUS_M``; it collides when a segment comes
    closer than ``COLLISION_MARGIN_M`` to a cube (exact segment-box distance), ignoring the first
    and last ``FOOT_CLEARANCE_M`` of the axis, where it leaves the foot plates. Foot plates, the carried
    module and self-collision are not modelled here (see :mod:`~maniskill_recon.motion
    .self_collision` for the latter).

    Args:
        P_a: ``(4, 4)`` or ``(..., 4, 4)`` world pose of foot_a.
        q: ``(..., 5)`` joint vectors.
        cube_centres: ``(M, 3)`` world centres of the obstacle cubes (edge ``L``).
        margin: distance from a cube that counts as a collision (default ``COLLISION_MARGIN_M``;
            a larger one asks for clearance).

    Returns:
        ``(...)`` bool, True where the configuration collides.
    """
    return chain_clearance(P_a, q, cube_centres) < margin


_TILE = np.array(FOOT_PLATE_SIZE_M) / [3.0, 3.0, 1.0]
#: A foot plate as 3 x 3 spheres, one around each tile of the square plate (its half-diagonal).
FOOT_TILE_RADIUS_M = float(np.linalg.norm(_TILE / 2))
#: Tile centres, homogeneous, in the foot's frame (the plate spans z in [0, thickness]: face to arm).
FOOT_TILES = np.array(
    [[x * _TILE[0], y * _TILE[1], FOOT_PLATE_SIZE_M[2] / 2, 1.0] for x in (-1, 0, 1) for y in (-1, 0, 1)]
)


#: foot_b's end of link4's axis in foot_b's frame, which :func:`chain_segments` leaves out: from
#: its tube's end at the plate to ``FOOT_CLEARANCE_M``.
_FOOT_B_AXIS = np.array(
    [[0.0, 0.0, FOOT_PLATE_SIZE_M[2] + PLATE_GAP_M, 1.0], [0.0, 0.0, FOOT_CLEARANCE_M, 1.0]]
)


#: :func:`foot_b_clearance` is exact below this distance (the largest threshold asked of it is a
#: few centimetres: margins plus the swing clearance)
FOOT_B_EXACT_M = 0.1
#: radius about the midpoint of foot_b's checked tube end that holds its plate's tile spheres and the tube
FOOT_B_REACH_M = float(
    max(
        np.linalg.norm(FOOT_TILES[:, :3] - (_FOOT_B_AXIS[0, :3] + _FOOT_B_AXIS[1, :3]) / 2, axis=1).max()
        + FOOT_TILE_RADIUS_M,
        np.linalg.norm(_FOOT_B_AXIS[1, :3] - _FOOT_B_AXIS[0, :3]) / 2 + LINK_RADIUS_M,
    )
)


def foot_b_clearance(P_a: np.ndarray, q: np.ndarray, cube_centres: np.ndarray) -> np.ndarray:
    """``(N,)`` smallest surface distance from foot_b's end (its plate as 3 x 3 tile spheres and
    the end of link4's tube, which :func:`chain_collides` leaves out because a docked plate touches
    its module) to a cube, for postures ``q`` (``(N, 5)``) of the arm rooted at ``P_a``: negative
    inside (exact sphere-box and segment-box distances). The caller leaves out the cubes foot_b
    stands on at the swing's ends. Like :func:`chain_clearance`, exact up to
    :data:`FOOT_B_EXACT_M`: a posture farther than that from every cube gets ``inf``."""
    cubes = np.asarray(cube_centres, dtype=float).reshape(-1, 3)
    q = np.atleast_2d(q)
    best = np.full(len(q), np.inf)
    if len(cubes) == 0:
        return best
    F = np.asarray(P_a, dtype=float) @ fk_batch(q)
    tiles = (F @ FOOT_TILES.T)[:, :3].swapaxes(1, 2)  # (N, 9, 3)
    axis = (F @ _FOOT_B_AXIS.T)[:, :3].swapaxes(1, 2)  # (N, 2, 3)
    # broad phase: the plate and the tube's end lie in a sphere of FOOT_B_REACH_M around the
    # axis' midpoint; a cube whose centre is farther than that plus its half diagonal plus the
    # exact range is out of range of both (most pairs: a swing passes near a few cubes)
    mid = axis.mean(axis=1)
    gap = mid[:, None] - cubes
    reach = FOOT_B_REACH_M + math.sqrt(3) * L / 2 + FOOT_B_EXACT_M
    n, c = np.nonzero(np.einsum("nci,nci->nc", gap, gap) < reach * reach)
    if len(n):
        rel = cubes[c][:, None]
        d_tiles = point_box_distance(tiles[n] - rel, L / 2).min(axis=1) - FOOT_TILE_RADIUS_M
        d_axis = segment_box_distance(axis[n, 0] - cubes[c], axis[n, 1] - cubes[c], L / 2) - LINK_RADIUS_M
        np.minimum.at(best, n, np.minimum(d_tiles, d_axis))
    return best

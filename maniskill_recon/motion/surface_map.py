"""The surface map of a structure (paper section IV.B.1, Algorithm 2) and A* over it.

Nodes are the *free* faces of the modules: face ``I`` (local index) of the module at position ``C``
of the :class:`Configuration` is free when the cell across it is empty. Its node id is the paper's
eq. (2), ``I_num = C * 6 + I``. Two free faces are joined by an edge (weight 1) when the walking arm,
standing with foot_a on one, can dock foot_b on the other: the relative pose has a closed-form IK
solution whose links stay clear of every module (see :func:`chain_collides`).

World frame: lattice cell ``c`` has its centre at ``c * L`` (the anchor cell is centred at the
origin). A foot docked on a face with outward normal ``n`` sits at the face centre with ``z = n``
(the foot's z axis points from the plate into the arm); this is also foot_b's convention in
:func:`~maniskill_recon.kinematics.fk` (at ``q = 0`` foot_b's z is ``-z_a``: both plates face the
arm), so the step from face a to face b is simply ``T = inv(P_a) @ P_b``.

Roll: a foot's x axis can be any of the 4 lattice directions perpendicular to ``n``. The roll joints
j1/j5 turn a full revolution, so today the 4 rolls of foot_b give identical feasibility; all four
are still checked (batched, cheap) so that the map stays correct if the roll limits are narrowed.
foot_a uses its canonical roll; by the arm's foot symmetry that loses nothing while j1 is unlimited.

Updates: after every grab or release the map is **rebuilt** (:meth:`SurfaceMap.update`). The paper
removes the handled cell from the adjacency list; a moved module, however, also frees/blocks faces
of its neighbours and changes the collision test of every step whose links pass near its old or
new cell, which for a 16-module structure is most of the map; a rebuild takes ~50 ms there.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from dataclasses import dataclass
from functools import cache
from typing import Literal

import networkx as nx
import numpy as np

from maniskill_recon.kinematics import LINK_LENGTHS_M, MODULE_EDGE_M, fk_batch, ik_batch
from maniskill_recon.kinematics.constants import (
    ARM_LENGTH_M,
    FOOT_PLATE_SIZE_M,
    HUB_LENGTH_M,
    LINK_RADIUS_M,
    PLATE_GAP_M,
)
from maniskill_recon.model.lattice import Cell
from maniskill_recon.model.orientation import DIRECTION_TUPLES, DIRECTION_VECTORS, ROTATION_FACES
from maniskill_recon.model.spacecraft import Configuration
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
#: Canonical x axis (direction index) of a foot whose z is direction d: +-x -> +y, +-y -> +z, +-z -> +x.
_CANONICAL_X = (1, 4, 1, 4, 0, 0)


def _roll_rotations() -> np.ndarray:
    """``(6, 4, 3, 3)``: foot rotation for normal direction d and roll r (x rotated by r * 90 deg)."""
    out = np.zeros((6, 4, 3, 3))
    for d in range(6):
        n = DIRECTION_VECTORS[d].astype(float)
        x0 = DIRECTION_VECTORS[_CANONICAL_X[d]].astype(float)
        for r, (c, s) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
            x = c * x0 + s * np.cross(n, x0)
            out[d, r] = np.stack([x, np.cross(n, x), n], axis=1)  # y = z cross x: right-handed
    return out


_ROLL_ROT = _roll_rotations()


def face_frames(cells: np.ndarray, directions: np.ndarray, roll: int | np.ndarray = 0) -> np.ndarray:
    """Foot poses ``(N, 4, 4)`` (world) docked on the faces of ``cells`` (``(N, 3)``) with outward
    normals ``directions`` (``(N,)`` direction indices): origin at the face centre, z = normal."""
    d = np.asarray(directions, dtype=np.int64)
    T = np.zeros((len(d), 4, 4))
    T[:, :3, :3] = _ROLL_ROT[d, np.broadcast_to(np.asarray(roll) % 4, d.shape)]
    T[:, :3, 3] = (np.asarray(cells, dtype=float).reshape(-1, 3) + 0.5 * DIRECTION_VECTORS[d]) * L
    T[:, 3, 3] = 1.0
    return T


def face_frame(cell: Cell, direction: int, roll: int = 0) -> np.ndarray:
    """Foot pose (4x4, world) docked on the face of ``cell`` whose outward normal is ``direction``."""
    return face_frames(np.array([cell]), np.array([direction]), roll)[0]


#: The canonical base: foot_a on the +z face of cell (0, 0, 0), roll 0. Every face frame (roll 0)
#: is a lattice isometry away from it.
CANONICAL_BASE = face_frame((0, 0, 0), 4)
#: Relative poses are keyed on a grid of half a cell (face centres lie on it; rotations are 0/+-1).
KEY_SCALE = 2.0 / L


def canonical_cells(frames: np.ndarray, base_cells: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``(B, M, 3)`` integer ``cells`` (``(M, 3)``) seen from each base face (``frames``, roll 0,
    ``(B, 4, 4)``, on the modules at ``base_cells``): the lattice isometry that maps the base onto
    :data:`CANONICAL_BASE` applied to them."""
    rot = frames[:, :3, :3] @ CANONICAL_BASE[:3, :3].T
    return np.rint(np.einsum("bkj,bji->bki", cells[None] - base_cells[:, None], rot)).astype(int)


def _inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)`` (transpose, no general matrix inverse)."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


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


@cache
def max_step_manhattan() -> int:
    """Largest Manhattan distance (lattice units) between the modules of two faces one step apart.

    Enumerated once with IK only (collisions can only remove steps, so this bounds every map):
    foot_a on the +z face of cell 0, foot_b on every face of every cell within reach. Lattice
    rotations map any foot_a face to this one and preserve Manhattan distances.
    """
    r = math.ceil(ARM_LENGTH_M / L) + 1
    axis = np.arange(-r, r + 1)
    cells = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    cells, dirs = np.repeat(cells, 6, axis=0), np.tile(np.arange(6), len(cells))
    T = _inverse(face_frame((0, 0, 0), 4)) @ face_frames(cells, dirs)
    _, valid = ik_batch(T)
    return int(np.abs(cells[valid.any(axis=1)]).sum(axis=1).max())


#: Per relative pose of two faces (keyed on the half-cell grid): the step's (roll, IK branch)
#: slots with a solution, in order, each with its joints and the canonical cells its chain hits.
_STEPS: dict[bytes, tuple[tuple[int, np.ndarray, frozenset[Cell]], ...]] = {}


def _steps_between(T: np.ndarray) -> list[tuple[tuple[int, np.ndarray, frozenset[Cell]], ...]]:
    """For each relative pose ``T`` (``(K, 4, 4)``, roll 0) of foot_b's face in foot_a's: the
    step's slots ``(roll * 4 + branch, q, blocked cells)``. A step's IK and the cubes its chain
    hits depend on the relative pose only (in the canonical frame, where foot_a stands on
    :data:`CANONICAL_BASE`), so each is computed once and memoised (:data:`_STEPS`); a map is then
    one set test per pair: the lattice's few hundred relative poses in reach recur in every
    structure. The 4 rolls of foot_b are ``T`` turned about its normal; the links' positions
    depend on q1..q4 only, so each distinct arm shape is tested once."""
    keys = [k.tobytes() for k in np.rint(T[:, :3, :] * KEY_SCALE).astype(np.int8)]
    missing = list({k: n for n, k in enumerate(keys) if k not in _STEPS}.items())
    if missing:
        idx = np.array([n for _, n in missing])
        rolls = face_frames(np.zeros((4, 3), dtype=int), np.full(4, 4), np.arange(4))
        turn = _inverse(CANONICAL_BASE)[None] @ rolls  # (4, 4, 4): roll r about the face normal
        Tr = T[idx, None] @ turn[None]  # (M, 4 rolls, 4, 4)
        sols, valid = ik_batch(Tr.reshape(-1, 4, 4))
        sols, valid = sols.reshape(len(idx), 16, 5), valid.reshape(len(idx), 16)  # 4 rolls x 4 branches
        k, slot = np.nonzero(valid)
        shape_key = np.column_stack([k, np.round(sols[k, slot, :4], 9)])
        _, first, inverse = np.unique(shape_key, axis=0, return_index=True, return_inverse=True)
        hits = chain_hit_cells(CANONICAL_BASE, sols[k[first], slot[first]])
        per: list[list[tuple[int, np.ndarray, frozenset[Cell]]]] = [[] for _ in idx]
        for kk, ss, u in zip(k.tolist(), slot.tolist(), inverse.reshape(-1).tolist(), strict=True):
            per[kk].append((ss, sols[kk, ss].copy(), hits[u]))
        for (key, _), options in zip(missing, per, strict=True):
            _STEPS[key] = tuple(options)
    return [_STEPS[k] for k in keys]


@dataclass(frozen=True)
class SurfaceMap:
    """Free faces of a configuration and the arm steps between them (see the module docstring).

    Node attributes: ``pos`` (module position C), ``face`` (local face I), ``cell``, ``direction``
    (world direction of the outward normal). Edge attributes: ``weight`` (1), and one
    collision-free step ``q`` from the smaller node id to the larger with foot_b at ``roll``.
    """

    config: Configuration
    exclude: frozenset[int]
    graph: nx.Graph

    @classmethod
    def build(cls, config: Configuration, exclude: Iterable[int] = frozenset()) -> SurfaceMap:
        """Map of ``config`` with the modules at positions ``exclude`` treated as absent."""
        exclude = frozenset(exclude)
        present = [p for p in range(len(config)) if p not in exclude]
        occupied = {config.cells[p] for p in present}
        graph = nx.Graph()
        for p in present:
            cell = config.cells[p]
            for face, d in enumerate(ROTATION_FACES[config.orientations[p]]):
                dx, dy, dz = DIRECTION_TUPLES[d]
                if (cell[0] + dx, cell[1] + dy, cell[2] + dz) not in occupied:
                    graph.add_node(p * 6 + face, pos=p, face=face, cell=cell, direction=d)
        nodes = sorted(graph.nodes)
        if len(nodes) >= 2:
            cls._add_edges(graph, nodes, np.array([config.cells[p] for p in present], dtype=float) * L)
        return cls(config, exclude, graph)

    @staticmethod
    def _add_edges(graph: nx.Graph, nodes: list[int], cube_centres: np.ndarray) -> None:
        """Every pair of free faces within arm reach, with the steps of :func:`_steps_between`:
        the first (roll, IK branch) whose chain is clear of every cube."""
        cells = np.array([graph.nodes[v]["cell"] for v in nodes])
        dirs = np.array([graph.nodes[v]["direction"] for v in nodes])
        frames = face_frames(cells, dirs)  # (N, 4, 4), roll 0
        i, j = np.triu_indices(len(nodes), k=1)
        near = np.linalg.norm(frames[i, :3, 3] - frames[j, :3, 3], axis=1) <= ARM_LENGTH_M + 1e-9
        i, j = i[near], j[near]
        if len(i) == 0:
            return
        T = _inverse(frames[i]) @ frames[j]  # (K, 4, 4): face j seen from face i
        steps = _steps_between(T)
        occupied = np.rint(cube_centres / L).astype(int)
        sources = np.unique(i)
        canon = canonical_cells(frames[sources], cells[sources], occupied)
        occ = {int(s): frozenset(map(tuple, c.tolist())) for s, c in zip(sources, canon, strict=True)}
        for ii, jj, options in zip(i.tolist(), j.tolist(), steps, strict=True):
            for slot, q, blocked in options:
                if blocked.isdisjoint(occ[ii]):
                    graph.add_edge(nodes[ii], nodes[jj], weight=1, q=q.copy(), roll=slot // 4)
                    break

    def update(self, config: Configuration, exclude: Iterable[int] = frozenset()) -> SurfaceMap:
        """The map after a grab/release: a full rebuild (see the module docstring for why)."""
        return SurfaceMap.build(config, exclude)

    # -- queries ---------------------------------------------------------------------------
    @staticmethod
    def node_id(pos: int, face: int) -> int:
        """Eq. (2): ``I_num = C * 6 + I`` (module position C, local face I)."""
        return pos * 6 + face

    def foothold(self, node: int, roll: int = 0) -> np.ndarray:
        """World pose (4x4) of a foot docked on ``node`` (z = outward normal, x per ``roll``)."""
        a = self.graph.nodes[node]
        return face_frame(a["cell"], a["direction"], roll)

    def manhattan(self, a: int, b: int) -> int:
        """The paper's h: Manhattan distance between the two faces' module centres, lattice units."""
        ca, cb = self.graph.nodes[a]["cell"], self.graph.nodes[b]["cell"]
        return sum(abs(x - y) for x, y in zip(ca, cb, strict=True))

    def admissible_h(self, a: int, b: int) -> int:
        """``ceil(manhattan / D)``, D = :func:`max_step_manhattan`: a step cuts Manhattan by <= D.

        D is 8 for walker5 (e.g. onto the downward face of a module 2, 2, 4 cells away), so this h
        is weak but correct, and the bound is not idle: station16's map has a step of Manhattan 7.
        """
        return -(-self.manhattan(a, b) // max_step_manhattan())

    def path(
        self,
        start: int,
        goal: int,
        heuristic: Literal["admissible", "paper"] = "admissible",
        avoid: Collection[tuple[int, int]] = (),
    ) -> list[int]:
        """Shortest foothold sequence from ``start`` to ``goal`` (node ids, both included), by A*.

        The paper's heuristic (Manhattan distance of the module centres) is **not admissible** with
        unit edge weights: one step can cover up to :func:`max_step_manhattan` lattice units (e.g.
        top face to top face three modules along, cost 1 but h = 3), so A* with it may return a
        longer path. The default divides by that bound and rounds up, which is admissible and
        consistent (adjacent nodes differ by at most one), so the path is shortest.
        ``heuristic="paper"`` keeps the paper's version. ``avoid``: edges left out (a step the
        arm cannot swing). Raises ``networkx.NetworkXNoPath`` when the goal cannot be reached.
        """
        h = self.admissible_h if heuristic == "admissible" else self.manhattan
        graph = nx.restricted_view(self.graph, [], list(avoid)) if avoid else self.graph
        return nx.astar_path(graph, start, goal, heuristic=h, weight="weight")

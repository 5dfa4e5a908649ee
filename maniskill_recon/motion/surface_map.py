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

from maniskill_recon.kinematics import LINK_LENGTHS_M, MODULE_EDGE_M, ik_batch
from maniskill_recon.kinematics.constants import (
    ARM_LENGTH_M,
)
from maniskill_recon.model.lattice import Cell
from maniskill_recon.model.orientation import DIRECTION_TUPLES, DIRECTION_VECTORS, ROTATION_FACES
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.motion.arm_geometry import chain_hit_cells

L = MODULE_EDGE_M
A1 = LINK_LENGTHS_M[0]
_LINKS = np.asarray(LINK_LENGTHS_M, dtype=float)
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

"""Exact distances for the planners' collision model: segments, points and boxes.

Everything the arm model needs reduces to two queries, both exact in closed form (no sampling of
a shape, so nothing can slip between two samples of it):

* :func:`segment_box_distance`: a segment (a link's axis, a hub, a degenerate point) against an
  axis-aligned box. The squared distance along the segment is a convex piecewise quadratic whose
  pieces end where the segment crosses a slab plane of the box; each piece's minimum is its
  clamped stationary point, and the smallest of them is the distance.
* :func:`box_box_gap`: the separating-axis test over the 15 axes, signed: how deep two oriented
  boxes penetrate, or a lower bound of how far apart they are.
* :func:`box_box_distance`: two oriented boxes (the carried module against a structure module).
  Zero when they touch or overlap; otherwise the closest pair of
  two disjoint convex polyhedra lies on a vertex and a face or on two edges, so the distance is
  the least of the 16 vertex-box distances and the 144 edge-edge distances.

Tubes (links of radius ``r``) and inflated boxes then follow from ``distance < r + clearance``.
"""

from __future__ import annotations

import numpy as np

#: Unit-cube corners (in half-extents) and its 12 edges as corner index pairs.
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
_EDGES = np.array(
    [(a, b) for a in range(8) for b in range(a + 1, 8) if np.abs(_CORNERS[a] - _CORNERS[b]).sum() == 2]
)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance ``(...)`` from points ``p`` to segments ``a``-``b`` (all ``(..., 3)``, ``a != b``)."""
    d = b - a
    t = np.clip(_dot(p - a, d) / _dot(d, d), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * d), axis=-1)


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance ``(...)`` between segments ``p1``-``q1`` and ``p2``-``q2`` (non-degenerate).

    The closest-point parameters of the two infinite lines, clamped to the segments and
    re-projected (Ericson, *Real-Time Collision Detection*, 5.1.9); parallel segments use s = 0.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, b, c, f = _dot(d1, d1), _dot(d2, d2), _dot(d1, d2), _dot(d1, r), _dot(d2, r)
    denom = a * e - b * b
    parallel = denom <= 1e-12 * a * e
    s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denom), 0.0, 1.0))
    t = (b * s + f) / e
    s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    dist = np.linalg.norm(p1 + s[..., None] * d1 - (p2 + t[..., None] * d2), axis=-1)
    near = parallel & (denom > 0.0)
    if np.any(near):
        # nearly (not exactly) parallel segments: s = 0 is off by up to their deviation from
        # parallel; the closest pair then has an endpoint of one of them, and the four endpoint
        # distances are exact (exactly parallel ones are exact already)
        shape = np.shape(dist)
        P1, Q1, P2, Q2 = (np.broadcast_to(x, (*shape, 3))[near] for x in (p1, q1, p2, q2))
        ends = np.minimum.reduce(
            [
                point_segment_distance(P1, P2, Q2),
                point_segment_distance(Q1, P2, Q2),
                point_segment_distance(P2, P1, Q1),
                point_segment_distance(Q2, P1, Q1),
            ]
        )
        dist = np.array(dist, dtype=float)
        dist[near] = np.minimum(dist[near], ends)
    return dist


def segment_box_distance(a: np.ndarray, b: np.ndarray, half: float | np.ndarray) -> np.ndarray:
    """Distance ``(...)`` from segments ``a``-``b`` (``(..., 3)``, in the box's frame) to the
    axis-aligned box ``[-half, half]^3`` centred at the origin (``half``: scalar or ``(3,)``);
    0 where the segment touches or enters the box. ``a == b`` gives the point-box distance."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    h = np.broadcast_to(np.asarray(half, dtype=float), (3,))
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cross = np.concatenate([(h - a) / d, (-h - a) / d], axis=-1)  # slab-plane crossings (..., 6)
    cross = np.clip(np.where(np.isfinite(cross), cross, 0.0), 0.0, 1.0)
    ends = np.broadcast_to(np.array([0.0, 1.0]), (*cross.shape[:-1], 2))
    t = np.sort(np.concatenate([ends, cross], axis=-1), axis=-1)  # (..., 8)
    lo, hi = t[..., :-1], t[..., 1:]  # the 7 pieces
    mid = 0.5 * (lo + hi)
    p_mid = a[..., None, :] + mid[..., None] * d[..., None, :]  # (..., 7, 3)
    s = np.sign(p_mid)
    active = np.abs(p_mid) > h
    # on a piece the gap of an active axis is alpha + beta t (the face it is outside of is fixed)
    alpha = np.where(active, s * a[..., None, :] - h, 0.0)
    beta = np.where(active, s * d[..., None, :], 0.0)
    bb = (beta * beta).sum(-1)
    ts = np.where(bb > 0.0, -(alpha * beta).sum(-1) / np.where(bb > 0.0, bb, 1.0), mid)
    ts = np.clip(ts, lo, hi)
    p = a[..., None, :] + ts[..., None] * d[..., None, :]
    gap = np.maximum(np.abs(p) - h, 0.0)
    return np.sqrt((gap * gap).sum(-1).min(-1))


def point_box_distance(p: np.ndarray, half: float | np.ndarray) -> np.ndarray:
    """Distance ``(...)`` from points ``p`` (``(..., 3)``, box frame) to the box ``[-half, half]^3``."""
    gap = np.maximum(np.abs(np.asarray(p, dtype=float)) - np.asarray(half, dtype=float), 0.0)
    return np.sqrt((gap * gap).sum(-1))


def box_box_gap(
    Ra: np.ndarray,
    pa: np.ndarray,
    ha: float | np.ndarray,
    Rb: np.ndarray,
    pb: np.ndarray,
    hb: float | np.ndarray,
) -> np.ndarray:
    """Signed separating-axis gap ``(...)`` of oriented boxes (rotations ``(..., 3, 3)`` local ->
    world, centres ``(..., 3)``, half extents scalar or ``(3,)``): the largest separation of their
    projections over the 15 axes (face normals of either, cross products of their edges). Positive:
    the boxes are apart, by at least this much (a lower bound of :func:`box_box_distance`, exact
    when a face normal separates them). Negative: they overlap, and ``-gap`` is the penetration
    depth (the shortest translation that separates them)."""
    Ra, Rb = np.asarray(Ra, dtype=float), np.asarray(Rb, dtype=float)
    ha, hb = (np.broadcast_to(np.asarray(h, dtype=float), (3,)) for h in (ha, hb))
    R = np.swapaxes(Ra, -1, -2) @ Rb  # b's axes in a's frame
    t = np.einsum("...ji,...j->...i", Ra, np.asarray(pb, dtype=float) - np.asarray(pa, dtype=float))
    absR = np.abs(R)
    gaps = [np.abs(t[..., i]) - ha[i] - (hb * absR[..., i, :]).sum(-1) for i in range(3)]
    gaps += [np.abs((t * R[..., :, j]).sum(-1)) - (ha * absR[..., :, j]).sum(-1) - hb[j] for j in range(3)]
    for i in range(3):  # a_i x b_j, in a's frame (0, -R[2, j], R[1, j]) for i = 0 and so on
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            norm = np.sqrt(np.maximum(1.0 - R[..., i, j] ** 2, 0.0))
            ra = ha[i1] * absR[..., i2, j] + ha[i2] * absR[..., i1, j]
            rb = hb[j1] * absR[..., i, j2] + hb[j2] * absR[..., i, j1]
            sep = np.abs(t[..., i2] * R[..., i1, j] - t[..., i1] * R[..., i2, j]) - ra - rb
            # a near-parallel edge pair gives no axis of its own (the face normals cover it)
            gaps.append(np.where(norm > 1e-6, sep / np.where(norm > 1e-6, norm, 1.0), -np.inf))
    return np.max(np.stack(gaps), axis=0)


#: The nine edge-pair axes ``a_i x e_j`` of :func:`cube_gap`: for each, the components ``i1, i2``
#: of the box's frame that it mixes (as in :func:`box_box_gap`).
_I, _J = (np.repeat(np.arange(3), 3), np.tile(np.arange(3), 3))
_I1, _I2, _J1, _J2 = (_I + 1) % 3, (_I + 2) % 3, (_J + 1) % 3, (_J + 2) % 3


def cube_gap(Ra: np.ndarray, d: np.ndarray, half: float) -> np.ndarray:
    """:func:`box_box_gap` of a cube of edge ``2 half`` (rotations
    ``Ra``, ``(N, 3, 3)``) and the axis-aligned lattice cubes at offsets ``d`` (``(N, 3)``, world)
    from its centre: the same 15 separating axes and formulas, all in one batch."""
    R = np.swapaxes(Ra, -1, -2)  # the cube's axes in a's frame
    t = np.einsum("...ji,...j->...i", Ra, d)
    absR = np.abs(R)
    face_a = np.abs(t) - half - (half * absR).sum(-1)
    face_b = np.abs((t[:, :, None] * R).sum(-2)) - (half * absR).sum(-2) - half
    rij = R[:, _I, _J]
    norm = np.sqrt(np.maximum(1.0 - rij**2, 0.0))
    ra = half * absR[:, _I2, _J] + half * absR[:, _I1, _J]
    rb = half * absR[:, _I, _J2] + half * absR[:, _I, _J1]
    sep = np.abs(t[:, _I2] * R[:, _I1, _J] - t[:, _I1] * R[:, _I2, _J]) - ra - rb
    edges = np.where(norm > 1e-6, sep / np.where(norm > 1e-6, norm, 1.0), -np.inf)
    return np.maximum(np.maximum(face_a.max(-1), face_b.max(-1)), edges.max(-1))


def box_box_distance(
    Ra: np.ndarray,
    pa: np.ndarray,
    ha: float | np.ndarray,
    Rb: np.ndarray,
    pb: np.ndarray,
    hb: float | np.ndarray,
) -> np.ndarray:
    """Exact distance ``(...)`` between oriented boxes a and b (rotations ``(..., 3, 3)`` local ->
    world, centres ``(..., 3)``, half extents scalar or ``(3,)``); 0 where they touch or overlap."""
    Ra, Rb = np.asarray(Ra, dtype=float), np.asarray(Rb, dtype=float)
    pa, pb = np.asarray(pa, dtype=float), np.asarray(pb, dtype=float)
    ha, hb = (np.broadcast_to(np.asarray(h, dtype=float), (3,)) for h in (ha, hb))
    shape = np.broadcast_shapes(Ra.shape[:-2], pa.shape[:-1], Rb.shape[:-2], pb.shape[:-1])
    Ra, Rb = np.broadcast_to(Ra, (*shape, 3, 3)), np.broadcast_to(Rb, (*shape, 3, 3))
    pa, pb = np.broadcast_to(pa, (*shape, 3)), np.broadcast_to(pb, (*shape, 3))
    va = np.einsum("...ij,kj->...ki", Ra, _CORNERS * ha) + pa[..., None, :]  # (..., 8, 3) world
    vb = np.einsum("...ij,kj->...ki", Rb, _CORNERS * hb) + pb[..., None, :]

    def to_frame(v: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.einsum("...ji,...kj->...ki", R, v - p[..., None, :])

    d_va = point_box_distance(to_frame(va, Rb, pb), hb).min(-1)
    d_vb = point_box_distance(to_frame(vb, Ra, pa), ha).min(-1)
    ea0, ea1 = va[..., _EDGES[:, 0], None, :], va[..., _EDGES[:, 1], None, :]  # (..., 12, 1, 3)
    eb0, eb1 = vb[..., None, _EDGES[:, 0], :], vb[..., None, _EDGES[:, 1], :]  # (..., 1, 12, 3)
    shape_e = (*shape, 12, 12, 3)
    d_ee = segment_distance(*(np.broadcast_to(x, shape_e) for x in (ea0, ea1, eb0, eb1))).min((-1, -2))
    dist = np.minimum(np.minimum(d_va, d_vb), d_ee)
    return np.where(box_box_gap(Ra, pa, ha, Rb, pb, hb) <= 0.0, 0.0, dist)


def swept_samples(q0: np.ndarray, q1: np.ndarray, reach: np.ndarray, step: float) -> np.ndarray:
    """Samples of the joint line ``q0 -> q1`` close enough that no point of the moving chain
    travels more than ``step`` between two of them: a point at distance ``R_k`` from joint k's
    axis moves at most ``R_k |dq_k|`` when joint k turns by ``dq_k``, so
    ``sum_k R_k |dq_k| <= step`` bounds it (``reach``: the ``R_k``, ``(5,)``)."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    travel = float(np.abs(q1 - q0) @ np.asarray(reach, dtype=float))
    return np.linspace(q0, q1, max(2, int(np.ceil(travel / step)) + 1))


def cell_ranges(lo: np.ndarray, hi: np.ndarray, pad: float, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer cell bounds ``(lo, hi)`` of the lattice cubes (edge ``edge``, centred at
    ``cell * edge``) that meet the axis-aligned boxes ``[lo - pad, hi + pad]``."""
    return np.ceil((lo - pad) / edge - 0.5).astype(int), np.floor((hi + pad) / edge + 0.5).astype(int)


def cell_pairs(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All ``(item index, cell)`` with the cell inside item's integer bounds ``lo..hi`` (``(N, 3)``)."""
    span = int((hi - lo).max(initial=-1)) + 1
    if span <= 0:
        return np.zeros(0, dtype=int), np.zeros((0, 3), dtype=int)
    off = np.stack(np.meshgrid(*[np.arange(span)] * 3, indexing="ij"), -1).reshape(-1, 3)
    cells = lo[:, None, :] + off[None]  # (N, span^3, 3)
    inside = (cells <= hi[:, None, :]).all(-1)
    item, k = np.nonzero(inside)
    return item, cells[item, k]

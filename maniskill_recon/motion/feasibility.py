"""Arm-aware feasibility of high-level moves: can walker5 do this move in one carry?

The lattice model (:mod:`maniskill_recon.model`) only knows whether a move is *legal*; whether the
walking arm can *carry it out* depends on reach and collisions. A move is **executable** when
:func:`~maniskill_recon.motion.handling.plan_handling` finds a collision-free handling path from a
base face the arm can *walk to*; the answers come from the memoised oracle
(:data:`~maniskill_recon.motion.oracle.ORACLE`), which gives plan_handling's answer at a fraction of
its cost once a relative situation has been seen:

* with ``base_node`` given (the surface-map node foot_a stands on now), the walkable faces are the
  nodes of the :class:`~maniskill_recon.motion.surface_map.SurfaceMap` (built on the configuration
  *before* the move, the module still in place) connected to ``base_node``;
* without it, every free face that stays free after the move (plan_handling's own candidate set).

plan_handling's least-joint-travel base is used when it is walkable (so the predicate agrees with
it); otherwise the walkable candidate bases are tried one by one, nearest (fewest steps) first.
"""

from __future__ import annotations

from typing import Any

import networkx as nx

from maniskill_recon.model import Configuration, Move, Plan, Task
from maniskill_recon.model.orientation import DIRECTION_TUPLES, ROTATION_FACES
from maniskill_recon.motion.handling import HandlingSetup
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.motion.surface_map import SurfaceMap


def node_of(config: Configuration, face: tuple[int, int]) -> int:
    """Surface-map node id (eq. 2, ``C * 6 + I``) of the face ``(module id, local face)``."""
    return config.ids.index(face[0]) * 6 + face[1]


def face_of(config: Configuration, node: int) -> tuple[int, int]:
    """``(module id, local face)`` of a surface-map node id."""
    return config.ids[node // 6], node % 6


def _stays_free(config: Configuration, after: Configuration, node: int, moved: int) -> bool:
    """Whether ``node`` can be a base for the move: not on the moved module, free after the move."""
    p, face = divmod(node, 6)
    if p == moved:
        return False
    dx, dy, dz = DIRECTION_TUPLES[ROTATION_FACES[config.orientations[p]][face]]
    c = config.cells[p]
    return (c[0] + dx, c[1] + dy, c[2] + dz) not in set(after.cells) | set(config.cells)


def executable(
    config: Configuration,
    move: Move,
    base_node: int | None = None,
    surface_map: SurfaceMap | None = None,
) -> tuple[bool, str, dict[str, Any]]:
    """Can the arm do ``move`` in one carry from a base face it can walk to?

    Args:
        config: the configuration before the move.
        move: the high-level move.
        base_node: surface-map node foot_a stands on now, or None (the arm may start anywhere).
        surface_map: the map of ``config`` if the caller has it (it is built otherwise).

    Returns:
        ``(ok, reason, details)``. ``reason`` is ``"ok"`` or why not (an illegal move, plan_handling's
        ``"no base face ..."``, or that no walkable base works). ``details`` on success:
        ``setup`` (the :class:`HandlingSetup`), ``base`` ``(module id, face)``, ``base_node``,
        ``walk`` (A* foothold sequence from ``base_node`` to the base, both included) and
        ``walk_steps``; on failure, whatever was found (e.g. the unreachable best base).
    """
    reason = config.illegal_reason(move)
    if reason is not None:
        return False, f"illegal move: {reason}", {}
    try:
        best = ORACLE.plan(config, move)
    except ValueError as err:
        return False, str(err), {}
    best_node = node_of(config, best.base)
    if base_node is None:
        return (
            True,
            "ok",
            dict(setup=best, base=best.base, base_node=best_node, walk=[best_node], walk_steps=0),
        )

    smap = surface_map if surface_map is not None else SurfaceMap.build(config)
    if base_node not in smap.graph:
        return False, f"the arm's base node {base_node} is not a free face of the structure", {}
    hops = nx.single_source_shortest_path_length(smap.graph, base_node)

    def ok(setup: HandlingSetup, node: int) -> tuple[bool, str, dict[str, Any]]:
        walk = smap.path(base_node, node)
        return (
            True,
            "ok",
            dict(setup=setup, base=setup.base, base_node=node, walk=walk, walk_steps=len(walk) - 1),
        )

    if best_node in hops:
        return ok(best, best_node)
    # The least-travel base is cut off from where the arm stands: try the walkable ones, nearest first.
    after = config.apply(move)
    moved = config.ids.index(move.module)
    tried = 0
    for node in sorted(hops, key=lambda n: (hops[n], n)):
        if node == best_node or not _stays_free(config, after, node, moved):
            continue
        tried += 1
        try:
            return ok(ORACLE.plan(config, move, face_of(config, node)), node)
        except ValueError:
            continue
    return (
        False,
        f"no base face walkable from node {base_node} serves {move} (best base {best.base} is not "
        f"reachable on the surface map; {tried} walkable bases tried)",
        dict(best_base=best.base, walkable=len(hops)),
    )


def count_executable(task: Task, plan: Plan) -> dict[str, Any]:
    """Replay ``plan`` and count the moves the arm can execute, walking between moves.

    The arm starts at the first executable move's best base (no walk). After an executed move
    foot_a's base face is the next walk's start (it is free after the move by construction). A move
    that is not executable is still applied, as the lattice plan says (as if done by other means),
    and the arm stays put; if that move covers its foothold the next move is checked without a
    start constraint. Raises ``ValueError`` on an illegal move.

    Returns:
        ``moves``, ``executable`` (count), ``walking_steps`` (total), and ``per_move``: one dict per
        move with ``index``, ``executable``, ``reason``, ``base``, ``walk_steps``.
    """
    config, base = task.initial, None
    per_move: list[dict[str, Any]] = []
    for n, move in enumerate(plan.moves):
        smap = SurfaceMap.build(config) if base is not None else None
        if smap is not None and base not in smap.graph:
            base = None
        ok, reason, det = executable(config, move, base, smap)
        per_move.append(
            dict(
                index=n,
                executable=ok,
                reason=reason,
                base=det.get("base"),
                walk_steps=det.get("walk_steps", 0),
            )
        )
        if ok:
            base = det["base_node"]
        config = config.apply(move)
    return dict(
        moves=len(plan.moves),
        executable=sum(m["executable"] for m in per_move),
        walking_steps=sum(m["walk_steps"] for m in per_move),
        per_move=per_move,
    )

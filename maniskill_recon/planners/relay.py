"""Executable repair of a lattice plan: every move done directly, re-oriented, or through a relay carry.

A lattice plan (``best``'s) fixes an order in which every move is legal and no module gets locked in
(a wrong module that became a cut cell under later arrivals); whether walker5 can do a move in one
carry depends on reach and collisions from a base face it can walk to. The plan is replayed as
absolute goals (module -> cell, orientation) with the arm's base tracked, and a goal the arm cannot
do directly is tried

1. with another final orientation, where the target entry leaves the orientation free (the
   current one first: a carry without rotation has the most grasp faces);
2. as two carries through an intermediate cell (the relay): the module is first put down on a free
   cell touching the structure, nearest to the middle of its start and goal, then docked at the goal.

A relay ends where the direct move would (up to a free orientation), so the rest of the plan stays
legal. A goal that none of this serves is postponed and retried after each later success; what is
left when the plan runs out goes back to the caller (``arm_aware``'s greedy search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from maniskill_recon.model.generators import move_to
from maniskill_recon.model.lattice import Cell, cut_cells, neighbours
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import NUM_ORIENTATIONS, ROTATION_MATRICES
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.planners.base import Deadline

#: re-orientations tried for a goal whose entry leaves the orientation free
ORIENTATION_TRIES = 6
#: intermediate cells tried for a relay (each costs up to two feasibility checks)
RELAY_CELLS = 10
#: orientations tried for the module at the relay cell
RELAY_ORIENTATIONS = 5
#: most feasibility checks (~0.1-0.3 s each) spent on one goal at one state
CHECKS_PER_GOAL = 60


@dataclass
class Carry:
    """One executed carry: the move and :func:`executable`'s details (base, walk, setup)."""

    move: Move
    details: dict[str, Any]


@dataclass
class RepairResult:
    carries: list[Carry]
    config: Configuration
    base: int | None
    relays: int = 0
    reoriented: int = 0
    postponed: list[tuple[int, Cell, int]] = field(default_factory=list)
    checks: int = 0


class RelayChecker:
    """:func:`executable` from where the arm stands, cached by (configuration, move, base).

    ``shared``: another checker whose answers (and surface maps) this one reuses. Each checker
    still counts in ``checks`` the (configuration, move, base) triples new to *it* (the budgets
    of :func:`carry_to` are in these), so sharing changes no search, only what it costs;
    ``computed`` (on the checker that owns the cache) counts the calls of :func:`executable` made.
    """

    def __init__(self, shared: RelayChecker | None = None) -> None:
        self.cache: dict[tuple, tuple[bool, str, dict[str, Any]]] = {} if shared is None else shared.cache
        self.maps: dict[Configuration, SurfaceMap] = {} if shared is None else shared.maps
        self.owner: RelayChecker = self if shared is None else shared.owner
        self.seen: set[tuple] = set()
        self.checks = self.computed = 0

    def full(self, config: Configuration, move: Move, base: int | None) -> tuple[bool, str, dict[str, Any]]:
        """:func:`executable`'s ``(ok, reason, details)`` (the arm anywhere when ``base`` is
        covered)."""
        key = (config, move, base)
        if key not in self.seen:
            self.seen.add(key)
            self.checks += 1
        if key not in self.cache:
            self.owner.computed += 1
            smap = None
            if base is not None:
                smap = self.maps.get(config)
                if smap is None:
                    smap = self.maps[config] = SurfaceMap.build(config)
                if base not in smap.graph:  # the foothold was covered: the arm may start anew
                    base, smap = None, None
            self.cache[key] = executable(config, move, base, smap)
        return self.cache[key]

    def __call__(self, config: Configuration, move: Move, base: int | None) -> tuple[bool, dict[str, Any]]:
        ok, _reason, det = self.full(config, move, base)
        return ok, det


def _goals(task: Task, plan: Plan) -> list[tuple[int, Cell, int]]:
    """The plan as (module id, cell, orientation) goals."""
    config, out = task.initial, []
    for m in plan.moves:
        config = config.apply(m)
        i = config.ids.index(m.module)
        out.append((m.module, config.cells[i], config.orientations[i]))
    return out


def _free_orientation(task: Task, module_type: str, cell: Cell) -> bool:
    entries = task.target.entries
    return any(e.cell == cell and e.type == module_type and e.orientation is None for e in entries)


def _rotation_distance(a: int, b: int) -> float:
    tr = float(ROTATION_MATRICES[a].T.ravel() @ ROTATION_MATRICES[b].ravel())
    return math.acos(max(-1.0, min(1.0, (tr - 1.0) / 2.0)))


def _orientations(task: Task, config: Configuration, i: int, cell: Cell, o_goal: int) -> list[int]:
    if not _free_orientation(task, config.types[i], cell):
        return [o_goal]
    cur = config.orientations[i]
    rest = sorted(range(NUM_ORIENTATIONS), key=lambda o: (_rotation_distance(cur, o), o))
    return list(dict.fromkeys([o_goal, cur, *rest]))[: ORIENTATION_TRIES + 1]


def _relay_cells(config: Configuration, i: int, goal: Cell, task: Task) -> list[Cell]:
    """Free cells touching the structure without module ``i``, nearest to the middle of the carry;
    cells of the target are avoided (a module parked there could be mistaken for settled)."""
    occ = config.occupant()
    start = config.cells[i]
    target_cells = {e.cell for e in task.target.entries}
    mid = [(a + b) / 2 for a, b in zip(start, goal, strict=True)]
    cells = {
        nb
        for j, c in enumerate(config.cells)
        if j != i
        for nb in neighbours(c)
        if nb not in occ and nb != goal and nb not in target_cells
    }
    return sorted(cells, key=lambda c: (math.dist(c, mid), c))[:RELAY_CELLS]


def carry_to(
    task: Task,
    config: Configuration,
    base: int | None,
    goal: tuple[int, Cell, int],
    check: RelayChecker,
    deadline: Deadline,
) -> tuple[list[Carry], str] | None:
    """Carries putting module ``goal[0]`` at ``goal[1:]`` from ``(config, base)`` (see the module doc)
    and how: ``"direct"``, ``"reoriented"`` or ``"relay"``; None when none was found."""
    mid, cell, o_goal = goal
    i = config.ids.index(mid)
    orients = _orientations(task, config, i, cell, o_goal)
    budget = check.checks + CHECKS_PER_GOAL
    for o in orients:
        move = _legal_move(config, i, cell, o)
        if move is None:
            return None
        ok, det = check(config, move, base)
        if ok:
            return [Carry(move, det)], "direct" if o == o_goal else "reoriented"
        if deadline.expired():
            return None
    cur = config.orientations[i]
    # intermediate orientations: keep it, take the goal's, or split the rotation between the carries
    # (a 5-DOF arm cannot turn a module every way in one carry)
    halves = sorted(
        range(NUM_ORIENTATIONS),
        key=lambda o: (max(_rotation_distance(cur, o), _rotation_distance(o, o_goal)), o),
    )
    relay_orients = list(dict.fromkeys([cur, o_goal, *halves]))[:RELAY_ORIENTATIONS]
    cells = _relay_cells(config, i, cell, task)
    for ox in relay_orients:
        for x in cells[: RELAY_CELLS if ox == cur else 4]:  # a turned relay: the nearest cells only
            if deadline.expired() or check.checks >= budget:
                return None
            got = _relay(config, base, i, x, ox, cell, orients, check)
            if got is not None:
                return got, "relay"
    return None


def _legal_move(config: Configuration, i: int, cell: Cell, o: int) -> Move | None:
    """The move docking module ``i`` into ``cell`` with orientation ``o``, or None when illegal."""
    try:
        move = move_to(config, i, cell, o)
    except ValueError:  # the cell does not touch the rest of the structure
        return None
    return move if config.illegal_reason(move) is None else None


def _relay(
    config: Configuration,
    base: int | None,
    i: int,
    x: Cell,
    ox: int,
    cell: Cell,
    orients: list[int],
    check: RelayChecker,
) -> list[Carry] | None:
    """Module ``i`` to ``(x, ox)``, then into ``cell`` (one of ``orients``, in their order up to
    the first that is illegal), both executable.

    The second carry is first asked for from any base: a carry executable from the base the first
    one leaves is executable from some base, so a second carry that no base serves rules the relay
    out before its first carry is checked. This changes no answer, only the cost: on random
    16-module reshapes the first carry was executable in 193 of 346 relays tried and the second
    then in 4 (a first "yes" costs about 0.23 s, a "no from anywhere" 0.05 s)."""
    first = _legal_move(config, i, x, ox)
    if first is None:
        return None
    mid_config = config.apply(first)
    seconds = []
    for o in orients:
        second = _legal_move(mid_config, i, cell, o)
        if second is None:
            break
        seconds.append(second)
    seconds = [m for m in seconds if check(mid_config, m, None)[0]]
    if not seconds:
        return None
    ok, det = check(config, first, base)
    if not ok:
        return None
    for second in seconds:
        ok2, det2 = check(mid_config, second, det["base_node"])
        if ok2:
            return [Carry(first, det), Carry(second, det2)]
    return None


def _locked(config: Configuration, modules: set[int]) -> set[int]:
    """The modules of ``modules`` that are cut cells (cannot be lifted without splitting)."""
    cuts = cut_cells(set(config.cells), config.cells[0])
    return {m for m in modules if config.cells[config.ids.index(m)] in cuts}


def repair(task: Task, plan: Plan, deadline: Deadline, shared: RelayChecker | None = None) -> RepairResult:
    """Replay ``plan`` with executable carries (see the module docstring); ``shared``: a checker
    whose answers to reuse (:class:`RelayChecker`)."""
    check = RelayChecker(shared)
    config, base = task.initial, None
    out = RepairResult([], config, None)
    pending = _goals(task, plan)
    progress = True
    while pending and progress and not deadline.expired():
        progress = False
        for goal in list(pending):
            mid, cell, o_goal = goal
            i = config.ids.index(mid)
            if config.cells[i] == cell and (
                config.orientations[i] == o_goal or _free_orientation(task, config.types[i], cell)
            ):
                pending.remove(goal)  # done already (a relay or re-orientation got it there)
                continue
            got = carry_to(task, config, base, goal, check, deadline)
            if got is None:
                continue
            carries, how = got
            after = config
            for c in carries:
                after = after.apply(c.move)
            # a later goal must not lock in a postponed module (e.g. by docking onto it)
            waiting = {g[0] for g in pending if g is not goal}
            if _locked(after, waiting) - _locked(config, waiting):
                continue
            config = after
            base = carries[-1].details["base_node"]
            out.carries += carries
            out.relays += how == "relay"
            out.reoriented += how == "reoriented"
            pending.remove(goal)
            progress = True
            break  # the plan's order first: retry the postponed goals from the top
    out.config, out.base, out.postponed, out.checks = config, base, pending, check.checks
    return out

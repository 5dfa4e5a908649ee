"""The search of ``arm_aware``: A* over (configuration, where the arm stands), executability checked lazily.

A plan is *executable* when walker5 can do every move in one carry from a base face it can walk to
from where the previous carry left it (:func:`~maniskill_recon.motion.feasibility.executable`,
answered by the memoised oracle). The search:

* **cost** ``g`` = carries + :data:`WALK_WEIGHT` x walking steps (carries first: the weight is
  below one step's share of a carry for any plan of under 1000 steps);
* **heuristic** the lattice lower bound LB (unsatisfied target entries): one carry satisfies at most
  one entry, so LB is admissible and consistent in carries. With ``weight = 1`` (the default up to
  :data:`EXACT_MODULES` modules) ``f = g + LB`` and the first goal taken from the queue has the
  fewest carries of every plan in the move model: ``optimal`` is set. Above that the search is a
  weighted best-first search, ``f = g + weight * h`` with ``h = LB + 0.5 x`` (open target cells no
  module can enter now): ``h`` is not admissible, so these plans carry **no optimality bound**;
  their quality is what the benchmark measures (carries / LB);
* **lazy edges**: a child is queued with its f before anyone asks whether the arm can do the move;
  the executability check (the expensive part) runs only when the child comes off the queue, so
  only the moves the search would follow are ever checked;
* **partial expansion** as in :mod:`.astar`: a state first queues its LB-improving moves, then
  (at f + 1) the neutral ones, then (f + 2) those that un-satisfy a module;
* **states** are keyed by the canonical lattice key plus the orientations of the misplaced modules
  (they change what a carry must turn) and the connected component of the surface map the arm
  stands on: from anywhere in one component the same carries are executable, so two paths to one
  key differ in walking only. Walking is therefore minimised per carry (nearest executable base),
  not over the plan.

**Move model**: the canonical moves of :class:`~.problem.SearchProblem` (a module docks into a
target cell of its type in the entry's orientation, elsewhere it keeps its own), plus, for moves
to a cell that is not a target of the module's type (relays), the module turned into an
orientation of one of its type's open entries, or half-way there (one quarter turn on a shortest
way). When the queue runs empty the search has **exhausted** the move model: no executable plan
exists in it (``info["exhausted"]``), which is a different answer from a time-out
(``info["stopped"] == "time limit"``) or the state limit.

The planner ``arm_aware`` (:mod:`.arm_plan`) runs this search among others, within one budget.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from maniskill_recon.model.orientation import NUM_ORIENTATIONS, ROTATION_MATRICES
from maniskill_recon.model.task import Task
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.planners.base import Deadline
from maniskill_recon.planners.problem import SearchProblem, State, Step

#: Weight of one walking step against one carry in the cost (carries first).
WALK_WEIGHT = 1e-3
#: Up to this many modules the search is exact A* (weight 1): optimal in carries, or exhausted.
EXACT_MODULES = 6
#: The heuristic's weight above that (bounded-suboptimal: at most this many times the optimum).
LARGE_WEIGHT = 3.0


def _angle(a: int, b: int) -> float:
    """Rotation angle (rad) between two lattice orientations."""
    R = ROTATION_MATRICES[a].T @ ROTATION_MATRICES[b]
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def _quarter_turns() -> list[list[int]]:
    """For each orientation, those one quarter turn (90 deg about a lattice axis) away."""
    out = []
    for a in range(NUM_ORIENTATIONS):
        out.append([b for b in range(NUM_ORIENTATIONS) if abs(_angle(a, b) - math.pi / 2) < 1e-6])
    return out


_QUARTER = _quarter_turns()


def relay_orientations(current: int, goals: set[int]) -> list[int]:
    """Orientations a module may take at a relay: its own, those of ``goals``, and one quarter
    turn from ``current`` on a shortest way to one of them (turning it half-way)."""
    out = {current} | goals
    for g in goals:
        d = _angle(current, g)
        out |= {b for b in _QUARTER[current] if _angle(b, g) < d - 1e-6}
    return sorted(out, key=lambda o: (o != current, o))


@dataclass(order=True)
class _Entry:
    f: float
    neg_depth: int
    score: float
    tie: int
    node: Any = field(compare=False)


@dataclass
class _Node:
    state: State
    g: float
    carries: int
    base: int | None  # surface-map node foot_a stands on (None: anywhere, before the first carry)
    parent: _Node | None = None
    step: Step | None = None
    details: dict[str, Any] | None = None
    smap: SurfaceMap | None = None
    phase: int = 0


class ArmSearch:
    """The search of one task (see the module docstring)."""

    def __init__(self, task: Task, weight: float | None = None, max_states: int | None = None) -> None:
        self.task = task
        self.problem = SearchProblem(task)
        self.weight = (
            (1.0 if len(task.initial) <= EXACT_MODULES else LARGE_WEIGHT) if weight is None else weight
        )
        self.max_states = max_states
        self.tie = itertools.count()
        self.checks = 0
        self.refused = 0

    def key(self, node: _Node) -> tuple:
        """Lattice key, misplaced orientations, and the arm's surface-map component."""
        s, p = node.state, self.problem
        loose = tuple(
            (p.type_of[i], c, o)
            for i, (c, o) in enumerate(zip(s.cells, s.orientations, strict=True))
            if not p.satisfies(i, c, o)
        )
        comp = None
        if node.base is not None:
            smap = self._smap(node)
            if node.base in smap.graph:
                faces = nx.node_connected_component(smap.graph, node.base)
                comp = min(smap.graph.nodes[n]["cell"] + (smap.graph.nodes[n]["direction"],) for n in faces)
        return (s.key, tuple(sorted(loose)), comp)

    def _smap(self, node: _Node) -> SurfaceMap:
        if node.smap is None:
            node.smap = SurfaceMap.build(self.problem.configuration(node.state))
        return node.smap

    def _steps(self, s: State, delta: int) -> list[Step]:
        """Moves of one LB class: the canonical ones and, for relays, turned modules."""
        p = self.problem
        steps = list(p.steps(p.expand(s), delta))
        if delta == -1:
            return steps
        satisfied = {
            c for i, (c, o) in enumerate(zip(s.cells, s.orientations, strict=True)) if p.satisfies(i, c, o)
        }
        goals: dict[int, set[int]] = {}
        for cell, (t, o) in p.entry_at.items():
            if o is not None and cell not in satisfied:
                goals.setdefault(t, set()).add(o)
        out = []
        for i, cell, o, d in steps:
            entry = p.entry_at.get(cell)
            if entry is not None and entry[0] == p.type_of[i]:
                out.append((i, cell, o, d))
                continue
            out += [(i, cell, oo, d) for oo in relay_orientations(o, goals.get(p.type_of[i], set()))]
        return out

    def _score(self, node: _Node, step: Step) -> float:
        """Tie-break among equal f and depth, lower first: carries that bring a misplaced module
        nearer an open target cell of its type or move one out of a wrong target cell, then short
        carries to destinations near the arm."""
        s, p = node.state, self.problem
        i, cell = step[0], step[1]
        here = s.cells[i]
        open_t = [
            c
            for c, (t, _o) in p.entry_at.items()
            if t == p.type_of[i] and c not in self._satisfied_cells(s) and c != here
        ]
        before = min((math.dist(here, c) for c in open_t), default=0.0)
        after = min((math.dist(cell, c) for c in open_t), default=0.0)
        wrong = here in p.entry_at and not p.satisfies(i, here, s.orientations[i])
        carry = math.dist(here, cell)
        near = 0.0 if node.base is None else math.dist(s.cells[node.base // 6], cell)
        return (
            (after - before) - (2.0 if wrong and cell not in p.entry_at else 0.0) + 0.1 * carry + 0.01 * near
        )

    def _satisfied_cells(self, s: State) -> set:
        p = self.problem
        return {
            c for i, (c, o) in enumerate(zip(s.cells, s.orientations, strict=True)) if p.satisfies(i, c, o)
        }

    def h(self, s: State) -> float:
        """The heuristic: LB; with ``weight > 1`` also half a carry per open target cell that no
        module can enter now (occupied by a wrong module, or not touching the structure), which
        steers the bounded search towards states where progress is possible."""
        if self.weight == 1.0:
            return float(s.unsatisfied)
        sat, occ = self._satisfied_cells(s), set(s.cells)
        blocked = 0
        for cell in self.problem.entry_at:
            if cell in sat:
                continue
            if cell in occ or not any(
                (cell[0] + dx, cell[1] + dy, cell[2] + dz) in occ
                for dx, dy, dz in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
            ):
                blocked += 1
        return s.unsatisfied + 0.5 * blocked

    def _push(self, f: float, depth: int, score: float, item: Any, heap: list) -> None:
        heapq.heappush(heap, _Entry(f, -depth, score, next(self.tie), item))

    def run(self, deadline: Deadline, bound: int | None = None) -> tuple[_Node | None, dict[str, Any]]:
        """Search until a goal, the queue runs empty (``exhausted``), ``deadline`` or the state limit.

        ``bound``: the carries of a plan already known (branch and bound): only plans with fewer carries
        are searched for, a state whose carries + LB reach it is not queued (LB is admissible), and
        an exhausted queue then proves that no plan of the move model has fewer carries."""
        p = self.problem

        def pruned(carries: int, lb: int) -> bool:
            return bound is not None and carries + lb >= bound

        root = _Node(p.initial, 0.0, 0, None)
        heap: list[_Entry] = []
        self._push(self.weight * self.h(root.state), 0, 0.0, root, heap)
        closed: dict[tuple, float] = {}
        expanded = 0
        while heap:
            if deadline.expired():
                return None, dict(stopped="time limit", expanded=expanded, states=len(closed))
            item = heapq.heappop(heap).node
            if isinstance(item, tuple):  # a lazy edge: (parent, step)
                parent, step = item
                child = self._child(parent, step)
                if child is None:
                    continue
                # a checked child goes before its unchecked siblings of equal f and depth
                self._push(child.g + self.weight * self.h(child.state), child.carries, -math.inf, child, heap)
                continue
            node = item
            if node.phase == 0:
                if p.is_goal(node.state):
                    return node, dict(expanded=expanded, states=len(closed))
                k = self.key(node)
                if closed.get(k, math.inf) <= node.g:
                    continue
                closed[k] = node.g
                if self.max_states is not None and len(closed) > self.max_states:
                    return None, dict(stopped="state limit", expanded=expanded, states=len(closed))
            expanded += 1
            # exact: one LB class per expansion (partial expansion); weighted: all at once, since
            # the weighted h of a child may drop below f(node) + 1 in any class
            deltas = (node.phase - 1,) if self.weight == 1.0 else (-1, 0, 1)
            for delta in deltas:
                for step in self._steps(node.state, delta):
                    # the child's f before its check (its walk is not known yet)
                    h = (
                        node.state.unsatisfied + delta
                        if self.weight == 1.0
                        else self.h(self.problem.apply(node.state, step))
                    )
                    if pruned(node.carries + 1, node.state.unsatisfied + delta):
                        continue
                    f = node.g + 1 + self.weight * h
                    self._push(f, node.carries + 1, self._score(node, step), (node, step), heap)
            later = node.carries + 1, node.state.unsatisfied + node.phase  # the next phase's least
            if self.weight == 1.0 and node.phase < 2 and not pruned(*later):
                nxt = _Node(node.state, node.g, node.carries, node.base, node.parent, node.step, node.details)
                nxt.smap, nxt.phase = node.smap, node.phase + 1
                self._push(node.g + node.state.unsatisfied + node.phase + 1, node.carries, 0.0, nxt, heap)
        return None, dict(exhausted=True, expanded=expanded, states=len(closed))

    def _child(self, parent: _Node, step: Step) -> _Node | None:
        """The child after ``step`` if the arm can do it from where it stands, else None."""
        p = self.problem
        config = p.configuration(parent.state)
        move = p.to_move(parent.state, step)
        base, smap = parent.base, None
        if base is not None:
            smap = self._smap(parent)
            if base not in smap.graph:
                base, smap = None, None  # the foothold was covered: the arm may start anew
        self.checks += 1
        ok, _reason, det = executable(config, move, base, smap)
        if not ok:
            self.refused += 1
            return None
        child_state = p.apply(parent.state, step)
        g = parent.g + 1 + WALK_WEIGHT * det["walk_steps"]
        return _Node(child_state, g, parent.carries + 1, det["base_node"], parent, step, det)


def _path(node: _Node) -> list[_Node]:
    out = []
    while node.parent is not None:
        out.append(node)
        node = node.parent
    return out[::-1]

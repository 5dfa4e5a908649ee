"""``constructive``: a scalable planner that moves each misplaced module about once.

The target is grown outwards from the part already in place while the modules that are not in their
target are taken off the structure from its far side. Every step moves one misplaced module that is
not a cut cell (:class:`~maniskill_recon.model.connectivity.Connectivity` answers that incrementally)
into an empty target cell of its type that touches the rest of the structure, with the target's
orientation, so every step lowers LB by one. Candidates are ranked:

1. a module in a target cell of its own type but wrongly oriented turns in place;
2. a module in a target cell of another type ("blocker") leaves it, nearest the anchor first: the cell
   it frees is one more hole, and blockers left to the end would form cycles of mutual blocking;
3. a module outside the target leaves, farthest from the anchor first (the far side is never a cut).

Among the holes of a type the one nearest the anchor in the target (breadth-first depth) is filled
first, so the target grows from the anchor. When no step lowers LB (a dead end: every module that could
fill an open hole is a cut cell, or no open hole has a type whose modules can leave), a local repair
(:mod:`~maniskill_recon.planners.constructive_repair`) spends one or a few extra moves to open a hole
or free a cut module. Each step costs O(1) amortised cached connectivity answers and heap operations,
so a plan for N modules takes about O(N log N) time plus the repairs.
"""

from __future__ import annotations

import heapq
from collections import deque

import numpy as np

from maniskill_recon.model.connectivity import STEPS, Connectivity, decode, encode
from maniskill_recon.model.lattice import ORIGIN
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import LOCAL_FACE
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners.base import Deadline, PlanResult, register

IN_PLACE, BLOCKER, PARKED, OUTSIDER = 0, 1, 2, 3
SUPPORTED, LOOSE = 0, 1
#: repairs allowed (plus one per 8 modules) before the planner gives up on a task
MAX_REPAIRS = 16
#: dead ends on tasks up to this size that the repair cannot resolve go to the complete greedy search
FALLBACK_MAX_MODULES = 128
#: dead ends on larger tasks: builds started again with the next seeds (other tie-breaks of the
#: ranking), while time is left; the first build that reaches the target is the plan
MAX_RESTARTS = 8
#: A step: (module position, destination key, orientation).
Step = tuple[int, int, int]


def _depths(keys: set[int], start: int) -> dict[int, int]:
    """Breadth-first depth of every key of a face-connected set from ``start``."""
    depth = {start: 0}
    queue = deque([start])
    while queue:
        x = queue.popleft()
        for s in STEPS:
            y = x + s
            if y in keys and y not in depth:
                depth[y] = depth[x] + 1
                queue.append(y)
    return depth


class Builder:
    """The mutable planning state: where every module is, what is placed, the candidate heaps."""

    def __init__(self, task: Task, seed: int = 0) -> None:
        cfg = task.initial
        self.task = task
        self.n = len(cfg)
        names = sorted(set(cfg.types))
        self.ntypes = len(names)
        self.tp = [names.index(t) for t in cfg.types]
        self.key = [encode(c) for c in cfg.cells]
        self.orient = list(cfg.orientations)
        self.occ = {k: i for i, k in enumerate(self.key)}
        self.conn = Connectivity(self.key)
        self.entry = {encode(e.cell): (names.index(e.type), e.orientation) for e in task.target.entries}
        origin = encode(ORIGIN)
        self.tdepth = _depths(set(self.entry), origin)
        idepth = _depths(set(self.key), origin)
        rng = np.random.default_rng(seed)
        # seeded tie-breaks: one random number per module and per target cell, fixed for the run
        self.mtie = rng.random(self.n).tolist()
        self.htie = dict(zip(sorted(self.entry), rng.random(len(self.entry)).tolist(), strict=True))
        self.idepth = [idepth[k] for k in self.key]
        self.placed = [self.satisfies(i, self.key[i], self.orient[i]) for i in range(self.n)]
        self.unsatisfied = self.n - sum(self.placed)
        # the placed core: placed modules joined to the anchor through placed modules (kept as flags;
        # a module leaving a core cell loses its flag, so the flags may under-count, never mislead)
        self.core = [False] * self.n
        self.absorb(0)
        self.version = [0] * self.n
        self.moved = [0] * self.n  # moves of each module so far
        self.cands: list[list[tuple]] = [[] for _ in range(self.ntypes)]
        self.aside: list[list[int]] = [[] for _ in range(self.ntypes)]
        # open holes per tier (SUPPORTED: touching the placed core, else LOOSE) and type
        self.holes: tuple[list[list[tuple[int, float, int]]], ...] = tuple(
            [[] for _ in range(self.ntypes)] for _ in (SUPPORTED, LOOSE)
        )
        self.in_holes: tuple[set[int], set[int]] = (set(), set())
        self.history: list[Step] = []  # (module, the cell it left, its orientation there): for undo()
        self.moves: list[Move] = []
        self.repairs = 0
        for i in range(1, self.n):
            if not self.placed[i]:
                self.push_module(i)
        for k in self.entry:
            self.push_hole(k)

    # -- bookkeeping --------------------------------------------------------------------------
    def satisfies(self, i: int, key: int, orientation: int) -> bool:
        """Would module ``i`` in cell ``key`` with ``orientation`` satisfy that cell's target entry?"""
        e = self.entry.get(key)
        return e is not None and e[0] == self.tp[i] and (e[1] is None or e[1] == orientation)

    def klass(self, i: int) -> tuple[int, float]:
        """Rank of a misplaced module (smaller moves first), from where it stands."""
        e = self.entry.get(self.key[i])
        if e is None:
            return (PARKED, 0.0) if self.moved[i] else (OUTSIDER, -self.idepth[i])
        if e[0] == self.tp[i]:
            return (IN_PLACE, 0.0)
        return (BLOCKER, self.tdepth[self.key[i]])

    def push_module(self, i: int) -> None:
        """Queue misplaced module ``i`` with its current rank (older queue entries become stale)."""
        self.version[i] += 1
        cls, prio = self.klass(i)
        heapq.heappush(self.cands[self.tp[i]], (cls, prio, self.mtie[i], i, self.version[i]))

    def push_hole(self, k: int) -> None:
        """Queue an empty target cell that touches the structure (it becomes an open hole)."""
        if k in self.occ or k not in self.entry or not self.touches(k):
            return
        tier = SUPPORTED if self.supported(k) else LOOSE
        if k not in self.in_holes[tier]:
            self.in_holes[tier].add(k)
            heapq.heappush(self.holes[tier][self.entry[k][0]], (self.tdepth[k], self.htie[k], k))

    def supported(self, k: int) -> bool:
        """Does cell ``k`` touch the placed core? Filling only such holes never builds the target onto
        modules that still have to leave (which would make them cut cells)."""
        occ, core = self.occ, self.core
        return any(core[occ[k + s]] for s in STEPS if k + s in occ)

    def absorb(self, i: int) -> None:
        """Add placed module ``i`` and the placed modules it joins to the core."""
        occ, placed, core = self.occ, self.placed, self.core
        core[i] = True
        stack = [i]
        while stack:
            x = self.key[stack.pop()]
            for s in STEPS:
                j = occ.get(x + s)
                if j is not None and placed[j] and not core[j]:
                    core[j] = True
                    stack.append(j)

    def touches_rest(self, k: int, i: int) -> bool:
        """Does the empty cell ``k`` touch the structure without module ``i``?"""
        occ = self.occ
        return any(occ.get(k + s, i) != i for s in STEPS)

    def touches(self, k: int) -> bool:
        """Does cell ``k`` touch the structure?"""
        return any(k + s in self.occ for s in STEPS)

    def removable(self, i: int) -> bool:
        """May module ``i`` leave its cell (not the anchor, not a cut cell)?"""
        return i != 0 and not self.conn.is_cut(self.key[i])

    def legal(self, i: int, dest: int) -> bool:
        """May module ``i`` move to ``dest`` (its own cell: turn in place)?"""
        if not self.removable(i):
            return False
        return dest == self.key[i] or (dest not in self.occ and self.touches_rest(dest, i))

    # -- choosing a step ----------------------------------------------------------------------
    def top_module(self, t: int) -> tuple | None:
        """The best misplaced module of type ``t`` that may leave now (cut ones are set aside)."""
        heap, aside = self.cands[t], self.aside[t]
        if aside:
            keep = []
            for i in aside:
                if self.placed[i]:
                    continue
                if self.conn.is_cut(self.key[i]):
                    keep.append(i)
                else:
                    self.push_module(i)
            self.aside[t] = keep
        while heap:
            item = heap[0]
            i = item[3]
            if self.placed[i] or item[4] != self.version[i]:
                heapq.heappop(heap)
                continue
            if self.conn.is_cut(self.key[i]):
                heapq.heappop(heap)
                self.aside[t].append(i)
                continue
            return item
        return None

    def top_hole(self, t: int, i: int, tier: int = SUPPORTED) -> int | None:
        """The best open hole of type ``t`` and ``tier`` that module ``i`` may dock into."""
        heap, queued = self.holes[tier][t], self.in_holes[tier]
        skipped = []
        found = None
        while heap:
            k = heap[0][2]
            if k in self.occ or not self.touches(k) or (tier == SUPPORTED and not self.supported(k)):
                heapq.heappop(heap)
                queued.discard(k)  # queued again (in its tier) when a neighbour arrives
                self.push_hole(k)
                continue
            if not self.touches_rest(k, i):
                skipped.append(heapq.heappop(heap))
                continue
            found = k
            break
        for item in skipped:
            heapq.heappush(heap, item)
        return found

    def has_hole(self, t: int) -> bool:
        """Is any hole of type ``t`` queued (possibly stale)?"""
        return bool(self.holes[SUPPORTED][t] or self.holes[LOOSE][t])

    def best_step(self) -> Step | None:
        """The best LB-lowering step (into a supported hole if there is one), or None at a dead end."""
        tops = [(t, self.top_module(t)) for t in range(self.ntypes)]
        for tier in (SUPPORTED, LOOSE):
            best: tuple | None = None
            for t, item in tops:
                if item is None or (best is not None and item[:3] >= best[0]):
                    continue
                i = item[3]
                dest = self.key[i] if item[0] == IN_PLACE else self.top_hole(t, i, tier)
                if dest is not None:
                    best = (item[:3], i, dest)
            if best is not None:
                i, dest = best[1], best[2]
                return (i, dest, self.target_orientation(i, dest))
        return None

    def target_orientation(self, i: int, dest: int) -> int:
        """The orientation ``i`` takes in ``dest``: the entry's if it is for ``i``'s type, else its own."""
        e = self.entry.get(dest)
        if e is not None and e[0] == self.tp[i] and e[1] is not None:
            return e[1]
        return self.orient[i]

    # -- applying a step ----------------------------------------------------------------------
    def apply(self, i: int, dest: int, orientation: int) -> None:
        """Move module ``i`` to the empty (or its own) cell ``dest``; the caller checked legality."""
        self.moves.append(self.file_move(i, dest, orientation))
        self.history.append((i, self.key[i], self.orient[i]))
        self.moved[i] += 1
        self._place(i, dest, orientation)

    def undo(self) -> None:
        """Take the last move back (always legal: the structure without the module is unchanged)."""
        self.moves.pop()
        i, src, orientation = self.history.pop()
        self._place(i, src, orientation)
        self.moved[i] -= 1

    def _place(self, i: int, dest: int, orientation: int) -> None:
        src = self.key[i]
        was = self.placed[i]
        if src != dest:
            self.conn.move(src, dest)
            del self.occ[src]
            self.occ[dest] = i
            self.key[i] = dest
        self.orient[i] = orientation
        now = self.satisfies(i, dest, orientation)
        self.placed[i] = now
        self.unsatisfied += int(was) - int(now)
        self.core[i] = False
        if now and any(self.core[self.occ[x]] for x in self.conn.neighbours(dest)):
            self.absorb(i)
        if src != dest:
            self.push_hole(src)
            for s in STEPS:
                self.push_hole(dest + s)
        if not now:
            self.push_module(i)

    def file_move(self, i: int, dest: int, orientation: int) -> Move:
        """The file-level move: dock onto the first neighbour of ``dest`` (in direction order) but ``i``."""
        for d, s in enumerate(STEPS):
            j = self.occ.get(dest - s)
            if j is not None and j != i:
                return Move.make(
                    self.task.initial.ids[i],
                    self.task.initial.ids[j],
                    LOCAL_FACE[self.orient[j]][d],
                    orientation,
                )
        raise AssertionError("a destination always touches the rest of the structure")

    def plan(self) -> Plan:
        """The moves so far, as a plan of the task."""
        return Plan(self.task.name, list(self.moves))


def build(task: Task, deadline: Deadline, seed: int = 0) -> Builder:
    """Run the constructive planner to the target (or the deadline); returns the final state."""
    from maniskill_recon.planners.constructive_repair import repair_dead_end  # it uses Builder's ranks

    b = Builder(task, seed)
    while b.unsatisfied and not deadline.expired():
        step = b.best_step()
        if step is not None:
            b.apply(*step)
            continue
        b.repairs += 1
        if b.repairs > MAX_REPAIRS + b.n // 8 or not repair_dead_end(b):
            break
    return b


def configuration(b: Builder) -> Configuration:
    """The builder's current configuration (modules in the task's order)."""
    c = b.task.initial
    return Configuration(c.ids, c.types, tuple(decode(k) for k in b.key), tuple(b.orient))


@register("constructive")
def constructive(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """``constructive``: each misplaced module moved about once; thousands of modules in seconds.

    A dead end the local repair cannot resolve is handed, on tasks of at most
    ``FALLBACK_MAX_MODULES`` modules, to the complete ``greedy`` search from where it stands; on
    larger tasks the build starts again from the initial configuration with the next seed, at most
    ``MAX_RESTARTS`` times (``restarts`` in the info; a build that succeeds first is unchanged).
    """
    deadline = Deadline(time_limit)
    b = build(task, deadline, seed)
    lb = task.lower_bound()
    restarts = 0
    while b.unsatisfied and b.n > FALLBACK_MAX_MODULES and restarts < MAX_RESTARTS and not deadline.expired():
        restarts += 1
        b = build(task, deadline, seed + restarts)
    moves = list(b.moves)
    info: dict = {"repairs": b.repairs, "searches": b.conn.searches, "fallback": False, "restarts": restarts}
    if b.unsatisfied and b.n <= FALLBACK_MAX_MODULES and not deadline.expired():
        from maniskill_recon.planners.greedy import greedy

        rest = greedy(Task(task.name, configuration(b), task.target), deadline.remaining(), seed)
        info["fallback"] = True
        if rest.plan is not None:
            moves += rest.plan.moves
            b.unsatisfied = 0
    plan = Plan(task.name, moves) if b.unsatisfied == 0 else None
    if plan is None:
        info["reason"] = (
            "time limit" if deadline.expired() else "a dead end the local repair could not resolve"
        )
    optimal = plan is not None and len(plan.moves) == lb
    return PlanResult("constructive", plan, lb, optimal, deadline.elapsed(), len(moves), info)

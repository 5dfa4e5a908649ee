"""Local repair of the constructive planner's dead ends: one or a few extra moves, then LB steps again.

A dead end of :func:`~maniskill_recon.planners.constructive.build` is a state where no misplaced module
that may leave has an open hole of its type. Its causes, and the candidate repairs, cheapest first:

- *the modules that could fill the open holes are cut cells* (something hangs on them, often through
  the very hole they are meant for). **Shift**: a placed module of the same type elsewhere fills the
  hole, which may reconnect what hung on the cut module; the cut module then takes the cell the shifted
  module left. **Bridge**: a free module (or, failing one, a placed module that comes back later) parks
  on a cell touching both what hangs on the cut module and the rest. **Clear**: what hangs on it (a few
  modules) moves away leaf by leaf and comes back later.
- *no open hole for the modules that can leave*: their holes are occupied by misplaced modules of other
  types (a cycle of mutual blocking). **Open**: park such a blocker on a non-target cell.

A repair costs one or two extra moves (a module that moves twice), a clearing two per cleared module.
The repair search plays a candidate, then LB steps, and keeps them only if LB gets below its value at
the dead end; otherwise it takes them back (:meth:`Builder.undo`) and tries the next one, then pairs
of candidates. Requiring progress past the dead end, not merely an LB step (which may just undo the
repair), makes LB strictly drop from one dead end to the next, so repairs cannot cycle. Candidates are
generated around the dead end only, so a repair costs about what it inspects, not the structure's size.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from maniskill_recon.model.connectivity import CUBE, STEPS
from maniskill_recon.planners.constructive import IN_PLACE

if TYPE_CHECKING:
    from maniskill_recon.planners.constructive import Builder

#: at most this many cells are searched around a module for a parking cell or a module to shift
NEAR_SEARCH = 2048
#: what hangs on a cut module is cleared only when it is at most this many modules
MAX_CLEAR = 6
#: a module that has moved this often is not moved by a repair again (no module shuttles back and forth)
MAX_MOVES = 3
#: first-level candidates that get a second move tried after them
MAX_FIRST = 24
#: candidates looked at per level
MAX_CANDIDATES = 64

#: A candidate repair: plays its moves and returns how many, or None (nothing played).
Candidate = Callable[["Builder"], "int | None"]


def _steps(*steps: tuple[int, int]) -> Candidate:
    """A candidate of fixed (module, destination) moves; each is checked for legality when played."""

    def play(b: Builder) -> int | None:
        done = 0
        for i, dest in steps:
            if not b.legal(i, dest):
                for _ in range(done):
                    b.undo()
                return None
            b.apply(i, dest, b.target_orientation(i, dest))
            done += 1
        return done

    return play


def park_cells(
    b: Builder, i: int, limit: int = 4, avoid: frozenset[int] = frozenset(), start: int | None = None
) -> list[int]:
    """Up to ``limit`` non-target empty cells next to the structure without module ``i``, near ``i``.

    A cell must touch an occupied cell outside ``avoid`` (and not ``i``) and is not in ``avoid``
    itself; the search starts at ``start`` (default: ``i``'s cell). Cells touching more of the
    structure come first: a parked module there bridges instead of hanging.
    """
    start = b.key[i] if start is None else start
    seen = {start}
    queue = deque([start])
    found: list[tuple[int, int, int]] = []
    mine = b.key[i]
    while queue and len(seen) < NEAR_SEARCH and len(found) < 3 * limit:
        x = queue.popleft()
        for s in STEPS:
            y = x + s
            if y in seen:
                continue
            seen.add(y)
            if y in b.occ:
                queue.append(y)
            elif y not in b.entry and y not in avoid:
                touching = sum(y + u != mine and y + u in b.occ and y + u not in avoid for u in STEPS)
                if touching:
                    found.append((-touching, len(found), y))
    return [y for *_, y in sorted(found)[:limit]]


def park_cell(b: Builder, i: int, avoid: frozenset[int] = frozenset()) -> int | None:
    cells = park_cells(b, i, 1, avoid)
    return cells[0] if cells else None


def _placed_near(
    b: Builder, start: int, t: int | None, limit: int, exclude: frozenset[int] = frozenset()
) -> list[int]:
    """Up to ``limit`` placed modules (of type ``t``, or any) that may leave, nearest ``start`` first."""
    seen = {start}
    queue = deque([start])
    out: list[int] = []
    while queue and len(seen) < NEAR_SEARCH and len(out) < limit:
        x = queue.popleft()
        for s in STEPS:
            y = x + s
            j = b.occ.get(y)
            if j is None or y in seen:
                continue
            seen.add(y)
            queue.append(y)
            if (
                j
                and b.placed[j]
                and (t is None or b.tp[j] == t)
                and y not in exclude
                and b.moved[j] < MAX_MOVES
                and b.removable(j)
            ):
                out.append(j)
    return out


def _open_holes(b: Builder, t: int, limit: int) -> list[int]:
    """Up to ``limit`` open holes of type ``t``, best first (the heap is left as it was)."""
    heap = sorted(b.holes[0][t] + b.holes[1][t])[: 4 * limit]
    return list(dict.fromkeys(k for _d, _r, k in heap if k not in b.occ and b.touches(k)))[:limit]


def _cut_modules(b: Builder) -> list[int]:
    """Misplaced cut modules that could be placed (an open hole of their type, or turn in place)."""
    out = [
        i
        for t in range(b.ntypes)
        for i in b.aside[t]
        if not b.placed[i] and (b.has_hole(t) or b.klass(i)[0] == IN_PLACE)
    ]
    return sorted(set(out), key=lambda i: (b.klass(i), b.mtie[i]))


def _sides(b: Builder, i: int, limit: int) -> list[set[int]] | None:
    """The parts hanging on module ``i`` (the components without it but the anchor's), if small."""
    found = b.conn.parts_without(b.key[i])
    if found is None:
        return None
    parts, larger = found
    origin = b.key[0]
    if larger and any(origin in p for p in parts):
        return None  # the anchor's part is small and a large one hangs on the module
    sides = [p for p in parts if origin not in p]
    return sides if sum(map(len, sides)) <= limit else None


def _free_modules(b: Builder, exclude: set[int]) -> list[int]:
    """Misplaced modules that may leave now (one per type), outside the cells ``exclude``."""
    out = []
    for t in range(b.ntypes):
        item = b.top_module(t)
        if item is not None and b.key[item[3]] not in exclude and b.moved[item[3]] < MAX_MOVES:
            out.append(item[3])
    return out


def _shift(b: Builder) -> Iterator[Candidate]:
    for i in _cut_modules(b):
        t = b.tp[i]
        for h in _open_holes(b, t, 4):
            for p in _placed_near(b, h, t, 3):
                yield _steps((p, h))


def _bridge_cells(b: Builder, v: int, sides: list[set[int]] | None) -> list[int]:
    """Empty cells a parked module would join a part hanging on ``v`` to the rest from."""
    cells: dict[int, int] = {}
    if sides:
        for side in sorted(sides, key=len):
            for c in side:
                for s in STEPS:
                    x = c + s
                    if x in b.occ or x == v or x in cells:
                        continue
                    rest = sum(x + u in b.occ and x + u != v and x + u not in side for u in STEPS)
                    if rest:
                        cells[x] = -(rest + 1)
    else:  # the parts are too large to list: cells of the cube around v that touch two modules
        for o in CUBE:
            x = v + o
            touching = sum(x + u != v and x + u in b.occ for u in STEPS)
            if x not in b.occ and touching >= 2:
                cells[x] = -touching
    return sorted(cells, key=lambda x: (cells[x], x))


def _bridge(b: Builder) -> Iterator[Candidate]:
    for i in _cut_modules(b):
        v = b.key[i]
        sides = _sides(b, i, NEAR_SEARCH)
        exclude = frozenset(set().union(*sides) | {v}) if sides else frozenset({v})
        for x in _bridge_cells(b, v, sides)[:6]:
            movers = [w for w in _free_modules(b, set(exclude))] + _placed_near(b, x, None, 2, exclude)
            for w in movers:
                yield _steps((w, x))


def _clear(b: Builder) -> Iterator[Candidate]:
    for i in _cut_modules(b):
        sides = _sides(b, i, MAX_CLEAR)
        if sides and sum(map(len, sides)) <= MAX_CLEAR:
            yield _clear_sides(set().union(*sides), b.key[i])


def _clear_sides(side: set[int], v: int) -> Candidate:
    """Move the modules hanging on the cut cell ``v`` away, leaf first, onto cells held by the rest."""

    def play(b: Builder) -> int | None:
        left, done = set(side), 0
        while left:
            leaves = [
                b.occ[c] for c in sorted(left) if b.moved[b.occ[c]] < MAX_MOVES and b.removable(b.occ[c])
            ]
            if not leaves:
                break
            j = leaves[0]
            avoid = frozenset(left | {v})
            hole = b.top_hole(b.tp[j], j)
            if (
                hole is not None
                and hole not in avoid
                and any(hole + u in b.occ and hole + u not in avoid for u in STEPS)
            ):
                dest = hole
            else:
                cells = park_cells(b, j, 1, avoid, start=v)
                if not cells:
                    break
                dest = cells[0]
            if not b.legal(j, dest):
                break
            left.discard(b.key[j])
            b.apply(j, dest, b.target_orientation(j, dest))
            done += 1
        if left:
            for _ in range(done):
                b.undo()
            return None
        return done

    return play


def _open(b: Builder) -> Iterator[Candidate]:
    ready = {t for t in range(b.ntypes) if b.top_module(t) is not None}
    blockers = []
    for k, (t, _o) in b.entry.items():
        j = b.occ.get(k)
        if t in ready and j is not None and not b.placed[j] and b.moved[j] < MAX_MOVES and b.removable(j):
            blockers.append((b.tdepth[k], b.mtie[j], j))
    for _d, _r, j in sorted(blockers)[:8]:
        for dest in park_cells(b, j):
            yield _steps((j, dest))


def _park(b: Builder) -> Iterator[Candidate]:
    for w in _free_modules(b, set()):
        for dest in park_cells(b, w):
            yield _steps((w, dest))


def candidates(b: Builder) -> list[Candidate]:
    """Candidate repairs at the current dead end, cheapest kinds first."""
    out: list[Candidate] = []
    for gen in (_shift, _open, _bridge, _clear, _park):
        for cand in gen(b):
            out.append(cand)
            if len(out) >= MAX_CANDIDATES:
                return out
    return out


def _works(b: Builder, cand: Candidate, goal: int) -> bool:
    """Play ``cand`` and then LB steps; keep them if LB gets below ``goal``, else take all back.

    Requiring progress past the dead end (not merely an LB step after the repair, which may just
    undo it) is what makes repairs terminate: LB strictly drops from one dead end to the next.
    """
    n = cand(b)
    if n is None:
        return False
    while b.unsatisfied >= goal:
        step = b.best_step()
        if step is None:
            break
        b.apply(*step)
        n += 1
    if b.unsatisfied < goal:
        return True
    for _ in range(n):
        b.undo()
    return False


def repair_dead_end(b: Builder) -> bool:
    """Spend a few moves to leave a dead end; False if no single candidate or pair of them does."""
    goal = b.unsatisfied
    first = candidates(b)
    if any(_works(b, c, goal) for c in first):
        return True
    for c in first[:MAX_FIRST]:
        n = c(b)
        if n is None:
            continue
        if any(_works(b, c2, goal) for c2 in candidates(b)):
            return True
        for _ in range(n):
            b.undo()
    return False

"""A fast search representation of one reconfiguration task, shared by all search planners.

Moves are generated per (module, destination cell). The orientation is chosen canonically: the
target's orientation when the destination is a target cell of the module's type, otherwise the
module keeps its orientation. This loses nothing: orientation never affects legality, and only the
final placement of a module has to satisfy its entry, so any plan can be rewritten into a canonical
one with the same number of moves.

Moves come in three classes by how they change LB: ``-1`` (a misplaced module into a target cell
of its type, or re-oriented in place), ``0`` and ``+1`` (a satisfied module moved off its entry).
Planners ask for one class at a time, which is what makes partial-expansion A* and beam search cheap.

States that differ only by a permutation of same-type modules, or by the orientation of modules
whose orientation cannot matter any more, share one key (``State.key``): the planners' duplicate test.
"""

from __future__ import annotations

from bisect import bisect_left, insort
from collections.abc import Iterator
from dataclasses import dataclass

from maniskill_recon.model.lattice import ORIGIN, Cell, cut_cells, neighbours
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import LOCAL_FACE, NEIGHBOUR_DIRECTION
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Task

#: A move in search form: (module position i, destination cell, orientation, change of LB).
Step = tuple[int, Cell, int, int]
Token = tuple[int, Cell, bool]


@dataclass(frozen=True)
class State:
    """Module positions and orientations (indexed like the task's configuration), LB and canonical key."""

    cells: tuple[Cell, ...]
    orientations: tuple[int, ...]
    unsatisfied: int
    key: tuple[Token, ...]


@dataclass
class Expansion:
    """What move generation needs to know about one state, computed once per state."""

    state: State
    removable: list[int]
    here: list[bool]  # module i satisfies the entry of its cell
    valid: dict[int, list[Cell]]  # removable i -> empty cells it may dock into (its own cell excluded)


class SearchProblem:
    """Static data of a task plus the successor function on :class:`State`."""

    def __init__(self, task: Task) -> None:
        self.task = task
        config = task.initial
        self.n = len(config)
        self.ids = config.ids
        type_names = sorted(set(config.types))
        self.type_of: tuple[int, ...] = tuple(type_names.index(t) for t in config.types)
        self.entry_at: dict[Cell, tuple[int, int | None]] = {
            e.cell: (type_names.index(e.type), e.orientation) for e in task.target.entries
        }
        self.initial = self.make_state(config.cells, config.orientations)

    # -- state basics -----------------------------------------------------------------------
    def satisfies(self, i: int, cell: Cell, orientation: int) -> bool:
        entry = self.entry_at.get(cell)
        return (
            entry is not None
            and entry[0] == self.type_of[i]
            and (entry[1] is None or entry[1] == orientation)
        )

    def make_state(self, cells: tuple[Cell, ...], orientations: tuple[int, ...]) -> State:
        toks = [
            (self.type_of[i], c, self.satisfies(i, c, o))
            for i, (c, o) in enumerate(zip(cells, orientations, strict=True))
        ]
        unsat = self.n - sum(t[2] for t in toks)
        return State(tuple(cells), tuple(orientations), unsat, tuple(sorted(toks)))

    @staticmethod
    def is_goal(s: State) -> bool:
        return s.unsatisfied == 0

    def apply(self, s: State, step: Step) -> State:
        i, cell, o, delta = step
        cells = list(s.cells)
        orientations = list(s.orientations)
        t = self.type_of[i]
        old = (t, cells[i], self.satisfies(i, cells[i], orientations[i]))
        cells[i] = cell
        orientations[i] = o
        key = list(s.key)
        del key[bisect_left(key, old)]
        insort(key, (t, cell, self.satisfies(i, cell, o)))
        return State(tuple(cells), tuple(orientations), s.unsatisfied + delta, tuple(key))

    # -- successors -------------------------------------------------------------------------
    def expand(self, s: State) -> Expansion:
        occ = set(s.cells)
        counts: dict[Cell, int] = {}
        for c in s.cells:
            for nb in neighbours(c):
                if nb not in occ:
                    counts[nb] = counts.get(nb, 0) + 1
        cuts = cut_cells(occ, ORIGIN)
        removable = [i for i in range(1, self.n) if s.cells[i] not in cuts]
        here = [self.satisfies(i, c, o) for i, (c, o) in enumerate(zip(s.cells, s.orientations, strict=True))]
        valid = {}
        for i in removable:
            near = set(neighbours(s.cells[i]))
            # a cell touched only by module i would leave it floating once i has moved there
            valid[i] = [c for c, k in counts.items() if k > 1 or c not in near]
        return Expansion(s, removable, here, valid)

    def steps(self, x: Expansion, delta: int) -> Iterator[Step]:
        """Canonical legal moves of one LB class ``delta`` in {-1, 0, +1}; no in-place no-ops."""
        s = x.state
        for i in x.removable:
            here = x.here[i]
            if (delta == -1 and here) or (delta == 1 and not here):
                continue  # LB can only drop by moving a misplaced module, only rise by moving a placed one
            t = self.type_of[i]
            oi = s.orientations[i]
            for c in x.valid[i]:
                entry = self.entry_at.get(c)
                match = entry is not None and entry[0] == t
                d = (1 if here else 0) - (1 if match else 0)
                if d == delta:
                    yield (i, c, entry[1] if match and entry[1] is not None else oi, d)
            if delta == -1 and not here:
                entry = self.entry_at.get(s.cells[i])
                if entry is not None and entry[0] == t:
                    yield (i, s.cells[i], entry[1], -1)  # re-orient in place

    def all_steps(self, s: State) -> Iterator[Step]:
        x = self.expand(s)
        for delta in (-1, 0, 1):
            yield from self.steps(x, delta)

    # -- conversion back to file moves ----------------------------------------------------------
    def to_move(self, s: State, step: Step) -> Move:
        """The file-level move for ``step``: dock onto the lowest-id neighbour of the destination."""
        i, cell, o, _ = step
        occ = {c: j for j, c in enumerate(s.cells)}
        for j in sorted(occ[nb] for nb in neighbours(cell) if nb in occ and occ[nb] != i):
            d = NEIGHBOUR_DIRECTION[tuple(a - b for a, b in zip(cell, s.cells[j], strict=True))]
            return Move.make(self.ids[i], self.ids[j], LOCAL_FACE[s.orientations[j]][d], o)
        raise AssertionError("a destination always touches the rest of the structure")

    def to_plan(self, steps: list[Step]) -> Plan:
        s = self.initial
        moves = []
        for st in steps:
            moves.append(self.to_move(s, st))
            s = self.apply(s, st)
        return Plan(self.task.name, moves)

    def configuration(self, s: State) -> Configuration:
        c = self.task.initial
        return Configuration(c.ids, c.types, s.cells, s.orientations)

"""Targets, tasks and plans (in memory). File parsing and validation live in :mod:`.files`."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from maniskill_recon.model.lattice import Cell
from maniskill_recon.model.moves import Move
from maniskill_recon.model.spacecraft import Configuration


@dataclass(frozen=True)
class TargetEntry:
    """One target cell: a module of ``type`` must sit in ``cell``, with ``orientation`` unless it is None."""

    type: str
    cell: Cell
    orientation: int | None = None

    def satisfied_by(self, module_type: str, orientation: int) -> bool:
        return module_type == self.type and (self.orientation is None or self.orientation == orientation)


@dataclass(frozen=True)
class Target:
    """A target configuration. Modules of one type are interchangeable."""

    entries: tuple[TargetEntry, ...]

    def satisfied(self, config: Configuration) -> list[bool]:
        """For each entry: does the module in its cell (if any) satisfy it?"""
        occ = config.occupant()
        flags = []
        for e in self.entries:
            n = occ.get(e.cell)
            flags.append(n is not None and e.satisfied_by(config.types[n], config.orientations[n]))
        return flags

    def lower_bound(self, config: Configuration) -> int:
        """LB: entries not yet satisfied. Each move satisfies at most one entry, so LB <= optimal moves."""
        return sum(not s for s in self.satisfied(config))

    def is_reached(self, config: Configuration) -> bool:
        return all(self.satisfied(config))

    def type_counts(self) -> Counter[str]:
        return Counter(e.type for e in self.entries)


@dataclass(frozen=True)
class Task:
    """A reconfiguration task: move ``initial`` to ``target``."""

    name: str
    initial: Configuration
    target: Target

    @property
    def num_modules(self) -> int:
        return len(self.initial)

    def lower_bound(self) -> int:
        return self.target.lower_bound(self.initial)


@dataclass
class Plan:
    """A move sequence for the task called ``task``."""

    task: str
    moves: list[Move] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.moves)

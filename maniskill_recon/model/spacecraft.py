"""The reference model of a spacecraft configuration and of move legality.

This is the specification that every faster implementation (planner states, the batched torch
environment) is tested against. It favours clarity over speed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.lattice import ORIGIN, Cell, cut_cells, is_connected
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import (
    DIRECTION_TUPLES,
    ROTATION_FACES,
    orientation_from_faces,
    orientation_to_faces,
)

ANCHOR_ID = 0


@dataclass(frozen=True)
class Configuration:
    """Modules on the lattice: ``ids[n]`` has ``types[n]``, sits in ``cells[n]`` with ``orientations[n]``.

    Modules are kept sorted by id, so the anchor (id 0) is always at position 0.
    """

    ids: tuple[int, ...]
    types: tuple[str, ...]
    cells: tuple[Cell, ...]
    orientations: tuple[int, ...]

    def __post_init__(self) -> None:
        if list(self.ids) != sorted(self.ids):
            raise ValueError("Configuration modules must be sorted by id")

    @classmethod
    def from_modules(cls, modules: Sequence[tuple[int, str, Cell, int]]) -> Configuration:
        ordered = sorted(modules, key=lambda m: m[0])
        return cls(
            tuple(m[0] for m in ordered),
            tuple(m[1] for m in ordered),
            tuple(tuple(m[2]) for m in ordered),  # type: ignore[misc]
            tuple(m[3] for m in ordered),
        )

    # -- queries ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.ids)

    def index_of(self, module_id: int) -> int | None:
        try:
            return self.ids.index(module_id)
        except ValueError:
            return None

    def occupant(self) -> dict[Cell, int]:
        """Map from occupied cell to module position."""
        return {c: n for n, c in enumerate(self.cells)}

    def removable_ids(self) -> list[int]:
        """Ids of the modules that may be detached: not the anchor and not a cut cell."""
        cuts = cut_cells(set(self.cells), self.cells[0])
        return [
            mid for mid, c in zip(self.ids, self.cells, strict=True) if mid != ANCHOR_ID and c not in cuts
        ]

    def destination(self, move: Move) -> Cell | None:
        """The cell a move docks into, or None when ``onto``/``face`` do not name one."""
        j = self.index_of(move.onto)
        if j is None or not 0 <= move.face < 6:
            return None
        dx, dy, dz = DIRECTION_TUPLES[ROTATION_FACES[self.orientations[j]][move.face]]
        x, y, z = self.cells[j]
        return (x + dx, y + dy, z + dz)

    # -- legality --------------------------------------------------------------------------
    def illegal_reason(self, move: Move) -> str | None:
        """None if ``move`` is legal here, else a short reason (the text after ``move N: ``)."""
        i = self.index_of(move.module)
        if move.module == ANCHOR_ID:
            return "module 0 is the anchor and never moves"
        if i is None:
            return f"module {move.module} does not exist"
        j = self.index_of(move.onto)
        if j is None:
            return f"module {move.onto} (onto) does not exist"
        if move.module == move.onto:
            return f"module {move.module} cannot dock onto itself"
        if not 0 <= move.face < 6:
            return f"face {move.face} is not in 0..5"
        try:
            orientation_from_faces(move.faces)
        except ReconError as err:
            return f"invalid orientation: {err}"
        rest = [c for n, c in enumerate(self.cells) if n != i]
        if not is_connected(rest):
            return f"removing module {move.module} splits the structure"
        dest = self.destination(move)
        assert dest is not None
        occupant = self.occupant().get(dest)
        if occupant is not None and occupant != i:
            return f"destination cell {list(dest)} is occupied by module {self.ids[occupant]}"
        return None

    def apply(self, move: Move) -> Configuration:
        """The configuration after a legal move (raises ValueError for an illegal one)."""
        reason = self.illegal_reason(move)
        if reason is not None:
            raise ValueError(reason)
        return self.apply_unchecked(move)

    def apply_unchecked(self, move: Move) -> Configuration:
        i = self.ids.index(move.module)
        dest = self.destination(move)
        assert dest is not None
        cells = list(self.cells)
        orientations = list(self.orientations)
        cells[i] = dest
        orientations[i] = orientation_from_faces(move.faces)
        return Configuration(self.ids, self.types, tuple(cells), tuple(orientations))

    def legal_moves(self) -> list[Move]:
        """Every legal move, all 24 orientations each (for tests and small instances)."""
        moves = []
        occ = self.occupant()
        for mid in self.removable_ids():
            i = self.ids.index(mid)
            for j, onto in enumerate(self.ids):
                if j == i:
                    continue
                for face in range(6):
                    dx, dy, dz = DIRECTION_TUPLES[ROTATION_FACES[self.orientations[j]][face]]
                    x, y, z = self.cells[j]
                    o = occ.get((x + dx, y + dy, z + dz))
                    if o is None or o == i:
                        moves.extend(Move.make(mid, onto, face, r) for r in range(len(ROTATION_FACES)))
        return moves

    def is_valid_structure(self) -> bool:
        """Invariants: anchor at the origin, no two modules in one cell, face-connected."""
        return (
            self.ids[0] == ANCHOR_ID
            and self.cells[0] == ORIGIN
            and len(set(self.cells)) == len(self.cells)
            and is_connected(self.cells)
        )

    def to_modules(self) -> list[dict]:
        return [
            {"id": mid, "type": t, "cell": list(c), "faces": orientation_to_faces(o)}
            for mid, t, c, o in zip(self.ids, self.types, self.cells, self.orientations, strict=True)
        ]

"""Graph facts about sets of lattice cells: face-adjacency, connectivity and cut cells.

Everything here works on plain ``(x, y, z)`` integer tuples so that the reference model, the
planners and the tests share one implementation.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Iterator

Cell = tuple[int, int, int]
ORIGIN: Cell = (0, 0, 0)
NEIGHBOUR_OFFSETS: tuple[Cell, ...] = ((1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def neighbours(cell: Cell) -> Iterator[Cell]:
    """The six face-adjacent cells, in direction order ``+x +y -x -y +z -z``."""
    x, y, z = cell
    for dx, dy, dz in NEIGHBOUR_OFFSETS:
        yield (x + dx, y + dy, z + dz)


def is_connected(cells: Collection[Cell]) -> bool:
    """True iff the cells form one face-connected piece (an empty set counts as connected)."""
    cell_set = set(cells)
    if not cell_set:
        return True
    start = next(iter(cell_set))
    seen = {start}
    stack = [start]
    while stack:
        for nb in neighbours(stack.pop()):
            if nb in cell_set and nb not in seen:
                seen.add(nb)
                stack.append(nb)
    return len(seen) == len(cell_set)


def cut_cells(cells: Collection[Cell], root: Cell = ORIGIN) -> set[Cell]:
    """Cells whose removal splits the face-connected set ``cells`` (its articulation points).

    Iterative Tarjan from ``root``; the set must be connected and contain ``root``.
    """
    cell_set = cells if isinstance(cells, (set, frozenset, dict)) else set(cells)
    disc: dict[Cell, int] = {root: 0}
    low: dict[Cell, int] = {root: 0}
    cuts: set[Cell] = set()
    root_children = 0
    stack: list[tuple[Cell, Cell | None, Iterator[Cell]]] = [(root, None, neighbours(root))]
    counter = 1
    while stack:
        node, parent, it = stack[-1]
        advanced = False
        for nb in it:
            if nb not in cell_set:
                continue
            if nb not in disc:
                disc[nb] = low[nb] = counter
                counter += 1
                stack.append((nb, node, neighbours(nb)))
                advanced = True
                break
            if nb != parent and disc[nb] < low[node]:
                low[node] = disc[nb]
        if advanced:
            continue
        stack.pop()
        if parent is not None:
            if low[node] < low[parent]:
                low[parent] = low[node]
            if parent == root:
                root_children += 1
            elif low[node] >= disc[parent]:
                cuts.add(parent)
    if root_children > 1:
        cuts.add(root)
    return cuts


def frontier(cells: Collection[Cell]) -> set[Cell]:
    """Empty cells face-adjacent to at least one of ``cells``."""
    cell_set = cells if isinstance(cells, (set, frozenset, dict)) else set(cells)
    return {nb for c in cell_set for nb in neighbours(c) if nb not in cell_set}


def bounding_box(cells: Iterable[Cell]) -> tuple[Cell, Cell]:
    """Component-wise minimum and maximum of a non-empty set of cells."""
    xs, ys, zs = zip(*cells, strict=True)
    return (min(xs), min(ys), min(zs)), (max(xs), max(ys), max(zs))

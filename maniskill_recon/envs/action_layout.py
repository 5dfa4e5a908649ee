"""The discrete action layout of ``SpacecraftReconfig-v1``.

An action is the move (i, j, k, o): module position ``i`` is docked next to module position ``j``
across ``j``'s local face ``k`` with orientation index ``o`` (see :mod:`maniskill_recon.model.orientation`).
Positions index the modules sorted by id, so position 0 is the anchor (never legal as ``i``).

    index = ((i * N + j) * 6 + k) * 24 + o,    0 <= index < N * N * 144

The legality of a move does not depend on ``o``, so the mask is the (i, j, k) mask repeated over the
24 orientations; ``move_mask`` is that compact (N, N, 6) form.
"""

from __future__ import annotations

from maniskill_recon.model.orientation import NUM_ORIENTATIONS

FACES = 6


def num_actions(n: int) -> int:
    """Size of the action space for ``n`` modules."""
    return n * n * FACES * NUM_ORIENTATIONS


def encode(n: int, i: int, j: int, k: int, o: int) -> int:
    """Flat index of move (i, j, k, o)."""
    return ((i * n + j) * FACES + k) * NUM_ORIENTATIONS + o


def decode(n: int, index: int) -> tuple[int, int, int, int]:
    """(i, j, k, o) of a flat index."""
    o = index % NUM_ORIENTATIONS
    rest = index // NUM_ORIENTATIONS
    k = rest % FACES
    rest //= FACES
    return rest // n, rest % n, k, o

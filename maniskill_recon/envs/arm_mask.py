"""The arm-aware action mask: legal moves the walking arm can carry out from where it stands.

With ``arm_aware=True`` the planning envs track the surface-map node foot_a stands on (``arm_base``
in the observation: module position and local face, ``(-1, -1)`` before the first carry, when the
arm may start anywhere) and mask every action that
:func:`~maniskill_recon.motion.feasibility.executable` refuses from there. A carry moves the arm's
base to the face it was done from (the walk to it is part of the move).

Orientation: an executable action keeps the module's orientation, or gives it the orientation of the
target entry of its type in the destination cell (the search planners' move model, plus the
module's own orientation there); the other orientations are masked, since checking all 24 per
destination would cost 24 times as much. A mask costs one feasibility check per (module,
destination, orientation) pair: about 1 ms each once the memoised oracle has seen the relative
situation, 0.1-0.5 s the first time, so a 16-module mask takes seconds cold and well under one
second warm; this mode is for training and evaluating on one or a few tasks, not for throughput.
"""

from __future__ import annotations

import numpy as np

from maniskill_recon.envs.action_layout import FACES, encode
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import DIRECTION_TUPLES, NUM_ORIENTATIONS, ROTATION_FACES
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Task
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.surface_map import SurfaceMap

NO_BASE = (-1, -1)


class ArmTracker:
    """Where the arm stands on one spacecraft, and which legal actions it can do from there."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self.base: int | None = None
        self._cache: dict[tuple, tuple[bool, int | None]] = {}
        self._smaps: tuple[tuple, SurfaceMap] | None = None  # the last configuration's map
        self._entries: dict | None = None  # target entries by cell

    def reset(self, task: Task) -> None:
        self.task, self.base, self._entries = task, None, None

    def observation(self) -> np.ndarray:
        """``(2,)`` int64: (module position, local face) of foot_a's face, or (-1, -1)."""
        return np.array(NO_BASE if self.base is None else divmod(self.base, 6), dtype=np.int64)

    def _check(self, config: Configuration, move: Move, smap: SurfaceMap | None) -> tuple[bool, int | None]:
        key = (config.cells, config.orientations, move, self.base)
        if key not in self._cache:
            ok, _, det = executable(config, move, self.base, smap)
            self._cache[key] = (ok, det.get("base_node") if ok else None)
        return self._cache[key]

    def _smap(self, config: Configuration) -> SurfaceMap | None:
        if self.base is None:
            return None
        key = (config.cells, config.orientations)
        if self._smaps is None or self._smaps[0] != key:
            self._smaps = (key, SurfaceMap.build(config))
        smap = self._smaps[1]
        if self.base not in smap.graph:  # the foothold was covered: the arm may start anew
            self.base = None
            return None
        return smap

    def orientations(self, config: Configuration, i: int, j: int, k: int) -> list[int]:
        """The orientations the mask considers for module position ``i`` docked on ``j``'s local face
        ``k``: its own, and that of the target entry of its type in the destination cell."""
        if self._entries is None:
            self._entries = {e.cell: e for e in self.task.target.entries}
        d = DIRECTION_TUPLES[ROTATION_FACES[config.orientations[j]][k]]
        entry = self._entries.get(tuple(a + b for a, b in zip(config.cells[j], d, strict=True)))
        options = {config.orientations[i]}
        if entry is not None and entry.type == config.types[i] and entry.orientation is not None:
            options.add(entry.orientation)
        return sorted(options)

    def mask(self, config: Configuration, legal: np.ndarray) -> np.ndarray:
        """Flat ``(N * N * 6 * 24,)`` bool: the ``legal`` (N, N, 6) moves the arm can execute."""
        n = len(config)
        out = np.zeros(n * n * FACES * NUM_ORIENTATIONS, dtype=bool)
        smap = self._smap(config)
        for i, j, k in zip(*np.nonzero(legal), strict=True):
            for o in self.orientations(config, int(i), int(j), int(k)):
                move = Move.make(config.ids[i], config.ids[j], int(k), o)
                if self._check(config, move, smap)[0]:
                    out[encode(n, int(i), int(j), int(k), o)] = True
        return out

    def executable(self, config: Configuration, move: Move) -> tuple[bool, int | None]:
        """Whether the arm can do ``move`` from its base, and the surface-map node it does it from
        (its next base); nothing changes."""
        return self._check(config, move, self._smap(config))

    def apply(self, config: Configuration, move: Move) -> bool:
        """Whether the arm can do ``move``; if so its base moves to the face it was done from."""
        ok, node = self._check(config, move, self._smap(config))
        if ok:
            self.base = node
        return ok

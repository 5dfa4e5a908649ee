"""Observation space and the numpy encoding of a (configuration, target) pair, shared by both envs.

Observation (a dict; N modules, E = N target entries, positions sorted by module id):

- ``cells`` (N, 3) int: module cells relative to the anchor
- ``orientations`` (N,) int in 0..23
- ``types`` (N,) int: index of the module's type among the task's sorted type names
- ``target_cells`` (E, 3), ``target_types`` (E,) (same type indexing), ``target_orientations`` (E,)
  in 0..24 where 24 means "any orientation"
- ``satisfied`` (E,) 0/1: does the module in the entry's cell satisfy it
- ``action_mask`` (N*N*6*24,) 0/1: legal actions (layout in :mod:`.action_layout`)
- ``arm_base`` (2,) int, only with ``arm_aware``: (module position, local face) foot_a stands on,
  (-1, -1) before the first carry (:mod:`.arm_mask`)

Type indices are only meaningful within one task; a network should compare them (same type or not),
which is what lets a policy work on type names it never saw.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from maniskill_recon.envs.action_layout import num_actions
from maniskill_recon.model.orientation import NUM_ORIENTATIONS
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Task

ANY_ORIENTATION = NUM_ORIENTATIONS


def observation_space(
    n: int, arm_aware: bool = False, boolean: bool = False, full_mask: bool = True
) -> spaces.Dict:
    """The observation space. ``boolean``: the 0/1 fields (``satisfied``, the masks) as bool
    arrays, which is what the batched torch env returns (the single env returns int8); without
    ``full_mask`` the compact ``move_mask`` (N*N*6) replaces ``action_mask``."""
    cells = spaces.Box(low=-n, high=n, shape=(n, 3), dtype=np.int64)
    extra = (
        {"arm_base": spaces.Box(low=-1, high=max(n, 6) - 1, shape=(2,), dtype=np.int64)} if arm_aware else {}
    )

    def flags(size: int) -> spaces.Space:
        return spaces.Box(low=0, high=1, shape=(size,), dtype=bool) if boolean else spaces.MultiBinary(size)

    masks = {"action_mask": flags(num_actions(n))} if full_mask else {"move_mask": flags(n * n * 6)}
    return spaces.Dict(
        {
            **extra,
            "cells": cells,
            "orientations": spaces.MultiDiscrete(np.full(n, NUM_ORIENTATIONS)),
            "types": spaces.MultiDiscrete(np.full(n, n)),
            "target_cells": spaces.Box(low=-n, high=n, shape=(n, 3), dtype=np.int64),
            "target_types": spaces.MultiDiscrete(np.full(n, n)),
            "target_orientations": spaces.MultiDiscrete(np.full(n, NUM_ORIENTATIONS + 1)),
            "satisfied": flags(n),
            **masks,
        }
    )


def type_names(task: Task) -> list[str]:
    return sorted(set(task.initial.types))


def encode_target(task: Task) -> dict[str, np.ndarray]:
    names = type_names(task)
    entries = task.target.entries
    return {
        "target_cells": np.array([e.cell for e in entries], dtype=np.int64),
        "target_types": np.array([names.index(e.type) for e in entries], dtype=np.int64),
        "target_orientations": np.array(
            [ANY_ORIENTATION if e.orientation is None else e.orientation for e in entries], dtype=np.int64
        ),
    }


def encode_configuration(task: Task, config: Configuration) -> dict[str, np.ndarray]:
    names = type_names(task)
    return {
        "cells": np.array(config.cells, dtype=np.int64),
        "orientations": np.array(config.orientations, dtype=np.int64),
        "types": np.array([names.index(t) for t in config.types], dtype=np.int64),
        "satisfied": np.array(task.target.satisfied(config), dtype=np.int8),
    }

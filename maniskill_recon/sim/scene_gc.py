"""Cheaper garbage collection between the scenes of many short episodes.

ManiSkill runs a full ``gc.collect()`` whenever it clears a scene (every reconfiguring reset and
every ``close``), and a full collection walks every live object: in a long run mostly the
planners' memoised answers, which grow over the run and are never garbage. Inside
:func:`frozen_between_scenes` the objects alive right after each such collection (no scene
exists at that moment: ManiSkill has just dropped it) are frozen (``gc.freeze``), so the next
collection walks only what was made since: the scene being cleared and the new memo entries.
The scenes themselves are never frozen, so each is still collected when it is cleared. What is
computed does not change; only when garbage is found does.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

_depth = 0


def freezing() -> bool:
    """Whether a :func:`frozen_between_scenes` block is active (the envs then freeze after their
    collection)."""
    return _depth > 0


def after_scene_cleared() -> None:
    """Called by the envs right after ManiSkill's collection of a cleared scene."""
    if _depth > 0:
        gc.freeze()


@contextmanager
def frozen_between_scenes() -> Iterator[None]:
    """Freeze what exists now and after every scene cleared inside the block; unfreeze at its end
    (everything frozen becomes collectable again)."""
    global _depth
    gc.freeze()
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0:
            gc.unfreeze()

"""What a simulated episode needs besides the geometry: the task it runs on, its default move and
the module meshes."""

from __future__ import annotations

import os
from functools import cache

from maniskill_recon.assets import ASSETS_DIR, bundled_task, default_task
from maniskill_recon.model import Move, Task
from maniskill_recon.model.files import load_task
from maniskill_recon.planners import plan

MESH_DIR = ASSETS_DIR / "modules"


@cache
def best_first_move(task: Task) -> Move:
    """First move of the ``best`` plan (cached: planning the default task takes seconds)."""
    result = plan(task, "best")
    if result.plan is None or not result.plan.moves:
        raise ValueError(f"the best planner found no move for task {task.name!r}")
    return result.plan.moves[0]


def resolve_task(task: Task | str | os.PathLike[str] | None) -> Task:
    """A Task, a bundled task name (``"default16"``), a recon-task/1 file, or the default task."""
    if task is None:
        return default_task()
    if isinstance(task, Task):
        return task
    if isinstance(task, str) and os.sep not in task and not task.endswith(".json"):
        return bundled_task(task)
    return load_task(task)

"""Paths to the repository's assets and loaders for the bundled spacecraft tasks.

The assets are found at ``$RECON_ASSETS`` when set; else in an installed package's own copy
(``maniskill_recon/_assets``, put there by the wheel build: ``setup.py``); else in the source
tree's top-level ``assets/`` (a checkout or an editable install).
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

from maniskill_recon.model.files import load_task
from maniskill_recon.model.task import Task


def _assets_dir() -> Path:
    if os.environ.get("RECON_ASSETS"):
        return Path(os.environ["RECON_ASSETS"])
    packaged = Path(__file__).resolve().parent / "_assets"
    return packaged if packaged.is_dir() else Path(__file__).resolve().parent.parent / "assets"


ASSETS_DIR = _assets_dir()
SPACECRAFT_DIR = ASSETS_DIR / "spacecraft"
DEFAULT_TASK_FILE = SPACECRAFT_DIR / "default16.task.json"
GENERALISATION_TASK_FILE = SPACECRAFT_DIR / "station16.task.json"


def default_task() -> Task:
    """The paper-like 16-module spacecraft: stowed launch block -> deployed operational layout."""
    return load_task(DEFAULT_TASK_FILE)


def generalisation_task() -> Task:
    """The second, different 16-module structure (the paper's generalisation test)."""
    return load_task(GENERALISATION_TASK_FILE)


def bundled_task(name: str) -> Task:
    """A bundled task by file stem, e.g. ``"default16"`` or ``"example-L4"``."""
    path = SPACECRAFT_DIR / f"{name}.task.json"
    return load_task(path)


MODULE_MASSES_FILE = ASSETS_DIR / "modules" / "module_masses.json"


def module_mass(module_type: str) -> tuple[float, float]:
    """``(mass kg, principal inertia kg m^2)`` of a module type, from ``module_masses.json`` (a
    solid cube: ``I = m a^2 / 6`` about each axis through its centre); unknown types are generic."""
    table = _mass_table()
    m = float(table["mass_kg"].get(module_type, table["mass_kg"]["generic"]))
    return m, m * float(table["edge_m"]) ** 2 / 6.0


@functools.cache
def _mass_table() -> dict:
    with open(MODULE_MASSES_FILE, encoding="utf-8") as f:
        return json.load(f)

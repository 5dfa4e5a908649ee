"""The totals of :func:`~maniskill_recon.sim.execute.execute_plan`'s report: a walk's swings, the
final pose errors against the lattice, the free bus, and the spread of the docking errors."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from maniskill_recon import contacts
from maniskill_recon.model import Configuration, Task
from maniskill_recon.model.orientation import ROTATION_MATRICES
from maniskill_recon.motion.handling import L, pose_matrix
from maniskill_recon.sim.bus import BusTracker
from maniskill_recon.sim.structure_env import SpacecraftStructureEnv

POS_TOL_M = SpacecraftStructureEnv.SUCCESS_POS_TOL
ANGLE_TOL_DEG = math.degrees(SpacecraftStructureEnv.SUCCESS_ANGLE_TOL)


def angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The rotation angle between ``Ra`` and ``Rb``: ``|Ra - Rb|_F = 2 sqrt(2) sin(angle / 2)``,
    well conditioned at small angles (acos of the trace loses them below float precision)."""
    d = float(np.linalg.norm(np.asarray(Ra, dtype=float) - np.asarray(Rb, dtype=float)))
    return math.degrees(2.0 * math.asin(min(1.0, d / math.sqrt(8.0))))


def summarise_walk(stats: dict[str, Any]) -> None:
    """Totals of a walk's simulated swings, in place."""
    ph = stats["physics"]
    tally = contacts.merge([p["contacts"] for p in ph])
    stats.update(
        sim_time_s=sum(p["sim_time_s"] for p in ph),
        contacts=tally,
        unexpected_contact_steps=contacts.unexpected_steps(tally),
        max_path_deviation_mm=max((p["max_path_deviation_mm"] for p in ph), default=0.0),
        max_tracking_error_rad=max((p["max_tracking_error_rad"] for p in ph), default=0.0),
        max_foot_error_mm=max((p["foot_pos_error_m"] * 1e3 for p in ph), default=0.0),
        max_foot_angle_error_deg=max((p["foot_angle_error_deg"] for p in ph), default=0.0),
    )


def final_errors(task: Task, config: Configuration, poses: dict[int, np.ndarray]) -> dict[str, Any]:
    """Pose error of every target module (``modules``) and of every module (``structure``) against
    its lattice pose in ``config`` (the configuration reached: after the last executed move)."""
    occ, rows = config.occupant(), []
    for entry in task.target.entries:
        n = occ.get(entry.cell)
        if n is None:
            rows.append(dict(cell=list(entry.cell), id=None, pos_error_m=None, angle_error_deg=None))
            continue
        T, ref = poses[config.ids[n]], pose_matrix(config.cells[n], config.orientations[n])
        rows.append(
            dict(
                cell=list(entry.cell),
                id=config.ids[n],
                pos_error_m=float(np.linalg.norm(T[:3, 3] - ref[:3, 3])),
                angle_error_deg=angle_deg(T[:3, :3], ROTATION_MATRICES[config.orientations[n]]),
            )
        )
    ok = task.target.is_reached(config) and all(
        r["id"] is not None and r["pos_error_m"] <= POS_TOL_M and r["angle_error_deg"] <= ANGLE_TOL_DEG
        for r in rows
    )
    pos = [r["pos_error_m"] for r in rows if r["pos_error_m"] is not None]
    ang = [r["angle_error_deg"] for r in rows if r["angle_error_deg"] is not None]
    structure = []
    for mid, cell, o in zip(config.ids, config.cells, config.orientations, strict=True):
        T = poses[mid]
        err = float(np.linalg.norm(T[:3, 3] - np.asarray(cell, dtype=float) * L))
        structure.append(
            dict(
                id=mid,
                cell=list(cell),
                pos_error_m=err,
                angle_error_deg=angle_deg(T[:3, :3], ROTATION_MATRICES[o]),
            )
        )
    return dict(
        target_reached=task.target.is_reached(config),
        within_tolerance=ok,
        max_pos_error_m=max(pos, default=0.0),
        max_angle_error_deg=max(ang, default=0.0),
        modules=rows,
        structure=structure,
    )


def bus_totals(tracker: BusTracker) -> dict[str, Any]:
    """The report's ``bus``: the mode, and on a free bus its whole drift and turn and the worst
    momentum check of all episodes."""
    if not tracker.free:
        return dict(mode=tracker.mode)
    total = tracker.summary()
    return dict(
        mode=tracker.mode,
        episodes=len(tracker.history),
        drift_mm=total["bus_drift_mm"],
        rotation_deg=total["bus_rotation_deg"],
        momentum_ratio=total["momentum_ratio"],
        momentum_drift=total["momentum_drift"],
        body_momentum_ratio=total["body_momentum_ratio"],
    )


def spread(values: list[float]) -> dict[str, float | None]:
    """Median and maximum (None when empty)."""
    if not values:
        return dict(median=None, max=None)
    return dict(median=float(np.median(values)), max=float(np.max(values)))

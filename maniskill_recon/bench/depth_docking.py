"""``recon bench depth-docking``: docking on a depth camera's ICP estimate vs on the prior alone.

Every trial injects the same calibration error twice (one seed: a random direction and axis of
the stated sizes, :mod:`maniskill_recon.sim.depth_dock` defines them) and docks foot_b on the
grasp face of ``default16``'s first carry in physics: once open loop on the prior, once with the
depth correction (looks from the last approach pose). The table has one row per mode: the
estimate's error against the ground truth at the last look (median, max; how many estimates the
perception flagged), the docking error measured before any latch (median, max) and how many docks
are within the docking tolerance (2 mm / 0.5 deg) and within the latch window (0.5 mm / 2 deg).
Trials are kept in ``.depth_docking.partial.json`` in ``--out-dir`` as they finish: an interrupted
run resumes there (same settings), and the file is removed once the tables are written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from maniskill_recon.arg_types import non_negative, positive_int
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_json_atomic

STEM = "depth_docking"
PARTIAL = f".{STEM}.partial.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``recon bench depth-docking`` (a group of the bench parser)."""
    g = parser.add_argument_group("depth-docking")
    g.add_argument(
        "--trials", type=positive_int, default=20, help="depth-docking: trials (seeds SEED*100000+1..)"
    )
    g.add_argument(
        "--calib-error-mm", type=non_negative, default=10.0, help="depth-docking: prior's error (mm)"
    )
    g.add_argument(
        "--calib-error-deg", type=non_negative, default=2.0, help="depth-docking: prior's error (deg)"
    )
    g.add_argument(
        "--mount-error-mm", type=non_negative, default=0.0, help="depth-docking: camera mount error (mm)"
    )
    g.add_argument(
        "--mount-error-deg", type=non_negative, default=0.0, help="depth-docking: mount error (deg)"
    )
    g.add_argument(
        "--depth-noise-mm", type=non_negative, default=1.0, help="depth-docking: depth noise std (mm)"
    )
    g.add_argument("--dropout", type=non_negative, default=0.0, help="depth-docking: fraction of pixels lost")
    g.add_argument(
        "--approach-mm", type=non_negative, default=50.0, help="depth-docking: last approach (mm out)"
    )
    g.add_argument("--looks", type=positive_int, default=2, help="depth-docking: depth looks before the dock")
    g.add_argument(
        "--resolution", type=positive_int, default=192, help="depth-docking: image width = height (px)"
    )


def _config(args: argparse.Namespace) -> tuple[Any, Any]:
    from maniskill_recon.perception import DepthNoise
    from maniskill_recon.sim.depth_dock import DockConfig, FootCamera

    try:
        cfg = DockConfig(
            calib_pos_m=args.calib_error_mm * 1e-3,
            calib_rot_rad=math.radians(args.calib_error_deg),
            mount_pos_m=args.mount_error_mm * 1e-3,
            mount_rot_rad=math.radians(args.mount_error_deg),
            noise=DepthNoise(args.depth_noise_mm * 1e-3, args.dropout),
            approach_m=args.approach_mm * 1e-3,
            looks=args.looks,
        )
        camera = FootCamera(width=args.resolution, height=args.resolution)
        camera.intrinsics()
    except ValueError as err:
        raise ReconError(str(err)) from None
    return cfg, camera


def _spread(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return float(np.median(values)), float(np.max(values))


def summarise(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per mode (open loop, corrected) over ``trials`` (each a dict with the two
    episodes of one seed, ``open`` and ``corrected``)."""
    rows = []
    for mode, key in (("open loop (prior only)", "open"), ("depth correction (ICP)", "corrected")):
        eps = [t[key] for t in trials]
        last = [e["looks"][-1] for e in eps if e["looks"]]
        est_pos, est_pos_max = _spread([lk["est_pos_error_mm"] for lk in last if lk["ok"]])
        est_ang, est_ang_max = _spread([lk["est_angle_error_deg"] for lk in last if lk["ok"]])
        pos, pos_max = _spread([e["dock_pos_error_mm"] for e in eps])
        ang, ang_max = _spread([e["dock_angle_error_deg"] for e in eps])
        docked = sum(e["within_tolerance"] for e in eps)
        rows.append(
            dict(
                mode=mode,
                trials=len(eps),
                est_pos_error_mm_median=est_pos,
                est_pos_error_mm_max=est_pos_max,
                est_angle_error_deg_median=est_ang,
                est_angle_error_deg_max=est_ang_max,
                estimates_flagged=sum(not lk["ok"] for e in eps for lk in e["looks"])
                if key == "corrected"
                else None,
                dock_pos_error_mm_median=pos,
                dock_pos_error_mm_max=pos_max,
                dock_angle_error_deg_median=ang,
                dock_angle_error_deg_max=ang_max,
                within_tolerance=docked,
                success_rate=docked / len(eps) if eps else None,
                latchable=sum(e["latchable"] for e in eps),
            )
        )
    return rows


def run_trials(
    cfg: Any, camera: Any, seeds: list[int], partial: Path | None, key: dict[str, Any], progress: bool = True
) -> list[dict[str, Any]]:
    """Both episodes of every seed (resumed from ``partial`` where it holds the same ``key``)."""
    from maniskill_recon.sim.depth_dock import DepthDockExperiment

    done: dict[int, dict[str, Any]] = {}
    if partial is not None and partial.exists():
        try:
            saved = json.loads(partial.read_text())
        except (OSError, ValueError):
            saved = {}
        if saved.get("key") == key:
            done = {int(t["seed"]): t for t in saved.get("trials", [])}
    todo = [s for s in seeds if s not in done]
    if todo:
        ex = DepthDockExperiment(camera=camera)
        try:
            for s in tqdm(todo, desc="depth docking", unit="trial", disable=not progress):
                done[s] = dict(
                    seed=s, open=ex.run(cfg, s, correct=False), corrected=ex.run(cfg, s, correct=True)
                )
                if partial is not None:
                    write_json_atomic(partial, dict(key=key, trials=[done[k] for k in sorted(done)]))
        finally:
            ex.close()
    return [done[s] for s in seeds]


def run_depth_docking_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    cfg, camera = _config(args)
    from maniskill_recon.perception._open3d import require_open3d

    require_open3d()  # the one-line error before minutes of set-up
    trials_n = 1 if args.quick else args.trials
    seeds = [args.seed * 100_000 + k + 1 for k in range(trials_n)]
    key = dict(config=cfg.to_dict(), camera=dataclasses.asdict(camera))
    out = Path(args.out_dir)
    partial = None if args.quick else out / PARTIAL
    if partial is not None:
        out.mkdir(parents=True, exist_ok=True)
    trials = run_trials(cfg, camera, seeds, partial, _jsonable(key))
    rows = summarise(trials)
    for r in rows:
        print(_line(r), flush=True)
    if args.quick:
        return 0 if rows[1]["within_tolerance"] == rows[1]["trials"] else 1
    notes = (
        f"Injected per trial: the prior of the target face off by {args.calib_error_mm:g} mm and "
        f"{args.calib_error_deg:g} deg (random direction and axis at the face centre), the camera "
        f"mount off by {args.mount_error_mm:g} mm and {args.mount_error_deg:g} deg; depth noise std "
        f"{args.depth_noise_mm:g} mm, dropout {args.dropout:g}; {camera.width} x {camera.height} px, "
        f"fov {camera.fov_rad:g} rad; last approach {args.approach_mm:g} mm, {args.looks} look(s). "
        "The estimate error is the last look's, against the simulation's ground truth; the dock "
        "error is foot_b against the face (nearest of its 4 rolls) at rest, before any latch; "
        "tolerance 2 mm / 0.5 deg, latch window 0.5 mm / 2 deg. Definitions: "
        "maniskill_recon/sim/depth_dock.py."
    )
    columns = list(rows[0])
    write_tables(
        out, STEM, "Depth-based docking", provenance(argv), columns, rows, notes,
        extra=dict(config=_jsonable(key), trials=_jsonable(trials)),
    )  # fmt: skip
    if partial is not None:
        partial.unlink(missing_ok=True)
    print(f"wrote {out}/{STEM}.md, .csv, .json")
    return 0


def _line(r: dict[str, Any]) -> str:
    """One row as a sentence (the run's console summary)."""
    return (
        f"{r['mode']}: dock {_mm(r['dock_pos_error_mm_median'])} mm / "
        f"{_mm(r['dock_angle_error_deg_median'])} deg median, {_mm(r['dock_pos_error_mm_max'])} mm / "
        f"{_mm(r['dock_angle_error_deg_max'])} deg max; {r['within_tolerance']}/{r['trials']} within "
        f"2 mm / 0.5 deg; estimate {_mm(r['est_pos_error_mm_median'])} mm / "
        f"{_mm(r['est_angle_error_deg_median'])} deg median, {_mm(r['est_pos_error_mm_max'])} mm / "
        f"{_mm(r['est_angle_error_deg_max'])} deg max"
    )


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def _jsonable(x: Any) -> Any:
    """Plain JSON types (numpy scalars and tuples turned into floats and lists)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x

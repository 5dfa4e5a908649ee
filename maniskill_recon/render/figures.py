"""The paper's figures, reproduced (``recon figures``).

* **Fig. 10** (``fig10_configurations.png``): the task's two configurations, initial and target,
  rendered in SAPIEN from one camera, module types in their colours with a legend. The target is
  shown as the lattice plan (``best``) leaves it, every module in its cell.
* **Fig. 11** (``fig11_handling_path.png``): the handling path of the executable plan's first carry
  from :mod:`maniskill_recon.motion.handling`: foot_b's path in 3-D over the structure (retreat,
  swing, dock in their colours, the key poses P0-P3) and the five joint curves over time.
* **Fig. 12** (``fig12_sequence.png``): the sequence, one snapshot at the start and one at the end
  of every move, rendered from the states recorded while the plan executes in physics (the video's
  camera, fitted to the whole run). It executes the plan (minutes for default16).

Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maniskill_recon.model import Configuration, Plan, Task
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import load_plan, write_bytes_atomic
from maniskill_recon.motion.handling import L
from maniskill_recon.render.palette import palette
from maniskill_recon.render.recorder import Sample

FIGURES = ("fig10", "fig11", "fig12")
NAMES = {
    "fig10": "fig10_configurations.png",
    "fig11": "fig11_handling_path.png",
    "fig12": "fig12_sequence.png",
}
PHASE_COLORS = {"retreat": "#1f77b4", "swing": "#ff7f0e", "dock": "#2ca02c"}
CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * (L / 2)


def _save(fig: Any, path: Path) -> Path:
    """The matplotlib figure ``fig`` as a PNG at ``path``, atomically; the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", facecolor="white")
    finally:
        plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
    return path


def _legend(ax: Any, types: Sequence[str], ghost: bool = False) -> None:
    from matplotlib.patches import Patch

    colors = palette(types)
    handles = [Patch(color=np.array(rgb) / 255, label=t) for t, rgb in colors.items()]
    if ghost:
        handles.append(Patch(color=(0.2, 0.95, 0.3, 0.35), label="target cell"))
    ax.legend(handles=handles, loc="lower center", ncol=min(len(handles), 8), frameon=False, fontsize=8)


def final_configuration(task: Task) -> Configuration:
    """The target as the ``best`` lattice plan reaches it."""
    from maniskill_recon.planners import plan as run_planner

    result = run_planner(task, "best")
    if result.plan is None:
        raise ReconError(f"best found no plan for {task.name}: no target configuration to draw")
    config = task.initial
    for move in result.plan.moves:
        config = config.apply(move)
    return config


def _cube_points(config: Configuration) -> np.ndarray:
    return np.vstack([np.asarray(c, dtype=float) * L + CORNERS for c in config.cells])


def fig10(task: Task, out: Path) -> Path:
    """Fig. 10: the initial and the target configuration, rendered."""
    import matplotlib.pyplot as plt

    from maniskill_recon.render.camera import best_side, fit_camera
    from maniskill_recon.render.scene import SceneRenderer

    target = final_configuration(task)
    renderer = SceneRenderer(task, 640, 480)
    pts = np.vstack([_cube_points(task.initial), _cube_points(target)])
    renderer.set_camera(fit_camera(pts, renderer.fov_y, 640 / 480, best_side(pts, renderer.fov_y, 640 / 480)))
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    for ax, config, title in (
        (axes[0], task.initial, f"initial: {task.name}, {task.num_modules} modules"),
        (axes[1], target, "target (as the optimal lattice plan leaves it)"),
    ):
        renderer.show_configuration(config)
        ax.imshow(renderer.picture())
        ax.set_title(title)
        ax.axis("off")
    fig.suptitle("Fig. 10: the two configurations (SAPIEN, off-screen)")
    _legend(fig.add_axes((0.1, 0.0, 0.8, 0.06), frameon=False), task.initial.types)
    fig.axes[-1].axis("off")
    return _save(fig, out / NAMES["fig10"])


def executable_plan(task: Task, plan_file: str | os.PathLike[str] | None) -> tuple[Plan, str]:
    """The plan Fig. 11-12 use: ``plan_file``, else the committed arm-aware plan (checked), else
    ``arm_aware`` planned now; and where it came from."""
    if plan_file is not None:
        plan = load_plan(plan_file)
        if plan.task != task.name:
            raise ReconError(f"{plan_file}: the plan is for task {plan.task!r}, not {task.name!r}")
        verdict = check_plan(task, plan)
        if not verdict.ok:
            raise ReconError(f"{plan_file}: {verdict.message}")
        return plan, str(plan_file)
    from maniskill_recon.demo import cached_plan

    cached = cached_plan(task)
    if cached is not None:
        return cached[0], str(cached[1])
    from maniskill_recon.planners import plan as run_planner

    result = run_planner(task, "arm_aware")
    if result.plan is None:
        raise ReconError(f"arm_aware found no executable plan for {task.name}")
    return result.plan, "arm_aware (planned now)"


def handling_curves(task: Task, plan: Plan, dt: float = 0.05) -> dict[str, np.ndarray]:
    """The first carry's handling path: times ``t``, joints ``q`` ``(N, 5)``, foot_b's world path
    ``foot`` ``(N, 3)``, the phase of every sample ``phase`` (0 retreat, 1 swing, 2 dock) and the
    key poses ``keys`` ``(4, 3)`` (P0 grasp, P1 retreated, P2 above the target, P3 docked)."""
    from maniskill_recon.kinematics import fk_batch
    from maniskill_recon.motion.feasibility import executable

    ok, reason, det = executable(task.initial, plan.moves[0], None, None)
    if not ok:
        raise ReconError(f"{task.name}: the plan's first move is not executable: {reason}")
    setup = det["setup"]
    d = setup.durations
    full = setup.path.trajectory(dt, d)
    ends = np.cumsum([d[0], sum(d[1:-1]), d[-1]])
    phase = np.searchsorted(ends, full.t - 1e-9, side="left").clip(0, 2)
    world = setup.base_pose @ fk_batch(full.q)
    keys = np.array([(setup.base_pose @ P)[:3, 3] for P in setup.path.poses])
    return dict(t=full.t, q=full.q, foot=world[:, :3, 3], phase=phase, keys=keys, module=plan.moves[0].module)


def fig11(task: Task, plan: Plan, out: Path) -> Path:
    """Fig. 11: the handling path of the first carry (foot_b in 3-D, the joint curves)."""
    import matplotlib.pyplot as plt

    from maniskill_recon.kinematics.constants import JOINT_NAMES

    c = handling_curves(task, plan)
    fig = plt.figure(figsize=(13, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    colors = palette(task.initial.types)
    filled = {tuple(cell): t for cell, t in zip(task.initial.cells, task.initial.types, strict=True)}
    for cell, mtype in filled.items():  # the structure as translucent cubes
        x, y, z = (np.asarray(cell, dtype=float) * L - L / 2).tolist()
        rgb = np.array(colors[mtype]) / 255
        ax.bar3d(
            x, y, z, L, L, L, color=(*rgb, 0.18), edgecolor=(*rgb * 0.6, 0.5), linewidth=0.3, shade=False
        )
    for k, name in enumerate(("retreat", "swing", "dock")):
        sel = c["phase"] == k
        ax.plot(*c["foot"][sel].T, color=PHASE_COLORS[name], lw=2.5, label=name)
    for k, p in enumerate(c["keys"]):
        ax.scatter(*p, color="k", s=14)
        ax.text(*p, f" P{k}", fontsize=9)
    pts = np.vstack([c["foot"], _cube_points(task.initial)])
    mid, half = (pts.max(0) + pts.min(0)) / 2, float((pts.max(0) - pts.min(0)).max()) / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"foot_b's path, carry of module {c['module']} (move 1 of {len(plan.moves)})")
    ax.legend(loc="upper left")
    ax2 = fig.add_subplot(1, 2, 2)
    for j in range(5):
        ax2.plot(c["t"], c["q"][:, j], label=JOINT_NAMES[j])
    start = 0.0
    for k, name in enumerate(("retreat", "swing", "dock")):
        end = float(c["t"][c["phase"] == k].max())
        ax2.axvspan(start, end, color=PHASE_COLORS[name], alpha=0.12)
        ax2.text((start + end) / 2, 1.02, name, transform=ax2.get_xaxis_transform(), ha="center", fontsize=9)
        start = end
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("joint angle (rad)")
    ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle("Fig. 11: handling path (retreat, swing, dock) from the motion planner")
    return _save(fig, out / NAMES["fig11"])


def move_ends(samples: list[Sample]) -> list[int]:
    """Indices of the samples Fig. 12 shows: the first, and the last of every move's carry."""
    out, last = [0], {}
    for i, s in enumerate(samples):
        if s.context.phase == "carry" and s.context.move >= 0:
            last[s.context.move] = i
    return out + [last[m] for m in sorted(last)]


def fig12(
    task: Task,
    plan: Plan,
    out: Path,
    progress: bool = False,
    states: str | os.PathLike[str] | None = None,
) -> Path:
    """Fig. 12: snapshots of the executed sequence: from ``states`` (the ``.states.npz`` a
    ``recon execute --video`` run keeps beside its video), else by executing ``plan`` now."""
    import matplotlib.pyplot as plt

    from maniskill_recon.render.recorder import Recorder, load_samples
    from maniskill_recon.render.scene import SceneRenderer
    from maniskill_recon.render.video import run_camera

    if states is not None:
        samples = load_samples(states, task)
        done = max(s.context.carries_done for s in samples)
        status = f"{done}/{samples[-1].context.moves_total} moves, from {Path(states).name}"
    else:
        from maniskill_recon.sim.execute import execute_plan

        recorder = Recorder(task)
        rep = execute_plan(task, plan, progress=progress, recorder=recorder)
        samples = recorder.samples
        why = "all moves executed" if rep["success"] else f"stopped: {rep['reason']}"
        steps = rep["totals"]["walking_steps"]
        status = f"{rep['moves_done']}/{rep['moves_total']} moves, {steps} walking steps; {why}"
    picks = move_ends(samples)
    shots = [samples[i] for i in picks]
    renderer = SceneRenderer(task, 480, 360)
    # one camera for every snapshot, fitted to the snapshots alone (the arm near the structure at
    # each move's end): closer than the video's, which must hold every pose of the run
    renderer.set_camera(run_camera(shots, renderer.fov_y, 4 / 3))
    cols = 6
    rows = -(-len(shots) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 2.6, rows * 2.2 + 0.6), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for k, (ax, s) in enumerate(zip(axes.flat, shots, strict=False)):
        renderer.show(s.module_poses(), s.root, s.q)  # no ghost: the move is done, its module there
        ax.imshow(renderer.picture())
        ctx = s.context
        title = "start" if k == 0 else f"after move {ctx.move + 1}: module {ctx.module}"
        ax.set_title(f"{title}\nt = {s.t:.0f} s", fontsize=8)
    fig.suptitle(f"Fig. 12: {task.name} executed in SAPIEN ({samples[-1].t:.0f} s simulated; {status})")
    _legend(fig.add_axes((0.1, 0.0, 0.8, 0.03), frameon=False), task.initial.types)
    fig.axes[-1].axis("off")
    return _save(fig, out / NAMES["fig12"])


PROVENANCE_FILE = "provenance.json"


def make_figures(
    task: Task,
    out: str | os.PathLike[str],
    only: Sequence[str] = FIGURES,
    plan_file: str | os.PathLike[str] | None = None,
    progress: bool = False,
    argv: Sequence[str] | None = None,
    states: str | os.PathLike[str] | None = None,
) -> list[Path]:
    """Write the figures named in ``only`` into ``out``; returns their paths. With ``argv`` (the
    command line) also ``provenance.json``: commit, command, machine, date and the figures
    written (what ``recon bench all`` checks to skip them)."""
    folder = Path(out)
    written = []
    # the commit as it is before anything is written (a figure in the checkout is a tracked file:
    # rewriting it would mark every run "+dirty")
    prov = None
    if argv is not None:
        from maniskill_recon.bench.provenance import provenance

        prov = provenance(argv)
    if "fig10" in only:
        written.append(fig10(task, folder))
    if "fig11" in only or "fig12" in only:
        plan, _ = executable_plan(task, plan_file)
        if "fig11" in only:
            written.append(fig11(task, plan, folder))
        if "fig12" in only:
            written.append(fig12(task, plan, folder, progress, states))
    if prov is not None:
        from maniskill_recon.model.files import write_json_atomic

        files = {p.name for p in written}
        try:  # figures made earlier at the same commit (another --only) stay listed
            old = json.loads((folder / PROVENANCE_FILE).read_text())
            if old["provenance"]["commit"] == prov["commit"] and old["task"] == task.name:
                files |= {f for f in old["files"] if (folder / f).is_file()}
        except (OSError, ValueError, KeyError, TypeError):
            pass
        write_json_atomic(
            folder / PROVENANCE_FILE, dict(provenance=prov, task=task.name, files=sorted(files))
        )
    return written

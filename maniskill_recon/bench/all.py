"""``recon bench all [--quick]``: every leaderboard file at the current commit, then the page.

Each suite runs as its own ``recon`` process with the command its committed table names (the
README's "Results" and each ``leaderboard/*.md``), writing into ``--out-dir``. A suite is skipped
when every table it writes is already complete at this commit: ``.json``, ``.md`` and ``.csv``
present, the JSON's ``provenance.commit`` equal to this checkout's (:func:`git_commit`, ``+dirty``
included) and at least one row. So a run that was stopped resumes where it stopped. ``--quick``
runs much shorter variants (one task, a few seconds a plan) into ``leaderboard-quick`` unless
``--out-dir`` says otherwise, so quick numbers never overwrite the committed leaderboard.
``--dry-run`` prints what would run and what is done, and runs nothing.
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from maniskill_recon.bench.provenance import git_commit
from maniskill_recon.model.errors import ReconError

QUICK_DIR = "leaderboard-quick"


@dataclass(frozen=True)
class Step:
    """One suite: the tables it writes (file stems; for the figures their PNG names) and its
    arguments after ``recon`` (without the output folder)."""

    name: str
    stems: tuple[str, ...]
    full: tuple[str, ...]
    quick: tuple[str, ...]
    figures: bool = False  # writes into OUT/figures (``recon figures --out``), not tables


STEPS: tuple[Step, ...] = (
    Step(
        "planning",
        ("planning",),
        ("bench", "planning", "--planners", "greedy,astar,beam,best,il,il_a3c,il_a3c_beam",
         "--time-limit", "10", "--tasks-per-suite", "8"),
        ("bench", "planning", "--planners", "greedy,best", "--time-limit", "2", "--tasks-per-suite", "1"),
    ),
    Step(
        "planning_scale",
        ("planning_scale",),
        ("bench", "planning", "--scale", "--sizes", "128,256,512,1024,2048,4096", "--tasks-per-suite", "4",
         "--time-limit", "60", "--compare-small"),
        ("bench", "planning", "--scale", "--sizes", "128,256", "--tasks-per-suite", "1",
         "--time-limit", "10"),
    ),
    Step(
        "arm_planning",
        ("arm_planning",),
        ("bench", "arm", "--suites", "bundled,scramble16,unseen16,reshape16,small", "--exec-tasks",
         "example-L4,line6,tee8,default16,station16", "--bundled-walking", "kinematic",
         "--tasks-per-suite", "6", "--planners", "arm_aware,il_a3c_goal_arm", "--time-limit", "120",
         "--exec-time-limit", "600", "--workers", "2"),
        ("bench", "arm", "--suites", "bundled", "--exec-tasks", "example-L4", "--bundled-walking",
         "kinematic", "--tasks-per-suite", "1", "--time-limit", "30", "--exec-time-limit", "60"),
    ),
    Step(
        "execution",
        ("execution",),
        ("bench", "execution", "--exec-tasks", "example-L4,default16", "--time-limit", "180"),
        ("bench", "execution", "--exec-tasks", "example-L4", "--buses", "fixed", "--time-limit", "60"),
    ),
    Step(
        "oracle",
        ("oracle",),
        ("bench", "oracle", "--exec-tasks", "line6,default16,station16", "--tasks-per-suite", "100"),
        ("bench", "oracle", "--exec-tasks", "line6", "--tasks-per-suite", "5"),
    ),
    Step(
        "robustness",
        ("robustness",),
        ("bench", "robustness", "--exec-tasks", "default16", "--seeds", "1,2,3,4,5,6,7,8,9,10",
         "--init-noise", "0.01", "--time-limit", "180"),
        ("bench", "robustness", "--exec-tasks", "example-L4", "--seeds", "1,2", "--init-noise", "0.01",
         "--time-limit", "60"),
    ),
    Step(
        "learning",
        ("learning",),
        ("bench", "learning", "--beam-time", "2"),
        ("bench", "learning", "--methods", "bc,ppo,bc+ppo", "--targets", "default16", "--seeds", "1",
         "--total-steps", "2000", "--sweep-steps", "1000", "--beam-time", "1",
         "--runs-dir", "runs/learning-quick"),
    ),
    Step(
        "depth_docking",
        ("depth_docking",),
        ("bench", "depth-docking", "--trials", "20", "--calib-error-mm", "10", "--calib-error-deg", "2",
         "--depth-noise-mm", "1"),
        ("bench", "depth-docking", "--trials", "2", "--calib-error-mm", "10", "--calib-error-deg", "2"),
    ),
    Step(
        "lowlevel",
        ("lowlevel",),
        ("bench", "lowlevel", "--seeds", "1,2,3"),
        ("bench", "lowlevel", "--seeds", "1", "--ll-demos", "4", "--ll-bc-steps", "20", "--ll-ppo-steps",
         "512", "--ll-eval-episodes", "2", "--ll-eval-max-steps", "200", "--ll-runs-dir",
         "runs/lowlevel-quick"),
    ),
    Step("kinematics", ("kinematics",), ("bench", "kinematics"), ("bench", "kinematics")),
    Step("throughput", ("throughput",), ("bench", "throughput"), ("bench", "throughput")),
    Step(
        "figures",
        ("fig10_configurations.png", "fig11_handling_path.png", "fig12_sequence.png"),
        ("figures",),
        ("figures", "--only", "fig10,fig11"),
        figures=True,
    ),
)  # fmt: skip


def recon_executable() -> str:
    """The ``recon`` console script of this interpreter's environment (so that each table's
    provenance names ``recon ...``)."""
    here = Path(sys.executable).parent / "recon"
    found = str(here) if here.exists() else shutil.which("recon")
    if found is None:
        raise ReconError("the recon console script is not installed (pip install -e .)")
    return found


def is_complete(out_dir: Path, stem: str, commit: str) -> bool:
    """Whether the table ``stem`` in ``out_dir`` was written completely at ``commit``."""
    files = [out_dir / f"{stem}.{ext}" for ext in ("json", "md", "csv")]
    if not all(f.is_file() for f in files):
        return False
    try:
        data = json.loads(files[0].read_text())
    except (OSError, ValueError):
        return False
    prov = data.get("provenance") if isinstance(data, dict) else None
    return isinstance(prov, dict) and prov.get("commit") == commit and bool(data.get("rows"))


def figures_complete(folder: Path, names: tuple[str, ...], commit: str) -> bool:
    """Whether ``recon figures`` wrote every one of ``names`` into ``folder`` at ``commit``."""
    try:
        data = json.loads((folder / "provenance.json").read_text())
        made = set(data["files"]) if data["provenance"]["commit"] == commit else set()
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return all(n in made and (folder / n).is_file() for n in names)


def plan_steps(out_dir: Path, quick: bool, commit: str) -> list[tuple[Step, list[str], bool]]:
    """Every step's ``recon`` arguments (with the output folder) and whether it is done already."""
    out = []
    for step in STEPS:
        args = step.quick if quick else step.full
        if step.figures:
            names = step.stems if not quick else step.stems[:2]
            argv = [*args, "--out", str(out_dir / "figures")]
            out.append((step, argv, figures_complete(out_dir / "figures", names, commit)))
            continue
        # into the default folder the command is the committed table's, word for word
        where = [] if out_dir == Path("leaderboard") else ["--out-dir", str(out_dir)]
        out.append((step, [*args, *where], all(is_complete(out_dir, s, commit) for s in step.stems)))
    return out


def run_all(out_dir: str | None, quick: bool, dry_run: bool = False) -> int:
    """Run (or with ``dry_run`` print) every suite not yet done at this commit, then the page."""
    folder = Path(out_dir or (QUICK_DIR if quick else "leaderboard"))
    commit = git_commit()
    steps = plan_steps(folder, quick, commit)
    page = ["page", "--leaderboard-dir", str(folder)]
    recon = "recon" if dry_run else recon_executable()
    print(
        f"bench all{' --quick' if quick else ''}: {len(steps)} suites into {folder} at {commit}", flush=True
    )
    failed = []
    t0 = time.perf_counter()
    for k, (step, argv, done) in enumerate(steps, start=1):
        line = "recon " + " ".join(shlex.quote(a) for a in argv)
        if done:
            print(f"[{k}/{len(steps)}] {step.name}: done at this commit, skipped ({line})", flush=True)
            continue
        print(f"[{k}/{len(steps)}] {step.name}: {line}", flush=True)
        if dry_run:
            continue
        t = time.perf_counter()
        rc = subprocess.run([recon, *argv], check=False).returncode
        print(f"[{k}/{len(steps)}] {step.name}: exit {rc} after {time.perf_counter() - t:.0f} s", flush=True)
        if rc != 0:
            failed.append(step.name)
    print(f"[page] recon {' '.join(shlex.quote(a) for a in page)}", flush=True)
    if not dry_run:
        rc = subprocess.run([recon, *page], check=False).returncode
        if rc != 0:
            failed.append("page")
        print(
            f"bench all: {time.perf_counter() - t0:.0f} s; failed: {', '.join(failed) or 'none'}", flush=True
        )
    return 1 if failed else 0

"""Where a benchmark result comes from: commit, exact command, machine, date; and atomic table writers."""

from __future__ import annotations

import csv
import datetime as dt
import io
import os
import platform
import shlex
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from maniskill_recon.model.files import write_json_atomic, write_text_atomic

#: Tracked files that benchmarks write and no code reads: a table written earlier in the same
#: checkout (``recon bench all`` runs suite after suite) does not make the next one's code dirty.
#: The demo's cached plans (``leaderboard/videos/*.plan.json``) are read, so they count.
OUTPUT_DIR = "leaderboard/"
READ_OUTPUT_SUFFIX = ".plan.json"


def is_output(path: str) -> bool:
    """Whether a repository path is a benchmark output that no code reads (see :data:`OUTPUT_DIR`)."""
    return path.startswith(OUTPUT_DIR) and not path.endswith(READ_OUTPUT_SUFFIX)


def dirty_paths(porcelain: str) -> list[str]:
    """The changed tracked paths of ``git status --porcelain`` output that make a tree dirty: every
    one but the benchmark outputs (a rename counts by both its names)."""
    paths = []
    for line in porcelain.splitlines():
        if len(line) > 3:
            paths += [p.strip().strip('"') for p in line[3:].split(" -> ")]
    return [p for p in paths if not is_output(p)]


def git_commit() -> str:
    """HEAD's hash, with ``+dirty`` when tracked files other than benchmark outputs
    (:func:`is_output`) differ from it."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty_paths(dirty.stdout) else "")


def machine() -> str:
    cpu = platform.processor() or "unknown cpu"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return (
        f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, torch {torch.__version__} ({torch.get_num_threads()} threads)"
    )


def provenance(argv: Sequence[str]) -> dict[str, str]:
    cmd = (
        "recon " + " ".join(shlex.quote(a) for a in argv[1:])
        if argv and argv[0].endswith("recon")
        else " ".join(shlex.quote(a) for a in argv)
    )
    return {
        "commit": git_commit(),
        "command": cmd,
        "machine": machine(),
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }


def write_tables(
    out_dir: str | os.PathLike[str],
    stem: str,
    title: str,
    prov: dict[str, str],
    columns: list[str],
    rows: list[dict[str, Any]],
    notes: str = "",
    extra: dict[str, Any] | None = None,
) -> list[Path]:
    """Write ``stem.md``, ``stem.csv`` and ``stem.json`` atomically; return their paths.

    A row without a column gets ``None`` there (an empty cell), so that every JSON row has every column.
    """
    out = Path(out_dir)
    rows = [{c: None for c in columns} | r for r in rows]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    md = [
        f"# {title}",
        "",
        f"- commit: `{prov['commit']}`",
        f"- command: `{prov['command']}`",
        f"- machine: {prov['machine']}",
        f"- date: {prov['date']}",
        "",
    ]
    md.append("| " + " | ".join(columns) + " |")
    md.append("|" + "---|" * len(columns))
    for r in rows:
        md.append("| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |")
    if notes:
        md += ["", notes.strip()]
    paths = [out / f"{stem}.md", out / f"{stem}.csv", out / f"{stem}.json"]
    write_text_atomic(paths[0], "\n".join(md) + "\n")
    write_text_atomic(paths[1], buf.getvalue())
    write_json_atomic(
        paths[2], {"title": title, "provenance": prov, "columns": columns, "rows": rows, **(extra or {})}
    )
    return paths


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)

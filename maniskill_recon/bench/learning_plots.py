"""The learning figures, regenerated from ``learning.json`` (the runs' evaluation logs).

- ``learning_curves.png`` (the paper's Fig. 8): greedy success rate and mean episode return on the
  training distribution against env steps, per method and training targets: mean over seeds, band =
  the 95% t-interval over seeds (no band with one seed).
- ``learning_generalisation.png``: held-out greedy success per method against the scramble depth of
  unseen 16-module targets, and against the module count (random targets of 8, 16, 24 and 32 modules,
  depths 4, 8 and 16 pooled); the paper's pipeline also with policy-guided beam search.
- ``learning_per_step_reward.png`` (Fig. 9): the reward -LB/N after every move of a greedy episode
  from the start of each structure (``default16``, ``station16``), for the BC and the paper's policies.

``python -m maniskill_recon.bench.learning_plots leaderboard/learning.json`` redraws all three.
"""

from __future__ import annotations

import io
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from maniskill_recon.bench.learning_stats import mean_ci
from maniskill_recon.bench.learning_suites import DEPTHS, DEPTHS32
from maniskill_recon.model.files import write_bytes_atomic

CURVES = "learning_curves.png"
GENERALISATION = "learning_generalisation.png"
PER_STEP = "learning_per_step_reward.png"
SIZE_SUITES = {8: "random8", 16: "unseen16", 24: "random24", 32: "random32"}


def _save(fig: Any, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes_atomic(path, buf.getvalue())
    return path


def band(values: list[list[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of ``values`` (seeds x points): mean, and the 95% t-interval's low and high ends
    (equal to the mean where fewer than two seeds have the point)."""
    mean, lo, hi = [], [], []
    for col in zip(*values, strict=True):
        m, h, _ = mean_ci(list(col))
        m = np.nan if m is None else m
        mean.append(m)
        lo.append(m - (h or 0.0))
        hi.append(m + (h or 0.0))
    return np.array(mean), np.array(lo), np.array(hi)


def _label(r: dict[str, Any]) -> str:
    return r["method"] + (" (paper)" if r.get("paper") and "Table I" not in r["method"] else "")


def _curves(ax_row: Any, runs: list[dict[str, Any]]) -> None:
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        if r["history"] and len(r["history"]) > 1:
            by_method[_label(r)].append(r)
    for method, rs in sorted(by_method.items()):
        steps = sorted({h["step"] for r in rs for h in r["history"]})
        for ax, key, scale in ((ax_row[0], "success_rate", 100.0), (ax_row[1], "mean_return", 1.0)):
            table = [
                [
                    next((scale * h[key] for h in r["history"] if h["step"] == s and key in h), None)
                    for s in steps
                ]
                for r in rs
            ]
            m, lo, hi = band(table)
            if np.isnan(m).all():
                continue
            line = ax.plot(steps, m, label=f"{method} ({len(rs)} seeds)", ls="-" if "bc" in method else "--")[
                0
            ]
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.15)


def _success(r: dict[str, Any], suites: list[str], kind: str) -> float | None:
    res = r["heldout"]
    if not all(s in res and kind in res[s] for s in suites):
        return None
    ok = [x for s in suites for x in res[s][kind]["success"]]
    return 100.0 * sum(ok) / len(ok)


def _generalisation(ax_row: Any, runs: list[dict[str, Any]]) -> None:
    by_method: dict[str, list[dict]] = defaultdict(list)
    for r in runs:
        by_method[_label(r)].append(r)
    axes = (
        (ax_row[0], list(DEPTHS), lambda d: [f"unseen16-d{d}"]),
        (ax_row[1], list(SIZE_SUITES), lambda n: [f"{SIZE_SUITES[n]}-d{d}" for d in DEPTHS32]),
    )
    for method, rs in sorted(by_method.items()):
        kinds = ["greedy"] + (
            ["beam"] if any("beam" in next(iter(r["heldout"].values())) for r in rs) else []
        )
        for kind in kinds:
            for ax, xs, suites in axes:
                m, lo, hi = band([[_success(r, suites(x), kind) for x in xs] for r in rs])
                if np.isnan(m).all():
                    continue
                name = method + (" beam" if kind == "beam" else "")
                line = ax.plot(
                    xs, m, marker="o", ms=3, label=f"{name} ({len(rs)})", ls=":" if kind == "beam" else "-"
                )[0]
                ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.12)


def plot_all(json_path: str | Path, out_dir: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(Path(json_path).read_text())
    prov = data["provenance"]
    caption = f"commit {prov['commit'][:12]} · {prov['command']}"
    out = Path(out_dir)
    by_targets: dict[str, list[dict]] = defaultdict(list)
    for r in data["runs"]:
        by_targets[r.get("targets", "default16")].append(r)
    targets = sorted(by_targets)
    paths = []
    for name, draw, labels in (
        (CURVES, _curves, (("env steps", "greedy success (%)"), ("env steps", "mean episode return"))),
        (
            GENERALISATION,
            _generalisation,
            (
                ("scramble depth (unseen 16-module targets)", "success (%), greedy and beam"),
                ("modules (random targets, depths 4-16)", "success (%), greedy and beam"),
            ),
        ),
    ):
        fig, axes = plt.subplots(len(targets), 2, figsize=(13, 4.2 * len(targets)), squeeze=False)
        for row, t in zip(axes, targets, strict=True):
            draw(row, by_targets[t])
            for ax, (xl, yl) in zip(row, labels, strict=True):
                ax.set(xlabel=xl, ylabel=yl, title=f"trained on {t}")
            row[0].legend(fontsize=7)
        fig.suptitle(caption, fontsize=7)
        paths.append(_save(fig, out / name))
        plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    per_step = [r for r in data["runs"] if r.get("per_step_reward")]
    names = sorted({t for r in per_step for t in r["per_step_reward"]})
    for ax, task in zip(axes, names, strict=False):
        for r in per_step:
            rewards = r["per_step_reward"][task]
            label = f"{r['method']} {r.get('targets', '')} seed {r['seed']}"
            ax.plot(range(1, len(rewards) + 1), rewards, marker=".", label=label)
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set(xlabel="step", ylabel="reward -LB/N", title=f"greedy episode from the start of {task}")
        ax.legend(fontsize=7)
    fig.suptitle(caption, fontsize=7)
    paths.append(_save(fig, out / PER_STEP))
    plt.close(fig)
    return paths


if __name__ == "__main__":
    src = Path(sys.argv[1] if len(sys.argv) > 1 else "leaderboard/learning.json")
    print("\n".join(str(p) for p in plot_all(src, src.parent)))

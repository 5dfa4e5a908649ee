"""The learning figures, regenerated from ``learning.json`` (the runs' evaluation logs).

- ``learning_curves.png`` (the paper's Fig. 8): greedy success rate and mean episode return on the
  training distribution against env steps, per method: mean over seeds, band = min..max.
- ``learning_per_step_reward.png`` (Fig. 9): the reward -LB/N after every move of a greedy episode
  from the start of each structure (``default16``, ``station16``), for the IL and IL + A3C policies.

``python -m maniskill_recon.bench.learning_plots leaderboard/learning.json`` redraws both.
"""

from __future__ import annotations

import io
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from maniskill_recon.model.files import write_bytes_atomic

CURVES = "learning_curves.png"
PER_STEP = "learning_per_step_reward.png"


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes_atomic(path, buf.getvalue())
    return path


def plot_all(json_path: str | Path, out_dir: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(Path(json_path).read_text())
    prov = data["provenance"]
    caption = f"commit {prov['commit'][:12]} · {prov['command']}"
    out = Path(out_dir)
    runs_by_method: dict[str, list[dict]] = defaultdict(list)
    for r in data["runs"]:
        if r["algo"] != "il":
            runs_by_method[r["method"]].append(r)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for method, runs in sorted(runs_by_method.items()):
        steps = sorted({h["step"] for r in runs for h in r["history"]})
        for ax, key, scale in ((axes[0], "success_rate", 100.0), (axes[1], "mean_return", 1.0)):
            # runs of one method are evaluated at the same steps; a missing point (older log) is skipped
            table = (
                np.array(
                    [
                        [
                            next((h.get(key, np.nan) for h in r["history"] if h["step"] == s), np.nan)
                            for s in steps
                        ]
                        for r in runs
                    ],
                    dtype=float,
                )
                * scale
            )
            if np.isnan(table).all():
                continue
            line = ax.plot(
                steps,
                np.nanmean(table, 0),
                label=f"{method} ({len(runs)} seeds)",
                ls="-" if method.startswith("il+") else "--",
            )[0]
            ax.fill_between(
                steps, np.nanmin(table, 0), np.nanmax(table, 0), color=line.get_color(), alpha=0.15
            )
    axes[0].set(xlabel="env steps", ylabel="greedy success (%)", title="success on the training distribution")
    axes[1].set(xlabel="env steps", ylabel="mean episode return", title="return (reward -LB/N per step)")
    axes[0].legend(fontsize=8)
    fig.suptitle(caption, fontsize=7)
    paths = [_save(fig, out / CURVES)]
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    per_step = [r for r in data["runs"] if r.get("per_step_reward")]
    names = sorted({t for r in per_step for t in r["per_step_reward"]})
    for ax, task in zip(axes, names, strict=False):
        for r in per_step:
            rewards = r["per_step_reward"][task]
            ax.plot(range(1, len(rewards) + 1), rewards, marker=".", label=f"{r['method']} seed {r['seed']}")
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set(xlabel="step", ylabel="reward -LB/N", title=f"greedy episode from the start of {task}")
        ax.legend(fontsize=8)
    fig.suptitle(caption, fontsize=7)
    paths.append(_save(fig, out / PER_STEP))
    plt.close(fig)
    return paths


if __name__ == "__main__":
    src = Path(sys.argv[1] if len(sys.argv) > 1 else "leaderboard/learning.json")
    print("\n".join(str(p) for p in plot_all(src, src.parent)))

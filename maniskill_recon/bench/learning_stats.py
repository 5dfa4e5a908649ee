"""The learning table: per-seed metrics of the held-out suites, then mean and 95% interval over seeds."""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from typing import Any

GROUPS = {  # table column prefix -> suites pooled in it
    "scr16_d2_8": ("scramble16-d2", "scramble16-d4", "scramble16-d6", "scramble16-d8"),
    "scr16_d10_16": ("scramble16-d10", "scramble16-d12", "scramble16-d14", "scramble16-d16"),
    "station16": ("station16",),
    "unseen16": ("unseen16",),
}
METHODS = ("il", "a3c", "il+a3c", "il+a3c beam", "ppo", "il+ppo", "sac", "il+sac")
COLUMNS = [
    "method",
    "seeds",
    "train_env_steps",
    "train_wall_s",
    "steps_to_90",
    "train_success",
    "scr16_d2_8_success",
    "scr16_d10_16_success",
    "scr16_moves_per_lb",
    "scr16_steps",
    "station16_success",
    "station16_moves_per_lb",
    "unseen16_success",
    "unseen16_moves_per_lb",
]
NOTES = """\
Protocol (`maniskill_recon/bench/learning.py`): training on the default spacecraft's target from starts \
scrambled by 1..16 random moves, {total_steps:,} env steps per RL run, {seeds} seeds per method; `il+X` = X \
started from the same seed's IL policy. Held-out tasks, each played once, greedy with the legal-action mask \
(4N step limit): scrambles of the default spacecraft (`scr16`, depths 2-8 and 10-16, 8 tasks per depth), \
`station16` (the second 16-module structure: its own start plus 4 scrambles of its target per depth) and \
`unseen16` (32 random 16-module targets). `il+a3c beam`: beam search over the IL + A3C policies' top moves \
(width 16, top 8, {beam_time} s per task). Cells: mean over seeds ± half-width of the 95% t-interval \
(no interval with one seed); success in %; moves/LB and steps over the solved tasks. `steps_to_90`: env \
steps until the greedy evaluation on the training distribution (64 fixed episodes, every budget/10 steps) \
first reached 90% success, mean over the seeds that reached it (how many in brackets). \
`train_env_steps` of IL-initialised runs counts the RL steps only; the `il` row's are its GAIL roll-outs. \
Wall times are for one run on this shared 2-core machine (A3C: 2 worker processes). Runs from commit(s) \
{commits}."""


def first_step_reaching(history: Sequence[dict[str, Any]], level: float) -> int | None:
    """The first evaluated env step whose success rate is at least ``level`` (None: never)."""
    for h in sorted(history, key=lambda h: h["step"]):
        if h["success_rate"] >= level:
            return int(h["step"])
    return None


def mean_ci(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    """Mean, half-width of the 95% t-interval (None below two values) and count of the finite values."""
    v = [float(x) for x in values if x is not None and math.isfinite(x)]
    if not v:
        return None, None, 0
    if len(v) == 1:
        return v[0], None, 1
    from scipy.stats import t

    return (
        statistics.fmean(v),
        float(t.ppf(0.975, len(v) - 1)) * statistics.stdev(v) / math.sqrt(len(v)),
        len(v),
    )


def fmt(values: Sequence[float | None], digits: int = 1) -> str | None:
    m, h, _ = mean_ci(values)
    if m is None:
        return None
    return f"{m:.{digits}f}" if h is None else f"{m:.{digits}f} ± {h:.{digits}f}"


def suite_metrics(result: dict[str, Any], suites: Sequence[str], kind: str) -> dict[str, float | None]:
    """Success %, moves/LB and steps of the solved, pooled over ``suites`` of one run's held-out result."""
    success, moves, lb = [], [], []
    for s in suites:
        r = result[s][kind]
        success += r["success"]
        moves += r["moves"]
        lb += r["lb"]
    solved = [(m, b) for ok, m, b in zip(success, moves, lb, strict=True) if ok and b > 0]
    return {
        "success": 100.0 * sum(success) / len(success),
        "moves_per_lb": statistics.fmean(m / b for m, b in solved) if solved else None,
        "steps": statistics.fmean(m for m, _ in solved) if solved else None,
    }


def aggregate(records: list[dict[str, Any]], suites: Sequence[str]) -> list[dict[str, Any]]:
    """One table row per method (see :data:`COLUMNS`)."""
    groups = {g: tuple(s for s in ss if s in suites) for g, ss in GROUPS.items()}
    rows = []
    for method in METHODS:
        base = method.removesuffix(" beam")
        kind = "beam" if method.endswith(" beam") else "greedy"
        recs = [r for r in records if r["method"] == base and kind in next(iter(r["heldout"].values()))]
        if not recs:
            continue
        reached = [r["steps_to_90"] for r in recs]
        hit = [s for s in reached if s is not None]
        row: dict[str, Any] = {
            "method": method,
            "seeds": len(recs),
            "train_env_steps": fmt([r["train_env_steps"] for r in recs], 0),
            "train_wall_s": fmt([r["train_wall_s"] for r in recs], 0),
            "steps_to_90": None
            if base == "il"
            else (
                f"{statistics.fmean(hit):,.0f} ({len(hit)}/{len(recs)})"
                if hit
                else f"not reached (0/{len(recs)})"
            ),
            "train_success": fmt(
                [100 * r["history"][-1]["success_rate"] if r["history"] else None for r in recs]
            ),
        }
        for g, ss in groups.items():
            if not ss:
                continue
            per_seed = [suite_metrics(r["heldout"], ss, kind) for r in recs]
            row[f"{g}_success"] = fmt([m["success"] for m in per_seed])
            row[f"{g}_moves_per_lb"] = fmt([m["moves_per_lb"] for m in per_seed], 3)
            row[f"{g}_steps"] = fmt([m["steps"] for m in per_seed])
        scr = groups["scr16_d2_8"] + groups["scr16_d10_16"]
        if scr:
            per_seed = [suite_metrics(r["heldout"], scr, kind) for r in recs]
            row["scr16_moves_per_lb"] = fmt([m["moves_per_lb"] for m in per_seed], 3)
            row["scr16_steps"] = fmt([m["steps"] for m in per_seed])
        rows.append(row)
    return rows

"""The learning table: per-seed metrics of the held-out suites, then mean and 95% interval over seeds.

:func:`aggregate` gives the rows, whose keys are exactly :data:`COLUMNS` (None where a method has no
such number), and, separately, every suite's own numbers (``per_suite`` in ``learning.json``).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from typing import Any

from maniskill_recon.bench.learning_methods import METHODS, TARGETS
from maniskill_recon.bench.learning_suites import DEPTHS, DEPTHS32

GROUPS = {  # table column prefix -> suites pooled in it
    "scr16": tuple(f"scramble16-d{d}" for d in DEPTHS),
    "unseen16_d2_8": tuple(f"unseen16-d{d}" for d in DEPTHS if d <= 8),
    "unseen16_d10_16": tuple(f"unseen16-d{d}" for d in DEPTHS if d > 8),
    "reshape16": ("reshape16",),
    "station16": ("station16",),
    "random32": tuple(f"random32-d{d}" for d in DEPTHS32),
}
ROW_METHODS = (*METHODS, "bc+gail+a3c [Table I]", "bc+gail+a3c beam")
COLUMNS = [
    "method",
    "targets",
    "seeds",
    "train_env_steps",
    "train_wall_s",
    "steps_to_90",
    "train_success",
    "scr16_success",
    "unseen16_d2_8_success",
    "unseen16_d10_16_success",
    "unseen16_moves_per_lb",
    "reshape16_success",
    "reshape16_moves_per_lb",
    "station16_success",
    "random32_success",
]
NOTES = """\
Protocol (`maniskill_recon/bench/learning.py`, methods and budgets in `learning_methods.py`): `targets` \
`default16` = trained on the default spacecraft's target from starts scrambled by 1..16 random moves (the \
paper's set-up); `random` = goal-conditioned on random 8..24-module targets with fresh type names and a \
depth curriculum. `bc` = behaviour cloning of reversed random walks; `gail` = discriminator (eq. 1, sign \
corrected) and policy updated in turn on the current policy's trajectories; `X+Y` = Y started from X's \
policy; `bc+gail+a3c` is the paper's pipeline (Alg. 1). Each method's rates were swept (Table I's, 10x, \
100x; 1 seed, {sweep:,} env steps) and chosen on `validation16`; `[Table I]` = the paper's pipeline at Table \
I's rates. {full:,} env steps per RL/GAIL stage, {seeds} seeds. Held-out tasks, each played once, greedy \
with the legal-action mask (4N step limit): `scr16` scrambles of the default target (depths 2-16), \
`unseen16` scrambles of unseen random 16-module targets (depths 2-8 and 10-16), `reshape16` random \
16-module reshapes, `station16` the second structure, `random32` scrambles of 32-module targets (depths \
4, 8, 16). `beam`: beam search over the paper's pipeline's policies ({beam_time} s per task), or the greedy \
roll-out where it is shorter or the beam found no plan in time (as the planner `il_a3c_beam`). Cells: \
mean over seeds ± half-width of the 95% t-interval (none with one seed); success in %; moves/LB over the \
solved. `steps_to_90`: env steps until the evaluation on the training distribution first reached 90% \
(seeds that reached it in brackets). Per-suite numbers: `per_suite` in learning.json. Runs from commit(s) \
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


def with_greedy_fallback(beam: dict[str, list], greedy: dict[str, list]) -> tuple[list[bool], list[int]]:
    """Per task, the shorter of the beam's plan and the greedy roll-out's (either one where the other
    found none), as the planner ``il_a3c_beam`` answers: success and moves."""
    ok, moves = [], []
    for b_ok, b_m, g_ok, g_m in zip(
        beam["success"], beam["moves"], greedy["success"], greedy["moves"], strict=True
    ):
        found = [m for hit, m in ((b_ok, b_m), (g_ok, g_m)) if hit]
        ok.append(bool(found))
        moves.append(min(found) if found else 0)
    return ok, moves


def suite_metrics(result: dict[str, Any], suites: Sequence[str], kind: str) -> dict[str, float | None]:
    """Success %, moves/LB and steps of the solved, pooled over ``suites`` of one run's held-out result."""
    success, moves, lb = [], [], []
    for s in suites:
        r = result[s][kind]
        ok, mv = r["success"], r["moves"]
        if kind == "beam":
            ok, mv = with_greedy_fallback(r, result[s]["greedy"])
        success += ok
        moves += mv
        lb += r["lb"]
    solved = [(m, b) for ok, m, b in zip(success, moves, lb, strict=True) if ok and b > 0]
    return {
        "success": 100.0 * sum(success) / len(success),
        "moves_per_lb": statistics.fmean(m / b for m, b in solved) if solved else None,
        "steps": statistics.fmean(m for m, _ in solved) if solved else None,
    }


def _steps_to_90(recs: list[dict[str, Any]]) -> str | None:
    if all(not r["train_env_steps"] for r in recs):
        return None
    hit = [r["steps_to_90"] for r in recs if r["steps_to_90"] is not None]
    return f"{statistics.fmean(hit):,.0f} ({len(hit)}/{len(recs)})" if hit else f"not reached (0/{len(recs)})"


def aggregate(
    records: list[dict[str, Any]], suites: Sequence[str]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(rows with exactly :data:`COLUMNS`, per-suite rows), one row per method and training targets."""
    groups = {g: tuple(s for s in ss if s in suites) for g, ss in GROUPS.items()}
    rows, per_suite = [], []
    for targets in TARGETS:
        for method in ROW_METHODS:
            base = method.removesuffix(" beam")
            kind = "beam" if method.endswith(" beam") else "greedy"
            recs = [
                r
                for r in records
                if r["method"] == base
                and r["targets"] == targets
                and kind in next(iter(r["heldout"].values()))
            ]
            if not recs:
                continue
            row: dict[str, Any] = dict.fromkeys(COLUMNS)
            row.update(
                method=method,
                targets=targets,
                seeds=len(recs),
                train_env_steps=fmt([r["train_env_steps"] for r in recs], 0),
                train_wall_s=fmt([r["train_wall_s"] for r in recs], 0),
                steps_to_90=_steps_to_90(recs),
                train_success=fmt(
                    [100 * r["history"][-1]["success_rate"] if r["history"] else None for r in recs]
                ),
            )
            for g, ss in groups.items():
                if not ss:
                    continue
                per_seed = [suite_metrics(r["heldout"], ss, kind) for r in recs]
                row[f"{g}_success"] = fmt([m["success"] for m in per_seed])
                if f"{g}_moves_per_lb" in row:
                    row[f"{g}_moves_per_lb"] = fmt([m["moves_per_lb"] for m in per_seed], 3)
            unseen = groups["unseen16_d2_8"] + groups["unseen16_d10_16"]
            if unseen:
                row["unseen16_moves_per_lb"] = fmt(
                    [suite_metrics(r["heldout"], unseen, kind)["moves_per_lb"] for r in recs], 3
                )
            for s in suites:
                per_seed = [suite_metrics(r["heldout"], [s], kind) for r in recs]
                per_suite.append(
                    {
                        "method": method,
                        "targets": targets,
                        "suite": s,
                        "seeds": len(recs),
                        **{
                            k: mean_ci([m[k] for m in per_seed])[0]
                            for k in ("success", "moves_per_lb", "steps")
                        },
                    }
                )
            rows.append(row)
    return rows, per_suite

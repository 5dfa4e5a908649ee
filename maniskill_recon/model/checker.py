"""Check a plan against a task with the reference model."""

from __future__ import annotations

from dataclasses import dataclass

from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Task


@dataclass(frozen=True)
class CheckResult:
    """Outcome of :func:`check_plan`. ``ok`` iff every move is legal and the target is reached."""

    ok: bool
    message: str
    moves_applied: int
    final: Configuration
    lower_bound: int
    unsatisfied: int


def check_plan(task: Task, plan: Plan) -> CheckResult:
    """Play ``plan`` from the task's initial configuration; stop at the first illegal move."""
    config = task.initial
    lb = task.lower_bound()
    for n, move in enumerate(plan.moves):
        reason = config.illegal_reason(move)
        if reason is not None:
            return CheckResult(False, f"move {n}: {reason}", n, config, lb, task.target.lower_bound(config))
        config = config.apply_unchecked(move)
    left = task.target.lower_bound(config)
    if left:
        msg = f"the plan ends after {len(plan.moves)} moves with {left} target entries unsatisfied"
        return CheckResult(False, msg, len(plan.moves), config, lb, left)
    return CheckResult(
        True,
        f"ok: {len(plan.moves)} moves reach the target (lower bound {lb})",
        len(plan.moves),
        config,
        lb,
        0,
    )

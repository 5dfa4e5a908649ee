"""Human-readable tables of plans (rich)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners.base import PlanResult


def plan_table(task: Task, plan: Plan) -> Table:
    """One row per move: module, type, from, to, orientation, LB after the move."""
    table = Table(title=f"{task.name}: {len(plan.moves)} moves (lower bound {task.lower_bound()})")
    for col in ("#", "module", "type", "from", "to", "onto/face", "faces", "LB after"):
        table.add_column(col, justify="right" if col in ("#", "module", "LB after") else "left")
    config = task.initial
    for n, move in enumerate(plan.moves):
        i = config.ids.index(move.module)
        src = config.cells[i]
        dest = config.destination(move)
        config = config.apply(move)
        table.add_row(
            str(n),
            str(move.module),
            config.types[i],
            _cell(src),
            _cell(dest or ()),
            f"{move.onto}/{move.face}",
            "".join(move.faces),
            str(task.target.lower_bound(config)),
        )
    return table


def _cell(cell: tuple[int, ...]) -> str:
    return "(" + ",".join(str(c) for c in cell) + ")"


def proof(task: Task, result: PlanResult) -> str:
    """Why a plan is optimal, or how far from a proven bound it may be, in one sentence."""
    if result.plan is None:
        return f"no plan; proven lower bound {result.lower_bound}"
    n, lb = len(result.plan.moves), task.lower_bound()
    if result.optimal and n == lb:
        return (
            f"optimal: {n} moves = the lower bound ({lb} target cells are not yet filled right, "
            "and a move fills at most one)"
        )
    if result.optimal:
        return f"optimal: {n} moves = the bound {result.lower_bound} proven by exhausting A* (task LB {lb})"
    return f"{n} moves, not proven optimal: proven lower bound {result.lower_bound}"


def print_result(task: Task, result: PlanResult, console: Console | None = None) -> None:
    console = console or Console(width=max(100, Console().width))
    if result.plan is not None:
        console.print(plan_table(task, result.plan))
    status = "optimal (proven)" if result.optimal else f"proven lower bound {result.lower_bound}"
    moves = "no plan" if result.plan is None else f"{len(result.plan.moves)} moves"
    console.print(
        f"planner {result.planner}: {moves}, {status}, {result.wall_s:.3f} s, {result.expanded} expansions"
    )

"""``arm_greedy``: plans whose every move walker5 can carry out from a base face it can walk to.

The lattice planners only know which moves are *legal*; this one emits a move only when
:func:`~maniskill_recon.motion.feasibility.executable` says the arm can do it from a base face
reachable on the surface map from where the arm stands (the base after the previous carry; the first
carry may start anywhere), so the plan replays with base tracking exactly like
:func:`~maniskill_recon.motion.feasibility.count_executable` and :func:`~maniskill_recon.sim.execute
.execute_plan` do.

Search: greedy over the canonical steps of :class:`SearchProblem`, class by class (LB -1, then 0,
then +1). Within a class the candidates are ordered by a cheap score (short carries first, then
destinations near the arm; 0 and +1 moves only when they bring a misplaced module closer to a free
target cell of its type, or move a module out of a wrong target cell) and checked *lazily* in that
order: feasibility checks cost ~0.1-1 s, so the first executable candidate is taken. Results are
cached by (cells, orientations, move, base); a failure of the move itself (plan_handling found no
base face at all) is cached for every base. Visited states are never re-entered.

First the ``best`` lattice plan is repaired (:mod:`.relay`): replayed with base tracking, each move
done directly, with another free orientation, or through a relay carry, a move none of these serve
postponed; for a small task that is often the whole plan. The greedy search below starts where the
repair stopped; at a dead end it steps back, into the repaired carries too.

Cost reported in ``info``: ``carries`` (moves) and ``walking_steps``. When the target is not reached
within the time limit (or every candidate was refused), ``plan`` is None and ``info`` says how far
the search got (``partial_moves``, ``unsatisfied``, ``stopped``) and holds the partial plan.
"""

from __future__ import annotations

import math
from typing import Any

from maniskill_recon.model.lattice import ORIGIN, Cell, cut_cells
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.best import best
from maniskill_recon.planners.problem import SearchProblem, State, Step
from maniskill_recon.planners.relay import Carry, RelayChecker, carry_to, repair

DEFAULT_TIME_LIMIT_S = 120.0
#: share of the budget the lattice planner (``best``) may use for the reference plan
FAST_SHARE = 0.1
#: share of the rest the repair of that plan (:mod:`.relay`) may use before the greedy search
REPAIR_SHARE = 0.7
#: at most this many candidates of each LB class (-1, 0, +1) are checked per state
CHECKS_PER_CLASS = {-1: 10, 0: 8, 1: 4}
#: ... and in the wide pass that follows when none of those is executable
WIDE_CHECKS_PER_CLASS = {-1: 40, 0: 40, 1: 20}
#: LB-improving moves checked after a relay move (the lookahead)
LOOKAHEAD = 6


def _dist(a: Cell, b: Cell) -> float:
    return math.dist(a, b)


class _Feasibility:
    """``executable`` with a cache keyed by (cells, orientations, move, base node); the answers
    themselves come from ``shared`` (the relay checks' cache), computed there when new."""

    def __init__(self, shared: RelayChecker) -> None:
        self.cache: dict[tuple, tuple[bool, str, dict[str, Any]]] = {}
        self.refused: dict[tuple, str] = {}  # (cells, orientations, move) -> reason, for any base
        self.checks = self.hits = 0
        self.shared = shared

    def __call__(self, problem: SearchProblem, s: State, step: Step, base: int | None, smap) -> tuple:
        move = problem.to_move(s, step)
        k0 = (s.cells, s.orientations, move)
        if k0 in self.refused:
            self.hits += 1
            return False, self.refused[k0], {}, move
        key = (*k0, base)
        if key in self.cache:
            self.hits += 1
            return (*self.cache[key], move)
        self.checks += 1
        ok, reason, det = self.shared.full(problem.configuration(s), move, base)
        self.cache[key] = (ok, reason, det)
        if not ok and not reason.startswith(("no base face walkable", "the arm's base")):
            self.refused[k0] = reason
        return ok, reason, det, move


def _open_targets(problem: SearchProblem, s: State) -> dict[int, list[Cell]]:
    """Per type: the target cells not yet satisfied."""
    sat = {c for i, c in enumerate(s.cells) if problem.satisfies(i, c, s.orientations[i])}
    out: dict[int, list[Cell]] = {}
    for cell, (t, _o) in problem.entry_at.items():
        if cell not in sat:
            out.setdefault(t, []).append(cell)
    return out


def _ordered(
    problem: SearchProblem, s: State, steps: list[Step], delta: int, base_cell: Cell | None, wide: bool
) -> list[Step]:
    """Candidates of one class, most promising first (see the module docstring); ``wide`` appends
    the 0/+1 moves that make no progress, shortest carry first."""

    def carry(st: Step) -> tuple:
        return (_dist(s.cells[st[0]], st[1]), 0.0 if base_cell is None else _dist(base_cell, st[1]))

    if delta == -1:
        return sorted(steps, key=carry)
    targets = _open_targets(problem, s)
    scored, rest = [], []
    for st in steps:
        i, cell = st[0], st[1]
        open_t = [c for c in targets.get(problem.type_of[i], []) if c != s.cells[i]]
        before = min((_dist(s.cells[i], c) for c in open_t), default=0.0)
        after = min((_dist(cell, c) for c in open_t), default=0.0)
        wrong = s.cells[i] in problem.entry_at and not problem.satisfies(i, s.cells[i], s.orientations[i])
        if open_t and (after < before or (wrong and cell not in problem.entry_at)):
            scored.append(((after - before, *carry(st)), st))
        else:
            rest.append((carry(st), st))
    scored.sort(key=lambda x: x[0])
    rest.sort(key=lambda x: x[0])
    return [st for _, st in scored] + ([st for _, st in rest] if wide else [])


def _step_of(problem: SearchProblem, s: State, move) -> Step:
    """The search step doing the legal ``move`` in ``s``."""
    config = problem.configuration(s)
    i = config.ids.index(move.module)
    after = config.apply(move)
    cell, o = after.cells[i], after.orientations[i]
    delta = int(problem.satisfies(i, s.cells[i], s.orientations[i])) - int(problem.satisfies(i, cell, o))
    return (i, cell, o, delta)


def _locks_in(problem: SearchProblem, s: State, step: Step) -> bool:
    """Whether ``step`` makes a misplaced module (other than the moved one) a cut cell: docking
    onto a module that still has to leave buries it under the new arrival."""
    misplaced = [
        j
        for j, (c, o) in enumerate(zip(s.cells, s.orientations, strict=True))
        if j != step[0] and not problem.satisfies(j, c, o)
    ]
    if not misplaced:
        return False
    child = problem.apply(s, step)
    before, after = cut_cells(set(s.cells), ORIGIN), cut_cells(set(child.cells), ORIGIN)
    return any(child.cells[j] in after and s.cells[j] not in before for j in misplaced)


def _unseen_steps(problem: SearchProblem, s: State, delta: int, seen: set, locking: bool) -> list[Step]:
    """The steps of class ``delta`` from ``s`` into states not in ``seen``; without ``locking``, only
    those that lock no misplaced module in (:func:`_locks_in`)."""
    cands = [st for st in problem.steps(problem.expand(s), delta) if problem.apply(s, st).key not in seen]
    return cands if locking else [st for st in cands if not _locks_in(problem, s, st)]


def _may_improve(problem: SearchProblem, child: State, seen: set, feas: _Feasibility) -> bool:
    """Whether one of the LB-improving moves that :func:`_first_ok`'s lookahead may check in
    ``child`` (the :data:`LOOKAHEAD` shortest carries, ties included) is executable from some base:
    a move executable from the base a carry leaves is executable from some base, so when none is,
    the lookahead fails whatever that base, and the carry before it need not be checked (a "yes"
    costs several times a "no": asked first, the carry itself was executable and then led nowhere in
    most relay moves of random 16-module reshapes)."""
    cands = _unseen_steps(problem, child, -1, seen, locking=CHECKS_PER_CLASS[-1] < LOOKAHEAD)
    if not cands:
        return False
    dist = {st: _dist(child.cells[st[0]], st[1]) for st in cands}
    cut = sorted(dist.values())[min(LOOKAHEAD, len(cands)) - 1]
    near = sorted((st for st in cands if dist[st] <= cut), key=lambda st: dist[st])
    return any(feas(problem, child, st, None, None)[0] for st in near)


def _first_ok(
    problem: SearchProblem,
    s: State,
    base: int | None,
    seen: set,
    feas: _Feasibility,
    deadline: Deadline,
    delta: int,
    cap: int,
    lookahead: bool,
) -> tuple[Step, dict] | None:
    """The first executable candidate of class ``delta`` (at most ``cap`` checked). With
    ``lookahead`` a candidate counts only if an LB-improving move is executable right after it, so
    relay moves (0, +1) lead somewhere instead of wandering."""
    smap = SurfaceMap.build(problem.configuration(s)) if base is not None else None
    if smap is not None and base not in smap.graph:
        base, smap = None, None
    base_cell = None if base is None else s.cells[base // 6]
    wide = cap > CHECKS_PER_CLASS[delta]
    # the capped pass never locks a misplaced module in (the wide pass may, if it must)
    cands = _unseen_steps(problem, s, delta, seen, locking=wide)
    for st in _ordered(problem, s, cands, delta, base_cell, wide)[:cap]:
        if deadline.expired():
            return None
        child = problem.apply(s, st)
        follow = lookahead and not problem.is_goal(child)
        if follow and not _may_improve(problem, child, seen | {child.key}, feas):
            continue
        ok, _reason, det, _move = feas(problem, s, st, base, smap)
        if not ok:
            continue
        if not follow:
            return st, det
        if _first_ok(
            problem, child, det["base_node"], seen | {child.key}, feas, deadline, -1, LOOKAHEAD, False
        ):
            return st, det
    return None


def _relay_endgame(
    problem: SearchProblem, s: State, base: int | None, seen: set, check: RelayChecker, deadline: Deadline
) -> list[tuple[Step, dict]] | None:
    """A misplaced module carried into an open target cell of its type through a relay (possibly
    turned on the way): the moves the greedy classes cannot make, since they keep a module's
    orientation until it docks in its target cell."""
    config = problem.configuration(s)
    targets = _open_targets(problem, s)
    misplaced = [i for i in range(1, problem.n) if not problem.satisfies(i, s.cells[i], s.orientations[i])]
    for i in sorted(
        misplaced,
        key=lambda i: (
            min((_dist(s.cells[i], c) for c in targets.get(problem.type_of[i], [])), default=math.inf),
            i,
        ),
    ):
        for cell in sorted(targets.get(problem.type_of[i], []), key=lambda c: (_dist(s.cells[i], c), c))[:2]:
            o_entry = problem.entry_at[cell][1]
            goal = (config.ids[i], cell, s.orientations[i] if o_entry is None else o_entry)
            got = carry_to(problem.task, config, base, goal, check, deadline)
            if deadline.expired():
                return None
            if got is None:
                continue
            out, t = [], s
            for c in got[0]:
                step = _step_of(problem, t, c.move)
                t = problem.apply(t, step)
                out.append((step, c.details))
            if all(problem.apply(s, st).key not in seen for st, _ in out[:1]) and t.key not in seen:
                return out
    return None


def _pick(
    problem: SearchProblem,
    s: State,
    base: int | None,
    seen: set,
    feas: _Feasibility,
    check: RelayChecker,
    deadline: Deadline,
) -> list[tuple[Step, dict]] | None:
    """The next carries: the first executable candidate of a capped pass over the classes, a relay
    into a target cell when no LB-improving move is executable, then a wider pass."""
    for caps in (CHECKS_PER_CLASS, WIDE_CHECKS_PER_CLASS):
        for delta in (-1, 0, 1):
            got = _first_ok(problem, s, base, seen, feas, deadline, delta, caps[delta], delta != -1)
            if got is not None:
                return [got]
            if deadline.expired():
                return None
            if delta == -1 and caps is CHECKS_PER_CLASS:
                relay = _relay_endgame(problem, s, base, seen, check, deadline)
                if relay is not None or deadline.expired():
                    return relay
    return None


@register("arm_greedy")
def arm_greedy(
    task: Task, time_limit: float | None = None, seed: int = 0, bound: int | None = None
) -> PlanResult:
    """Repair of the ``best`` plan with executable carries, then greedy search (default budget 120 s).

    ``bound``: the carries of a plan the caller holds. The search stops (``stopped="bound"``, no
    plan) once its carries so far plus the modules still unsatisfied reach it: each of those needs
    a carry, so the plan it is building would have at least ``bound`` carries (it steps back only at
    dead ends, which it would have to reach first)."""
    deadline = Deadline(DEFAULT_TIME_LIMIT_S if time_limit is None else time_limit)
    lb = task.lower_bound()
    ref = best(task, time_limit=FAST_SHARE * (deadline.remaining() or 0.0), seed=seed)
    carries: list[Carry] = []
    config, base, relays, reoriented, repair_checks = task.initial, None, 0, 0, 0
    # one cache of answers for the repair, the relays and the greedy classes (each keeps its own
    # counts and budgets: the search is the same as with separate caches, only cheaper)
    answers = RelayChecker()
    if ref.plan is not None:
        rep = repair(task, ref.plan, Deadline(REPAIR_SHARE * (deadline.remaining() or 0.0)), answers)
        carries, config, base = rep.carries, rep.config, rep.base
        relays, reoriented, repair_checks = rep.relays, rep.reoriented, rep.checks
    # the search runs from the task's start with the repaired carries as its first steps, so that a
    # dead end can step back into them
    problem = SearchProblem(task)
    s = problem.initial
    feas, check = _Feasibility(answers), RelayChecker(answers)
    done: list[tuple[Step, dict]] = []
    trail = [(s, None)]  # states along ``done`` (and the base the arm stood on there)
    for c in carries:
        step = _step_of(problem, s, c.move)
        done.append((step, c.details))
        s = problem.apply(s, step)
        trail.append((s, c.details["base_node"]))
    assert problem.configuration(s) == config and trail[-1][1] == base
    expanded, stopped, backtracks = 0, None, 0
    seen = {t.key for t, _ in trail}
    while not problem.is_goal(s):
        if deadline.expired():
            stopped = "time limit"
            break
        if bound is not None and len(done) + s.unsatisfied >= bound:
            stopped = "bound"
            break
        expanded += 1
        picked = _pick(problem, s, base, seen, feas, check, deadline)
        if picked is None:
            if deadline.expired():
                stopped = "time limit"
                break
            if not done:
                stopped = "no executable candidate move"
                break
            # a dead end: step back (the dead state stays in ``seen``, so it is never re-entered)
            backtracks += 1
            done.pop()
            trail.pop()
            s, base = trail[-1]
            continue
        for step, det in picked:
            done.append((step, det))
            s, base = problem.apply(s, step), det["base_node"]
            trail.append((s, base))
            seen.add(s.key)
    moves = problem.to_plan([st for st, _ in done]).moves
    walks = [det["walk_steps"] for _, det in done]
    info: dict[str, Any] = dict(
        carries=len(moves),
        walking_steps=sum(walks),
        walk_per_move=walks,
        repaired_carries=len(carries),
        relays=relays,
        reoriented=reoriented,
        reference_moves=ref.num_moves,
        feasibility_checks=feas.checks + check.checks + repair_checks,
        oracle_checks=answers.computed,
        cache_hits=feas.hits,
        unsatisfied=s.unsatisfied,
        backtracks=backtracks,
    )
    result = Plan(task.name, moves)
    if stopped is not None:
        info.update(stopped=stopped, partial_moves=len(moves), partial_plan=result)
        return PlanResult("arm_greedy", None, lb, False, deadline.elapsed(), expanded, info)
    return PlanResult("arm_greedy", result, lb, len(moves) == lb, deadline.elapsed(), expanded, info)

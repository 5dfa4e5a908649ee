"""``arm_aware``: the executable planner, the searches of :mod:`.arm_search` and the greedy repair
within one budget.

One budget (``--time-limit``, default 120 s), in this order:

1. **Incumbent.** Each released sequence policy of :data:`INCUMBENT_POLICIES` gets at most
   :data:`POLICY_SHARE` of the budget, greedy over the moves the arm can carry out
   (``il_a3c_goal_arm``, ``il_a3c_arm``, :mod:`.policy_arm`); the shortest of their plans is the
   incumbent, and one of LB carries is the answer (optimal). The policies are not restricted to the
   search's move model (any orientation they rank).
2. **Up to** :data:`EXACT_MODULES` **modules**: the weighted search (weight :data:`LARGE_WEIGHT`)
   for a plan with at most the incumbent's carries, within :data:`QUICK_SHARE`; then the exact A*
   for one with fewer carries than the best so far, within :data:`SEARCH_SHARE` of what is left.
   The exact A* orders states by carries + LB and, where LB is weak, visits every state below the
   optimum first: on the benchmark's 5-6 module tasks it found no plan in 240 s where the weighted
   search found one in 15 s. Branch and bound: the A* queues no state whose carries + LB reach the
   bound, so when it exhausts, no plan of the move model has fewer carries and the weighted search's
   plan is optimal (``optimal``); without any plan, an exhausted search proves that the move model
   has none (``info["exhausted"]``, a different answer from a time-out).
3. **Above** :data:`EXACT_MODULES` **modules** the greedy repair of a lattice plan (:mod:`.arm_aware`,
   ``arm_greedy``) goes first, with all but :data:`LARGE_SEARCH_SHARE` of the budget (at 16 modules
   the search expanded 9-17 states in 18 s and answered no bundled or benchmark task), then the
   weighted search gets what it leaves. With an incumbent the greedy repair stops as soon as its
   carries so far plus the modules still unsatisfied exceed the incumbent's carries (its plan could
   not be shorter; ``info["search_stopped_at_bound"]``), and the incumbent is the answer.
4. When no search found a plan, the greedy repair gets the rest of the budget (small tasks), with
   the same bound.

The answer is the plan with the fewest carries, the search's on a tie with the incumbent (it counts
its walks and may prove optimality). Since a policy's plan may lie outside the move model, an
exhausted search with a policy incumbent is no proof of anything: the answer is then the incumbent
(``info["search_exhausted"]``). ``info["incumbent"]`` has the incumbent's carries (None when no
policy found a plan), ``info["incumbent_policy"]`` the policy that found it, ``info["method"]`` who
answered (``policy``, ``astar``, ``greedy``) and ``info["quick_*"]`` the weighted search's counts.
"""

from __future__ import annotations

from typing import Any

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners import policy, policy_arm
from maniskill_recon.planners.arm_aware import arm_greedy
from maniskill_recon.planners.arm_search import EXACT_MODULES, LARGE_WEIGHT, ArmSearch, _Node, _path
from maniskill_recon.planners.base import Deadline, PlanResult, register

DEFAULT_TIME_LIMIT_S = 120.0
#: Share of what the weighted search leaves that the exact A* gets up to :data:`EXACT_MODULES`
#: modules, before the greedy repair (when neither found a plan).
SEARCH_SHARE = 0.5
#: Share of the budget the search gets above :data:`EXACT_MODULES` modules, after the greedy repair.
LARGE_SEARCH_SHARE = 0.05
#: Share of the budget of the quick weighted search that goes before the exact A* up to
#: :data:`EXACT_MODULES` modules (small6-s0-0 of the benchmark: 11 carries in 15 s with weight 3,
#: none from the exact A* in 240 s).
QUICK_SHARE = 0.25
#: share of the budget each released policy gets first, for an incumbent plan (a roll-out ends at 4N
#: carries anyway; unseen16-d8-s0-2 took il_a3c_goal 19-23 s for the only plan anyone found)
POLICY_SHARE = 0.25
#: the released policies that give the incumbent, in this order: the one trained on random targets
#: (unseen targets: 11 carries where ``il_a3c`` needs 48-62), then the one trained on default16's
#: target (which solves the bundled tasks that the other loops on)
INCUMBENT_POLICIES = ("il_a3c_goal", "il_a3c")


@register("arm_aware")
def arm_aware(
    task: Task,
    time_limit: float | None = None,
    seed: int = 0,
    weight: float | None = None,
    max_states: int | None = None,
) -> PlanResult:
    """The released policies' incumbent (:data:`POLICY_SHARE` of the budget each), then the search
    (default budget 120 s). Up to :data:`EXACT_MODULES` modules: the quick weighted search
    (:data:`QUICK_SHARE`), then the exact A* (:data:`SEARCH_SHARE` of what is left) for a plan with
    fewer carries than the best so far, which proves that plan optimal in the move model when it
    exhausts; the greedy repair (``arm_greedy``) gets the rest when neither found a plan. Above
    :data:`EXACT_MODULES` modules the greedy repair goes first, with all but
    :data:`LARGE_SEARCH_SHARE` of the budget, and the weighted search gets what it leaves when it
    finds no plan (at 16 modules the search answered no task within its share). ``info["method"]``
    says which answered."""
    deadline = Deadline(DEFAULT_TIME_LIMIT_S if time_limit is None else time_limit)
    budget = deadline.remaining() or 0.0
    lb = task.lower_bound()
    found = _incumbent(task, POLICY_SHARE * budget)
    incumbent, by = (None, None) if found is None else found
    if incumbent is not None and len(incumbent.moves) == lb:  # optimal: nothing to search for
        info = {"method": "policy", "carries": lb, "walking_steps": None, "incumbent": lb}
        info["incumbent_policy"] = by
        return PlanResult("arm_aware", incumbent, lb, True, deadline.elapsed(), 0, info)
    # the search looks for plans of at most the incumbent's carries: on a tie its own plan wins
    # (it counts its walks and may prove optimality)
    bound = None if incumbent is None else len(incumbent.moves) + 1
    res = _search(task, deadline, deadline.remaining() or 0.0, seed, weight, max_states, bound)
    res.info["incumbent"] = None if incumbent is None else len(incumbent.moves)
    res.info["incumbent_policy"] = by
    if incumbent is None or (res.plan is not None and len(res.plan.moves) <= len(incumbent.moves)):
        return res
    info = {**res.info, "method": "policy", "carries": len(incumbent.moves), "walking_steps": None}
    if res.info.get("stopped") == "bound":
        info["search_stopped_at_bound"] = True
    for key in ("reason", "exhausted", "partial_plan", "partial_moves", "unsatisfied", "stopped"):
        info.pop(key, None)
    if res.info.get("exhausted"):
        # no plan of the move model has fewer carries; the policy's plan lies outside the model,
        # so this is no proof of optimality (nor, without the bound, of anything)
        info["search_exhausted"] = True
    n = len(incumbent.moves)
    return PlanResult("arm_aware", incumbent, lb, n == lb, deadline.elapsed(), res.expanded, info)


def _incumbent(task: Task, time_limit: float) -> tuple[Plan, str] | None:
    """The shortest plan over executable moves of the :data:`INCUMBENT_POLICIES` (``time_limit`` each)
    and the policy that found it; None when none did (a policy whose checkpoint is not there is
    skipped: the search does not need it). An optimal one (LB carries) ends the list early, and a
    later policy's roll-out stops at one carry fewer than the best plan so far (only a shorter plan
    would replace it: the same answer, without the roll-outs that cannot win)."""
    best: tuple[Plan, str] | None = None
    for name in INCUMBENT_POLICIES:
        try:
            model = policy.load_policy(name)
        except ReconError:
            continue
        cap = None if best is None else len(best[0].moves) - 1
        plan = policy_arm.policy_arm_greedy(task, model, f"{name}_arm", time_limit, max_carries=cap).plan
        if plan is not None and (best is None or len(plan.moves) < len(best[0].moves)):
            best = (plan, name)
            if len(plan.moves) == task.lower_bound():
                break
    return best


def _counts(search: ArmSearch, info: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A search's counts for ``info`` (with ``prefix``)."""
    out = {k: info[k] for k in ("expanded", "states", "stopped", "exhausted") if k in info}
    out.update(weight=search.weight, feasibility_checks=search.checks, refused=search.refused)
    return {f"{prefix}{k}": v for k, v in out.items()}


def _small_search(
    task: Task, budget: float, weight: float | None, max_states: int | None, bound: int | None
) -> tuple[ArmSearch, _Node | None, dict[str, Any], bool]:
    """Up to :data:`EXACT_MODULES` modules: ``(search, goal, info, optimal)``.

    The weighted search (:data:`LARGE_WEIGHT`) first, for a plan within :data:`QUICK_SHARE` of the
    budget (the exact A* orders states by carries + LB and, where LB is weak, searches every
    state below the optimum first: small5/6 tasks of the benchmark got no plan from it in 240 s);
    then the exact A* for one with fewer carries than the best known (``bound``, or the quick one's),
    within :data:`SEARCH_SHARE` of the budget. When the exact A* exhausts below the quick plan's
    carries, that plan is optimal in the move model. An explicit ``weight`` runs that search alone."""
    if weight is not None:
        search = ArmSearch(task, weight, max_states)
        goal, info = search.run(Deadline(SEARCH_SHARE * budget), bound)
        return search, goal, {**info, **_counts(search, info)}, goal is not None and weight == 1.0
    deadline = Deadline(budget)
    quick = ArmSearch(task, LARGE_WEIGHT, max_states)
    qgoal, qinfo = quick.run(Deadline(QUICK_SHARE * budget), bound)
    counts = _counts(quick, qinfo, "quick_")
    if qgoal is None and qinfo.get("exhausted"):
        # every state of the move model below the bound was reached: the exact A* would find none
        return quick, None, {**qinfo, **_counts(quick, qinfo), **counts}, False
    if qgoal is not None:
        bound = qgoal.carries
    exact = ArmSearch(task, 1.0, max_states)
    goal, info = exact.run(Deadline(SEARCH_SHARE * (deadline.remaining() or 0.0)), bound)
    counts.update(_counts(exact, info))
    if goal is not None or qgoal is None:
        return exact, goal, {**info, **counts}, goal is not None
    proven = bool(info.get("exhausted"))  # no plan of the move model has fewer carries
    # a plan was found: "exhausted" (no plan exists) and "stopped" describe the exact A* alone
    merged = {**info, **counts, "exact_exhausted": proven}
    for key in ("exhausted", "stopped"):
        merged.pop(key, None)
    merged["expanded"] = qinfo["expanded"] + info["expanded"]
    return quick, qgoal, merged, proven


def _search(
    task: Task,
    deadline: Deadline,
    budget: float,
    seed: int,
    weight: float | None,
    max_states: int | None,
    bound: int | None = None,
) -> PlanResult:
    """The searches and the greedy repair, as :func:`arm_aware` describes, within ``deadline``;
    ``bound``: the carries of a plan already known (only shorter ones are searched for)."""
    lb = task.lower_bound()
    greedy = None
    if len(task.initial) > EXACT_MODULES:
        search = ArmSearch(task, weight, max_states)
        greedy = arm_greedy(task, time_limit=(1.0 - LARGE_SEARCH_SHARE) * budget, seed=seed, bound=bound)
        if greedy.plan is not None or greedy.info.get("stopped") == "bound":
            # stopped at the bound: the caller's plan is at least as short as the greedy's would be
            return _greedy_result(task, greedy, {}, lb, deadline)
        goal, info = search.run(deadline, bound)
        info.update(_counts(search, info))
        optimal = goal is not None and (search.weight == 1.0 or goal.carries == lb)
    else:
        search, goal, info, optimal = _small_search(task, budget, weight, max_states, bound)
    info["method"] = "astar"
    if goal is None:
        if info.get("exhausted"):
            if bound is None:
                info["reason"] = (
                    f"no executable plan exists in the search's move model (search exhausted, "
                    f"{info['states']} states)"
                )
            else:
                info["reason"] = (
                    f"no executable plan with fewer than {bound} carries exists in the search's move "
                    f"model (search exhausted, {info['states']} states)"
                )
            return PlanResult("arm_aware", None, lb, False, deadline.elapsed(), info["expanded"], info)
        if greedy is None:
            greedy = arm_greedy(task, time_limit=deadline.remaining(), seed=seed, bound=bound)
        return _greedy_result(task, greedy, info, lb, deadline)
    nodes = _path(goal)
    plan = search.problem.to_plan([n.step for n in nodes])
    walks = [n.details["walk_steps"] for n in nodes]
    info.update(carries=len(nodes), walking_steps=sum(walks), walk_per_move=walks, unsatisfied=0)
    optimal = optimal or len(nodes) == lb
    lower = len(nodes) if optimal else lb
    return PlanResult(
        "arm_aware", Plan(task.name, plan.moves), lower, optimal, deadline.elapsed(), info["expanded"], info
    )


def _greedy_result(
    task: Task, greedy: PlanResult, searched: dict[str, Any], lb: int, deadline: Deadline
) -> PlanResult:
    """``arm_aware``'s answer from the greedy repair's, with the A*'s counts (``searched``)."""
    astar = {f"astar_{k}": v for k, v in searched.items() if k in ("stopped", "states", "expanded")}
    astar.update({k: v for k, v in searched.items() if k.startswith("quick_")})
    info = {**greedy.info, **astar, "method": "greedy"}
    if greedy.plan is None:
        how = "A* and greedy" if searched else "greedy"
        info["reason"] = f"no plan found: {info.get('stopped', 'time limit')} ({how})"
        return PlanResult("arm_aware", None, lb, False, deadline.elapsed(), greedy.expanded, info)
    n = len(greedy.plan.moves)
    return PlanResult("arm_aware", greedy.plan, lb, n == lb, deadline.elapsed(), greedy.expanded, info)

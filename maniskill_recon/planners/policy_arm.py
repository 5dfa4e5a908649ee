"""Learned policies restricted to the moves the walking arm can carry out.

``il_a3c_arm``, ``il_a3c_goal_arm`` and ``il_arm``: the released policy acts greedily over the moves
the walking arm can do from where it stands, instead of every legal lattice move. It is the policy
renormalised over the executable moves: at each state the actions are tried in the order of the
policy's logits and the first one that the arm can do (the executability oracle,
:func:`~maniskill_recon.motion.feasibility.executable`) and that leads to a state not seen before
is taken, at a few oracle calls a step instead of the hundreds a full mask costs.

Every orientation the policy ranks is a candidate. The env's arm-aware mask
(:mod:`maniskill_recon.envs.arm_mask`) considers two per destination (the module's own and its
target's) only because checking all 24 up front would cost 24 times as much; restricted to those,
the policy wanders (line6: no plan within 4N carries, against 8 carries with its own orientations).
With ``orientations="mask"`` the choice is the argmax over the env's masked logits (the same rule,
:meth:`ArmTracker.orientations`).

Two differences from the lattice greedy planners (:mod:`.policy`), both needed because the mask
removes most of the policy's first choices: a state is (configuration, arm base), and a move into
a state seen before is skipped rather than ending the roll-out. The roll-out ends when the target is
reached, when no executable unseen move is left (``stopped="stuck"``), or at 4N carries.
"""

from __future__ import annotations

import torch

from maniskill_recon.envs.action_layout import decode
from maniskill_recon.envs.arm_mask import ArmTracker
from maniskill_recon.model.moves import Move
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.policy import _obs, load_policy


def policy_arm_greedy(
    task: Task,
    model: torch.nn.Module,
    name: str,
    time_limit: float | None = None,
    orientations: str = "policy",
    max_carries: int | None = None,
) -> PlanResult:
    """``model``'s greedy roll-out over executable moves (see the module doc); on failure
    ``info["partial_plan"]`` holds the moves made, and ``info["oracle_checks"]`` counts the calls.
    ``orientations``: ``"policy"`` (any orientation the policy ranks) or ``"mask"`` (only those of
    the env's arm-aware mask, :meth:`ArmTracker.orientations`). ``max_carries``: the roll-out
    stops (``stopped="limit"``) when it has made this many carries without reaching the target
    (at most 4N anyway): a caller holding a plan of ``k`` carries needs none longer than ``k - 1``."""
    if orientations not in ("policy", "mask"):
        raise ValueError(f"orientations must be 'policy' or 'mask', not {orientations!r}")
    deadline = Deadline(time_limit)
    arm = ArmTracker(task)
    config, moves = task.initial, []
    seen = {(config, arm.base)}
    lb = task.lower_bound()
    checks = 0
    limit = 4 * len(task.initial) if max_carries is None else min(max_carries, 4 * len(task.initial))

    def result(plan: Plan | None, **info: object) -> PlanResult:
        optimal = plan is not None and len(plan.moves) == lb
        info.update(oracle_checks=checks, partial_plan=None if plan else Plan(task.name, moves))
        return PlanResult(name, plan, lb, optimal, deadline.elapsed(), len(moves), info)

    with torch.no_grad():
        while not task.target.is_reached(config):
            if len(moves) >= limit or deadline.expired():
                return result(None, stopped="limit")
            logits = model.policy_logits(_obs(task, config))[0]
            order = torch.argsort(logits, descending=True)
            legal = int(torch.isfinite(logits).sum())
            chosen = None
            for action in order[:legal].tolist():
                i, j, k, o = decode(len(config), action)
                if orientations == "mask" and o not in arm.orientations(config, i, j, k):
                    continue  # outside the arm-aware mask's move model
                move = Move.make(config.ids[i], config.ids[j], k, o)
                child = config.apply(move)
                checks += 1
                ok, node = arm.executable(config, move)
                if ok and (child, node) not in seen:
                    chosen = (move, child, node)
                    break
                if deadline.expired():
                    return result(None, stopped="limit")
            if chosen is None:
                return result(None, stopped="stuck")
            move, config, arm.base = chosen
            moves.append(move)
            seen.add((config, arm.base))
    return result(Plan(task.name, moves))


def _arm_planner(policy: str, doc: str) -> None:
    name = f"{policy}_arm"

    def planner(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
        return policy_arm_greedy(task, load_policy(policy), name, time_limit)

    planner.__doc__ = f"``{name}``: {doc}, greedy over the moves the arm can carry out."
    register(name)(planner)


for _policy, _doc in [
    ("il", "the behaviour-cloned (IL) policy"),
    ("il_a3c", "the IL + A3C policy"),
    ("il_a3c_goal", "the IL + GAIL + A3C policy trained on random targets"),
]:
    _arm_planner(_policy, _doc)

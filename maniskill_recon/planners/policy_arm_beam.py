"""``il_a3c_goal_arm_beam``: beam search over a learned policy's moves that the walking arm can carry out.

The greedy roll-out over executable moves (:mod:`.policy_arm`) takes the policy's first executable
move at every state; where that move is a detour, the whole plan pays for it. The beam keeps
:data:`WIDTH` states per depth instead. Each beam state (configuration, arm base) gets up to
:data:`CHILDREN` children: the first executable moves in the order of the policy's logits, among its
:data:`CANDIDATES` best (the oracle is asked lazily in that order, so a state costs a handful of checks).
Children are ranked by (lattice lower bound after the move, summed negative log-probability), as in the
lattice beam (:func:`~maniskill_recon.planners.policy.policy_beam`), and a (configuration, base) met
before is dropped; when the whole depth has no child, its states try every legal move. All beam states
sit at one depth, so the first child that reaches the target ends the search with the fewest carries the
beam has found. With ``width=1, children=1`` it is the greedy
roll-out of :func:`~maniskill_recon.planners.policy_arm.policy_arm_greedy` (test).

The arm's base is tracked as in the roll-out (:class:`~maniskill_recon.envs.arm_mask.ArmTracker`):
the first carry may start anywhere, and each carry leaves the arm on the face it was done from.
"""

from __future__ import annotations

import torch

from maniskill_recon.envs.arm_mask import ArmTracker
from maniskill_recon.model.moves import Move
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Plan, Task
from maniskill_recon.planners.base import Deadline, PlanResult, register
from maniskill_recon.planners.policy import _move, _obs, load_policy

#: beam states kept per depth
WIDTH = 4
#: executable children of one beam state
CHILDREN = 3
#: the policy's best actions tried per beam state to find them
CANDIDATES = 16

_State = tuple[float, Configuration, int | None, list[Move]]  # (-log-prob, configuration, base, moves)


def policy_arm_beam(
    task: Task,
    model: torch.nn.Module,
    name: str,
    time_limit: float | None = None,
    width: int = WIDTH,
    children: int = CHILDREN,
    candidates: int = CANDIDATES,
) -> PlanResult:
    """Beam search of ``width`` states over ``model``'s executable moves (see the module doc); the
    plan has the fewest carries the beam found. ``info``: ``oracle_checks``, and ``stopped``
    (``"stuck"``: no executable unseen child; ``"limit"``: 4N carries or the time limit) on failure."""
    if min(width, children, candidates) < 1:
        raise ValueError("width, children and candidates must be at least 1")
    deadline = Deadline(time_limit)
    lb = task.lower_bound()
    arm = ArmTracker(task)
    beam: list[_State] = [(0.0, task.initial, None, [])]
    seen = {(task.initial, None)}
    checks = expanded = 0

    def result(plan: Plan | None, **info: object) -> PlanResult:
        optimal = plan is not None and len(plan.moves) == lb
        info = {"oracle_checks": checks, **info}
        return PlanResult(name, plan, lb, optimal, deadline.elapsed(), expanded, info)

    with torch.no_grad():
        for _ in range(4 * len(task.initial)):
            kids: list[tuple[int, float, Configuration, int | None, list[Move]]] = []
            # each state's policy once per depth, also for the second pass
            logps: list[torch.Tensor] = []
            # every legal action when the policy's best ones gave the whole depth no child
            for tried in (candidates, None):
                for k, (score, config, base, moves) in enumerate(beam):
                    if k == len(logps):
                        expanded += 1
                        logps.append(model.policy_logits(_obs(task, config))[0].log_softmax(-1))
                    logp = logps[k]
                    legal = int(torch.isfinite(logp).sum())
                    order = torch.argsort(logp, descending=True)[: min(legal, tried or legal)]
                    found = 0
                    for action in order.tolist():
                        if deadline.expired():
                            return result(None, stopped="limit")
                        move = _move(config, action)
                        arm.base = base
                        ok, node = arm.executable(config, move)
                        checks += 1
                        child = config.apply(move)
                        if not ok or (child, node) in seen:
                            continue
                        seen.add((child, node))
                        plan = moves + [move]
                        if task.target.is_reached(child):
                            return result(Plan(task.name, plan))
                        rank = (task.target.lower_bound(child), score - float(logp[action]))
                        kids.append((*rank, child, node, plan))
                        found += 1
                        if found == children:
                            break
                if kids or tried is None:
                    break
            if not kids:
                return result(None, stopped="stuck")
            kids.sort(key=lambda c: (c[0], c[1]))
            beam = [(s, c, n, p) for _, s, c, n, p in kids[:width]]
    return result(None, stopped="limit")


@register("il_a3c_goal_arm_beam")
def il_a3c_goal_arm_beam(task: Task, time_limit: float | None = None, seed: int = 0) -> PlanResult:
    """``il_a3c_goal_arm_beam``: beam search over the random-target policy's executable moves."""
    return policy_arm_beam(task, load_policy("il_a3c_goal"), "il_a3c_goal_arm_beam", time_limit)

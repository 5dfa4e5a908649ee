"""Staged dense rewards of the ManiSkill tasks, informative over the distances they involve.

A stage's progress is ``1 - tanh(d / d0 + a / a0)`` for a distance ``d`` and an angle ``a`` to
the stage's target, each scaled by its value at the stage's start (``d0``, ``a0``, floored by
:data:`MIN_DISTANCE_M` / :data:`MIN_ANGLE_RAD`): it starts near ``1 - tanh(1) = 0.24`` whatever
the stage's length (a carry of 0.5 m and one of 0.7 m look alike) and its slope never vanishes on
the way (``tanh`` saturates only well beyond the start, where a motion goes the wrong way).
"""

from __future__ import annotations

import torch

#: Floors of the stage-start scales: a stage that starts almost done (a module that only turns)
#: does not turn millimetres into whole stages.
MIN_DISTANCE_M = 0.05
MIN_ANGLE_RAD = 0.5


def progress(dist: torch.Tensor, angle: torch.Tensor, d0: torch.Tensor, a0: torch.Tensor) -> torch.Tensor:
    """Stage progress in ``(0, 1]`` (1 exactly at the target), each input ``(B,)``."""
    u = dist / d0.clamp_min(MIN_DISTANCE_M) + angle / a0.clamp_min(MIN_ANGLE_RAD)
    return 1.0 - torch.tanh(u)


def handling_reward(info: dict[str, torch.Tensor], scales: dict[str, torch.Tensor]) -> torch.Tensor:
    """``SpacecraftHandling-v1``: reach (foot_b to the grasp face) in ``[0, 1]``; grasped, 2 plus
    the carry (the module to its target) in ``[2, 4]``; docked (success) 5."""
    success = info["success"]
    if success.numel() == 1 and success.device.type == "cpu":
        # one env: only the stage it is in is computed (the same values the selections give)
        if bool(success[0]):
            return torch.full_like(info["module_to_goal_dist"], HANDLING_MAX_REWARD)
        if bool(info["is_grasped"][0]) or bool(info["is_docked"][0]):
            d, a = info["module_to_goal_dist"], info["module_to_goal_angle"]
            return 2.0 + 2.0 * progress(d, a, scales["carry_d0"], scales["carry_a0"])
        return progress(
            info["foot_to_grasp_dist"], info["foot_to_grasp_angle"], scales["reach_d0"], scales["reach_a0"]
        )
    reach = progress(
        info["foot_to_grasp_dist"], info["foot_to_grasp_angle"], scales["reach_d0"], scales["reach_a0"]
    )
    carry = progress(
        info["module_to_goal_dist"], info["module_to_goal_angle"], scales["carry_d0"], scales["carry_a0"]
    )
    holding = info["is_grasped"] | info["is_docked"]
    reward = torch.where(holding, 2.0 + 2.0 * carry, reach)
    return torch.where(info["success"], torch.full_like(reward, HANDLING_MAX_REWARD), reward)


def walk_reward(info: dict[str, torch.Tensor], scales: dict[str, torch.Tensor]) -> torch.Tensor:
    """``SpacecraftWalkStep-v1``: foot_b to the foothold in ``[0, 1]``; success 2."""
    success = info["success"]
    if success.numel() == 1 and success.device.type == "cpu" and bool(success[0]):
        return torch.full_like(info["foot_to_target_dist"], WALK_MAX_REWARD)
    reach = progress(
        info["foot_to_target_dist"], info["foot_to_target_angle"], scales["reach_d0"], scales["reach_a0"]
    )
    return torch.where(info["success"], torch.full_like(reach, WALK_MAX_REWARD), reach)


HANDLING_MAX_REWARD = 5.0
WALK_MAX_REWARD = 2.0

"""Between the walk and the carry of :func:`~maniskill_recon.sim.execute.execute_plan`: the free
foot's swing from where the walk left it to the carry's start pose, choosing among the carries from
the walk's base, stepping the free foot to another face when none is reachable, RRT-Connect last."""

from __future__ import annotations

from itertools import islice
from typing import Any

import numpy as np

from maniskill_recon.kinematics import fk, ik
from maniskill_recon.model import Configuration, Move
from maniskill_recon.motion.arm_geometry import chain_collides
from maniskill_recon.motion.handling import HandlingSetup, L
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.swing_plan import Swing, WalkError, plan_swing
from maniskill_recon.motion.walking import ArmState, Run, account
from maniskill_recon.sim.execute_report import ANGLE_TOL_DEG, POS_TOL_M, angle_deg

#: Carries from the walk's base tried (in the planner's order) for a free swing to their start.
MAX_CARRY_OPTIONS = 8
#: Carries whose start the walk's last landing must let a direct swing reach (when one can).
FINISH_OPTIONS = 3
#: Landings of the free foot tried by :func:`reposition` (nearest the carry starts first).
MAX_REPOSITIONS = 6


def to_carry_start(
    config: Configuration,
    move: Move,
    setup: HandlingSetup,
    state: ArmState,
    run: Run | None,
    walk_stats: dict[str, Any],
    row: dict[str, Any],
    smap: SurfaceMap,
    base_node: int,
) -> tuple[HandlingSetup, ArmState | None]:
    """After the walk onto the carry's base: the carry, seen from where foot_a really stands (a
    hair off the face), and the free foot's swing to its start pose P1 (simulated with ``run``).
    When no free swing reaches P1, the next carries from the same base in the planner's order are
    tried (:data:`MAX_CARRY_OPTIONS`); when none is reachable from where the free foot stands
    (a folded arm between two faces), the free foot first steps to another face next to the base
    (:func:`reposition`); RRT-Connect is the last resort. Returns the carry and the state it
    starts from (None: at rest at its planned start, when the walks are not simulated); raises
    :class:`WalkError`."""
    off = float(np.linalg.norm(state.root[:3, 3] - setup.base_pose[:3, 3]))
    turn = angle_deg(state.root[:3, :3], setup.base_pose[:3, :3])
    assert off <= POS_TOL_M + 1e-6 and turn <= ANGLE_TOL_DEG + 1e-6, "the walk ends on the base"
    row["base_offset_mm"], row["base_offset_deg"] = off * 1e3, turn
    cubes = np.asarray(config.cells, dtype=float) * L
    options = [
        o.rebased(state.root) for o in islice(ORACLE.setups(config, move, setup.base), MAX_CARRY_OPTIONS)
    ]
    # the cheap swings for every carry first: RRT-Connect takes seconds to a minute a try
    found = swing_to_start(options, state, cubes, rrt=False)
    if found is None:
        moved = reposition(smap, base_node, state, options, cubes, run, walk_stats)
        if moved is not None:
            state, found = moved
            row["repositioned"] = True
    if found is None:
        found = swing_to_start(options, state, cubes, rrt=True)
    if found is None:
        raise WalkError(f"no collision-free swing to the start pose of {len(options)} carries")
    k, moved_setup, sw = found
    row.update(
        base=list(moved_setup.base), grasp_face=moved_setup.grasp_face, roll=moved_setup.roll, carry_option=k
    )
    physics = run(state, sw, state.root @ fk(moved_setup.init_qpos), False) if run else None
    account(walk_stats, state.root, cubes, sw, physics)
    if physics is None:
        return moved_setup, None
    return moved_setup, ArmState(state.root, physics["q_end"], physics["qd_end"], state.measured)


def reaches_a_carry(carries: list[HandlingSetup], cubes: np.ndarray, after: ArmState) -> bool:
    """Whether a direct swing from ``after`` reaches the start of one of ``carries``."""
    moved = [c.rebased(after.root) for c in carries]
    return swing_to_start(moved, after, cubes, rrt=False) is not None


def swing_to_start(
    options: list[HandlingSetup], state: ArmState, cubes: np.ndarray, rrt: bool, limit: int | None = None
) -> tuple[int, HandlingSetup, Swing] | None:
    """The first carry of ``options`` (up to ``limit``) whose start a free swing from ``state``
    reaches: ``(index, carry, swing)``."""
    for k, option in enumerate(options[:limit]):
        hits, _, sw = plan_swing(state.root, state.q, [(0, option.init_qpos)], cubes, land=False, rrt=rrt)
        if hits == 0:
            return k, option, sw
    return None


def reposition(
    smap: SurfaceMap,
    base_node: int,
    state: ArmState,
    options: list[HandlingSetup],
    cubes: np.ndarray,
    run: Run | None,
    walk_stats: dict[str, Any],
) -> tuple[ArmState, tuple[int, HandlingSetup, Swing]] | None:
    """A step of the free foot (foot_a stays on the base) onto another face next to the base
    from which a free swing reaches a carry's start: the new state and that swing's
    ``(index, carry, swing)``, or None. Landings are tried nearest (in joint space) to a carry
    start first, at most :data:`MAX_REPOSITIONS`; the step is simulated with ``run``."""
    here = (state.root @ fk(state.q))[:3, 3]
    starts = np.array([o.init_qpos for o in options])
    landings = []
    for node in sorted(smap.graph[base_node]):
        for r in range(4):
            pose = smap.foothold(node, r)
            if float(np.linalg.norm(pose[:3, 3] - here)) < L / 2:  # the face it stands on
                continue
            for q in ik(np.linalg.inv(state.root) @ pose, tol=state.reach_tol):
                if not chain_collides(state.root, q, cubes):
                    landings.append((float(np.abs(starts - q).sum(axis=1).min()), node, r, q, pose))
    landings.sort(key=lambda c: c[:3])
    for _, _, r, q, pose in landings[:MAX_REPOSITIONS]:
        after = ArmState(state.root, q, measured=state.measured)
        found = swing_to_start(options, after, cubes, rrt=False, limit=3)
        if found is None:
            continue
        hits, q_end, sw = plan_swing(state.root, state.q, [(r, q)], cubes, land=True)
        if hits:
            continue
        physics = run(state, sw, pose, True) if run else None
        account(walk_stats, state.root, cubes, sw, physics)
        walk_stats["steps"] += 1
        if physics is None:
            return ArmState(state.root, q_end, measured=state.measured), found
        landed = ArmState(state.root, physics["q_end"], physics["qd_end"], state.measured)
        # the swing to the start from where the foot really landed
        again = swing_to_start(options, landed, cubes, rrt=False)
        if again is not None:
            return landed, again
    return None

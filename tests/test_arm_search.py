"""The A* over (configuration, arm base): optimal plans, proofs of impossibility, the arm-aware mask."""

from __future__ import annotations

import numpy as np
import torch

from maniskill_recon.assets import bundled_task
from maniskill_recon.envs import BatchedSpacecraftReconfigEnv, SpacecraftReconfigEnv
from maniskill_recon.model import Configuration
from maniskill_recon.model.checker import check_plan
from maniskill_recon.model.task import Target, TargetEntry, Task
from maniskill_recon.motion.feasibility import count_executable, executable
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.planners.arm_plan import arm_aware
from maniskill_recon.planners.arm_search import ArmSearch, relay_orientations


def _task(mods, entries, name: str) -> Task:
    return Task(name, Configuration.from_modules(mods), Target(tuple(TargetEntry(*e) for e in entries)))


#: Three modules: a and b swap the cells beside the core (LB 2; no direct swap: a relay is needed).
SWAP3 = _task(
    [(0, "core", (0, 0, 0), 0), (1, "a", (1, 0, 0), 0), (2, "b", (0, 1, 0), 0)],
    [("core", (0, 0, 0), None), ("a", (0, 1, 0), None), ("b", (1, 0, 0), None)],
    "swap3",
)
#: Two modules: the module beside the core turned in place (impossible without swing detours).
TURN2 = _task(
    [(0, "core", (0, 0, 0), 0), (1, "a", (1, 0, 0), 0)],
    [("core", (0, 0, 0), None), ("a", (1, 0, 0), 1)],
    "turn2",
)


def _replay(task: Task, moves) -> int:
    config, base, walk = task.initial, None, 0
    for m in moves:
        smap = SurfaceMap.build(config) if base is not None else None
        if smap is not None and base not in smap.graph:
            base, smap = None, None
        ok, reason, det = executable(config, m, base, smap)
        assert ok, reason
        base, walk, config = det["base_node"], walk + det["walk_steps"], config.apply(m)
    assert task.target.is_reached(config)
    return walk


def test_small_task_plan_is_optimal_against_brute_force():
    res = arm_aware(SWAP3, time_limit=120)
    assert res.plan is not None and res.optimal and check_plan(SWAP3, res.plan).ok
    assert _replay(SWAP3, res.plan.moves) == res.info["walking_steps"]
    n = len(res.plan.moves)
    assert n > SWAP3.lower_bound() == 2  # the relay costs a carry
    # brute force: no sequence of fewer executable moves (any orientation kept or the target's)
    search = ArmSearch(SWAP3)
    p = search.problem
    frontier = [(p.initial, None)]
    for _depth in range(n - 1):
        nxt = []
        for s, base in frontier:
            config = p.configuration(s)
            smap = SurfaceMap.build(config) if base is not None else None
            for d in (-1, 0, 1):
                for step in search._steps(s, d):
                    ok, _, det = executable(config, p.to_move(s, step), base, smap)
                    if ok:
                        child = p.apply(s, step)
                        assert not p.is_goal(child), "a shorter executable plan exists"
                        nxt.append((child, det["base_node"]))
        frontier = nxt
    assert frontier  # the brute force did explore


def test_impossible_small_task_is_proven_impossible(monkeypatch):
    """With straight swings only, walker5 standing on the core cannot turn the module beside it
    within the search's move model: the search exhausts it and says so. With the via-posture
    detours it can (3 carries)."""
    import maniskill_recon.motion.feasibility as feasibility
    from maniskill_recon.motion.oracle import CarryOracle
    from maniskill_recon.planners import arm_plan

    monkeypatch.setattr(feasibility, "ORACLE", CarryOracle(detour=False))
    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: None)
    res = arm_aware(TURN2, time_limit=60)
    assert res.plan is None and res.info["exhausted"]
    assert res.info["reason"].startswith(
        "no executable plan exists in the search's move model (search exhausted,"
    )
    assert res.info["refused"] > 0
    monkeypatch.undo()
    res = arm_aware(TURN2, time_limit=60)
    assert res.plan is not None and res.optimal and check_plan(TURN2, res.plan).ok
    assert _replay(TURN2, res.plan.moves) == res.info["walking_steps"]


def test_an_exhausted_search_with_a_policy_plan_is_no_proof(monkeypatch):
    """The released policy turns the module in steps through orientations the search's move model
    leaves out: an exhausted search then answers with the policy's plan, not "impossible"."""
    import maniskill_recon.motion.feasibility as feasibility
    from maniskill_recon.motion.oracle import CarryOracle

    monkeypatch.setattr(feasibility, "ORACLE", CarryOracle(detour=False))
    res = arm_aware(TURN2, time_limit=60)
    assert res.plan is not None and res.info["method"] == "policy" and res.info["search_exhausted"]
    assert "reason" not in res.info and "exhausted" not in res.info
    assert check_plan(TURN2, res.plan).ok
    assert count_executable(TURN2, res.plan)["executable"] == len(res.plan.moves) == res.info["incumbent"]


def test_time_out_is_not_a_proof():
    res = arm_aware(bundled_task("line6"), time_limit=0.5)
    assert res.plan is None and "exhausted" not in res.info
    assert res.info["stopped"] == "time limit" and "time limit" in res.info["reason"]


def test_relay_orientations_turn_half_way():
    assert relay_orientations(0, set()) == [0]
    # a half turn (180 deg) target: the quarter turns on the way are offered, the target too
    half = next(o for o in range(24) if abs(np.trace(_rot(o)) + 1) < 1e-9 and _rot(o)[2, 2] == 1)
    opts = relay_orientations(0, {half})
    assert opts[0] == 0 and half in opts and len(opts) == 4


def _rot(o: int) -> np.ndarray:
    from maniskill_recon.model.orientation import ROTATION_MATRICES

    return ROTATION_MATRICES[o]


def test_arm_aware_mask_single_and_batched():
    task = bundled_task("example-L4")
    env = SpacecraftReconfigEnv(tasks=task, arm_aware=True)
    obs, _ = env.reset(seed=0)
    legal = np.repeat(env._mask.reshape(-1), 24)
    mask = obs["action_mask"].astype(bool)
    assert tuple(obs["arm_base"]) == (-1, -1)
    assert 0 < mask.sum() < legal.sum() and not (mask & ~legal).any()
    # a legal action the arm cannot do is refused like an illegal one (penalty, state kept)
    refused = int(np.flatnonzero(legal & ~mask)[0])
    before = env.config
    _, r, _, _, info = env.step(refused)
    assert info["illegal"] and env.config == before and r < -1.0 + 1e-9
    action = int(np.flatnonzero(mask)[0])
    obs, _, _, _, info = env.step(action)
    assert not info["illegal"] and obs["arm_base"][0] >= 0
    batched = BatchedSpacecraftReconfigEnv(num_envs=2, tasks=task, arm_aware=True, seed=0)
    bobs, _ = batched.reset(seed=0)
    assert torch.equal(bobs["action_mask"][0], torch.as_tensor(mask))
    bobs, _, _, _, binfo = batched.step(torch.tensor([action, refused]))
    assert binfo["illegal"].tolist() == [False, True]
    assert bobs["arm_base"][0].tolist() == obs["arm_base"].tolist() and bobs["arm_base"][1].tolist() == [
        -1,
        -1,
    ]


def test_search_keys_tell_orientations_of_misplaced_modules_apart():
    """The lattice key ignores a misplaced module's orientation; the arm search must not (what a
    carry has to turn depends on it)."""
    from maniskill_recon.planners.arm_search import _Node

    search = ArmSearch(SWAP3)
    p = search.problem
    cells = p.initial.cells
    s0, s1 = p.make_state(cells, (0, 0, 0)), p.make_state(cells, (0, 5, 0))
    assert s0.key == s1.key
    assert search.key(_Node(s0, 0.0, 0, None)) != search.key(_Node(s1, 0.0, 0, None))


def test_cli_says_impossible_apart_from_time_out(monkeypatch, tmp_path, capsys):
    import maniskill_recon.motion.feasibility as feasibility
    from maniskill_recon.cli import main
    from maniskill_recon.model.files import task_to_dict, write_json_atomic
    from maniskill_recon.motion.oracle import CarryOracle

    path = tmp_path / "turn2.task.json"
    write_json_atomic(path, task_to_dict(TURN2))
    from maniskill_recon.planners import arm_plan

    monkeypatch.setattr(feasibility, "ORACLE", CarryOracle(detour=False))
    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: None)
    assert main(["plan", str(path), "--planner", "arm_aware", "--time-limit", "60"]) == 1
    assert (
        "no executable plan exists in the search's move model (search exhausted," in capsys.readouterr().err
    )
    assert main(["plan", str(path), "--planner", "arm_aware", "--time-limit", "0.001"]) == 1
    err = capsys.readouterr().err
    assert "time limit" in err and "exhausted" not in err


def test_bound_prunes_to_fewer_carries_and_proves_when_exhausted():
    """Branch and bound: with a bound of the optimum's carries the exact A* finds nothing and
    exhausts (no plan of the move model has fewer carries); one above it, it finds the optimum."""
    best = ArmSearch(SWAP3).run(_deadline(60))[0]
    assert best is not None
    n = best.carries
    none, info = ArmSearch(SWAP3).run(_deadline(60), bound=n)
    assert none is None and info["exhausted"]
    again, _ = ArmSearch(SWAP3).run(_deadline(60), bound=n + 1)
    assert again is not None and again.carries == n
    # the positive control of the pruning: a bound at LB stops the search before any check
    tight = ArmSearch(SWAP3)
    assert tight.run(_deadline(60), bound=SWAP3.lower_bound())[1]["exhausted"] and tight.checks == 0


def test_small_tasks_quick_plan_is_proven_optimal_by_the_exact_search(monkeypatch):
    """Up to six modules the weighted search answers first; the exact A* then searches below its
    carries, and when it exhausts there the quick plan is optimal."""
    from maniskill_recon.planners import arm_plan

    monkeypatch.setattr(arm_plan, "_incumbent", lambda task, limit: None)
    res = arm_aware(SWAP3, time_limit=60)
    assert res.plan is not None and res.optimal and check_plan(SWAP3, res.plan).ok
    assert res.info["method"] == "astar" and res.info["quick_expanded"] > 0
    assert res.lower_bound == len(res.plan.moves)
    # a solved task is never reported impossible (the proof's exhausted queue is not "no plan")
    assert "exhausted" not in res.info and "stopped" not in res.info
    assert _replay(SWAP3, res.plan.moves) == res.info["walking_steps"]


def _deadline(s: float):
    from maniskill_recon.planners.base import Deadline

    return Deadline(s)

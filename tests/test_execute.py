"""Tests of the arm-aware feasibility predicate and of plan execution in SAPIEN (``recon execute``).

Everything runs on the CPU (physx_cpu). The physical runs are small: the 3-move example-L4 plan
(all executable, with walking between the bases) and the first two moves of tee8's best plan
(the second is not executable).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from maniskill_recon.assets import bundled_task, default_task
from maniskill_recon.cli import main
from maniskill_recon.kinematics import MODULE_EDGE_M, ik
from maniskill_recon.model import Move, Plan, Task
from maniskill_recon.model.files import plan_to_dict, task_to_dict, write_json_atomic
from maniskill_recon.motion.feasibility import count_executable, executable, node_of
from maniskill_recon.planners import plan

os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # ManiSkill + numpy 2

MOVE_FIELDS = {
    "index",
    "success",
    "reason",
    "walk",
    "sim_time_s",
    "wall_time_s",
    "max_tracking_error_rad",
    "contacts",
    "unexpected_contact_steps",
    "max_path_deviation_mm",
    "dock_pos_error_mm",
    "dock_angle_error_deg",
    "foot_b_path_m",
    "joint_travel_rad",
    "module_pos_error_m",
    "module_angle_error_deg",
}


def best_plan(task: Task) -> Plan:
    result = plan(task, "best")
    assert result.plan is not None
    return result.plan


@pytest.fixture(scope="module")
def tee8_failing() -> tuple[Task, Plan]:
    """tee8 and the first two moves of its best plan: move 0 executable, move 1 not."""
    task = bundled_task("tee8")
    return task, Plan(task.name, best_plan(task).moves[:2])


# -- feasibility ----------------------------------------------------------------------------------
def test_executable_agrees_with_plan_handling_on_the_default_task() -> None:
    from maniskill_recon.motion.handling import plan_handling

    task = default_task()
    moves = best_plan(task).moves[:3]
    cfg = task.initial
    ok, reason, det = executable(cfg, moves[0])
    assert ok and reason == "ok" and det["base"] == plan_handling(cfg, moves[0]).base
    base = det["base_node"]
    assert base == node_of(cfg, det["base"]) and det["walk_steps"] == 0
    cfg = cfg.apply(moves[0])
    # Move 1 needs the arm to walk mid-carry: no single base face serves it, walking or not.
    ok, reason, _ = executable(cfg, moves[1], base)
    assert not ok and reason.startswith("no base face")
    with pytest.raises(ValueError, match="no base face"):
        plan_handling(cfg, moves[1])
    cfg = cfg.apply(moves[1])
    ok, reason, det = executable(cfg, moves[2], base)
    assert ok and det["base"] == plan_handling(cfg, moves[2]).base
    assert det["walk"][0] == base and det["walk"][-1] == det["base_node"]
    assert det["walk_steps"] == len(det["walk"]) - 1 >= 1


def test_executable_reports_illegal_moves() -> None:
    ok, reason, _ = executable(default_task().initial, Move.make(0, 1, 0, 0))
    assert not ok and reason == "illegal move: module 0 is the anchor and never moves"


def test_count_executable_with_walking() -> None:
    task = bundled_task("example-L4")
    counts = count_executable(task, best_plan(task))
    assert counts["moves"] == counts["executable"] == 3
    assert counts["walking_steps"] == sum(m["walk_steps"] for m in counts["per_move"]) >= 1
    task, failing = bundled_task("tee8"), Plan("tee8", best_plan(bundled_task("tee8")).moves[:2])
    counts = count_executable(task, failing)
    assert [m["executable"] for m in counts["per_move"]] == [True, False]


# -- execution ------------------------------------------------------------------------------------
def test_role_swap_rerooting_keeps_the_arm_shape() -> None:
    from maniskill_recon.kinematics import fk
    from maniskill_recon.motion import face_frame, joint_positions
    from maniskill_recon.motion.walking import reroot

    root = face_frame((0, 0, 0), 4)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(-2.5, 2.5, 5)
        foot_b = root @ fk(q)
        q2 = reroot(q, root, foot_b)
        # The same joints in reverse order, and the old root is the reversed chain's foot.
        J = joint_positions(q) @ root[:3, :3].T + root[:3, 3]
        J2 = joint_positions(q2) @ foot_b[:3, :3].T + foot_b[:3, 3]
        np.testing.assert_allclose(J2[::-1], J, atol=1e-6)
        np.testing.assert_allclose(foot_b @ fk(q2), root, atol=1e-6)


def test_role_swap_carries_the_joint_rates_and_keeps_one_branch_rule() -> None:
    """The swapped state moves as the arm does: rerooting the state a moment later equals the
    swapped joints advanced by the swapped rates; the pitches are always the old ones reversed
    and negated (both j1 branches fit the joint positions, so a rule must pick one)."""
    from maniskill_recon.kinematics import fk
    from maniskill_recon.motion import face_frame
    from maniskill_recon.motion.walking import ArmState, reroot

    root = face_frame((0, 0, 0), 4)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q, qd = rng.uniform(-2.0, 2.0, 5), rng.normal(0.0, 0.05, 5)
        # any roll of the frame foot_b is on (about its normal)
        C = np.linalg.inv(face_frame((0, 0, 0), 4)) @ face_frame((0, 0, 0), 4, int(rng.integers(4)))
        new_root = root @ fk(q) @ C
        swapped = ArmState(root, q, qd).swapped(new_root)
        np.testing.assert_allclose(swapped.q[1:4], -q[3:0:-1], atol=1e-9)
        dt = 1e-4
        later = reroot(q + dt * qd, root, root @ fk(q + dt * qd) @ C)
        np.testing.assert_allclose(later, swapped.q + dt * swapped.qd, atol=1e-6)
        assert np.abs(swapped.qd).max() < 10 * np.abs(qd).max()
        assert ArmState(root, q).swapped(new_root).qd.tolist() == [0.0] * 5


def test_role_swap_rates_at_the_roll_stop_are_the_arm_rates() -> None:
    """A swap whose new j1 stands at its -pi stop (the folded arm of default16's move 10): j1
    reads on either side of the wrap a moment apart. The rates stay those of the motion (without
    the wrapped difference they were ~1e5 rad/s, and the next episode whipped a foot into a
    module)."""
    from maniskill_recon.kinematics import fk
    from maniskill_recon.model.orientation import DIRECTION_TUPLES
    from maniskill_recon.motion import face_frame
    from maniskill_recon.motion.walking import ArmState, reroot

    stand = face_frame((0, 0, 0), DIRECTION_TUPLES.index((0, 0, -1)))
    folded = np.array([-np.pi, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2])
    root = stand @ fk(folded)  # the swing foot's frame before the swap
    q = reroot(folded, stand, root)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(100):
        qd = rng.normal(0.0, 0.01, 5)
        swapped = ArmState(root, q + rng.normal(0.0, 1e-9, 5), qd).swapped(stand)
        assert abs(abs(swapped.q[0]) - np.pi) < 1e-6  # at the stop, on one side or the other
        worst = max(worst, float(np.abs(swapped.qd).max()))
    assert 0.0 < worst < 0.1


def test_a_carry_rebased_on_a_measured_root_keeps_foot_b_on_its_world_path() -> None:
    """A root a few micrometres and microradians off its face: the planned lattice poses are off
    the 5-DOF arm's reachable set there (exact IK finds nothing: the positive control), the
    rebased path reaches the nearest poses, within micrometres of the planned world path."""
    from maniskill_recon.kinematics import fk_batch
    from maniskill_recon.motion.trajectory import rot_exp

    task = default_task()
    setup = executable(task.initial, best_plan(task).moves[0])[2]["setup"]
    root = setup.base_pose.copy()
    root[:3, :3] = root[:3, :3] @ rot_exp(np.array([2e-6, -1e-6, 3e-6]))
    root[:3, 3] += [3e-6, -2e-6, 1e-6]
    assert len(ik(np.linalg.inv(root) @ setup.base_pose @ fk_batch(setup.path.q_key[1:2])[0])) == 0
    moved = setup.rebased(root)
    planned = setup.base_pose @ fk_batch(setup.joint_targets(0.05))
    rebased = root @ fk_batch(moved.joint_targets(0.05))
    assert planned.shape == rebased.shape
    assert np.abs(rebased[:, :3, 3] - planned[:, :3, 3]).max() < 2e-5
    assert np.abs(moved.joint_targets(0.05) - setup.joint_targets(0.05)).max() < 1e-3


def test_cli_executes_a_plan_and_docks_every_module(tmp_path: Path) -> None:
    task = bundled_task("example-L4")
    task_file, plan_file, report = tmp_path / "t.json", tmp_path / "p.json", tmp_path / "r.json"
    write_json_atomic(task_file, task_to_dict(task))
    write_json_atomic(plan_file, plan_to_dict(best_plan(task)))
    args = ["execute", str(task_file), str(plan_file), "--report", str(report), "--walking", "kinematic"]
    assert main(args) == 0
    out = json.loads(report.read_text())
    assert out["success"] and out["walking"] == "kinematic" and out["moves_done"] == 3
    assert out["failed_move"] is None and out["totals"]["walking_steps"] >= 1
    for m in out["moves"]:
        assert set(m) >= MOVE_FIELDS and m["success"]
        assert m["module_pos_error_m"] <= 2e-3 and m["module_angle_error_deg"] <= 0.5
        # measured before the latch to the structure: small, not zero by construction
        assert 0.0 < m["dock_pos_error_mm"] <= 2.0 and 0.0 < m["dock_angle_error_deg"] <= 0.5
        assert m["module_pos_error_m"] * 1e3 == pytest.approx(m["dock_pos_error_mm"], abs=0.05)
        assert m["unexpected_contact_steps"] == 0  # the planned carries touch nothing unexpected
        assert m["max_path_deviation_mm"] <= 10.0
        assert m["max_tracking_error_rad"] < 0.05
        assert m["walk"]["collision_samples"] == 0  # lifted swings clear the structure (chain model)
        assert not m["walk"]["physics"]  # planned, not simulated
    final = out["final"]
    assert final["target_reached"] and final["within_tolerance"]
    assert final["max_pos_error_m"] <= 2e-3 and final["max_angle_error_deg"] <= 0.5


def test_contacts_are_classified_for_prefixed_sub_scene_actors() -> None:
    from maniskill_recon.contacts import body_name, classify

    assert body_name("scene-0_module_12") == "module_12" and body_name("link4") == "link4"
    assert classify("module_3", "module_7", "module_3") == "carried_structure"
    assert classify("link2", "module_3", "module_3") == "carried_arm"
    assert classify("link2", "module_5", "module_3") == "link_structure"
    assert classify("module_5", "foot_a", None) == "foot_structure"
    assert classify("foot_b", "link2", None) == "link_link"
    with pytest.raises(ValueError, match="two structure modules"):
        classify("module_1", "module_2", None)


def test_physical_walking_simulates_every_swing_without_contacts() -> None:
    from maniskill_recon.sim.execute import execute_plan

    task = bundled_task("example-L4")
    p = best_plan(task)
    out = execute_plan(task, p)  # physical walking is the default
    assert out["walking"] == "physical" and out["success"], out["reason"]
    walks = [m["walk"] for m in out["moves"][1:]]
    assert sum(w["steps"] for w in walks) >= 1
    # every step and the swing to each carry's start ran in physics, none touched the structure
    assert all(len(w["physics"]) == w["steps"] + 1 for w in walks)
    assert out["totals"]["walking_contact_steps"] == 0 and out["totals"]["walking_collision_samples"] == 0
    # the feet stand on faces: expected contacts exist, so the classes are really measured
    assert out["totals"]["contacts"]["foot_structure"]["expected_steps"] > 0
    assert out["totals"]["walking_max_foot_error_mm"] < 2.0
    assert out["totals"]["walking_time_s"] > 0.0
    # one continuous state: each carry starts where the walk really left foot_a (measured, a hair
    # off the face, not re-placed on it) ...
    offsets = [m["base_offset_mm"] for m in out["moves"][1:]]
    assert all(0.0 < d < 2.0 for d in offsets), offsets
    # ... and every module stays where its carry docked it (no snap between episodes)
    final = {m["id"]: m["pos_error_m"] for m in out["final"]["modules"]}
    for m in out["moves"]:
        assert final[m["move"]["module"]] * 1e3 == pytest.approx(m["dock_pos_error_mm"], abs=1e-3)
    with pytest.raises(ValueError, match="walking must be 'physical' or 'kinematic'"):
        execute_plan(task, p, walking="teleport")


def test_a_missed_foothold_stops_the_walk() -> None:
    from maniskill_recon.motion.swing_plan import WalkError, plan_swing
    from maniskill_recon.motion.walking import ArmState
    from maniskill_recon.sim.episodes import swing_runner
    from maniskill_recon.sim.walk_env import default_step

    task = default_task()
    base, q0, foothold = default_step(task)
    cubes = np.asarray(task.initial.cells, dtype=float) * MODULE_EDGE_M
    _, _, swing = plan_swing(base, q0, [(0, q) for q in ik(np.linalg.inv(base) @ foothold)], cubes, land=True)
    elsewhere = foothold.copy()
    elsewhere[:3, 3] += 0.05 * foothold[:3, 0]  # the swing ends 5 cm from where the foothold is said to be
    run = swing_runner(task, task.initial, None)
    assert run(ArmState(base, q0), swing, foothold, True)["foot_pos_error_m"] < 2e-3
    with pytest.raises(WalkError, match=r"foot_b ended 50\.\d\d mm"):
        run(ArmState(base, q0), swing, elsewhere, True)


def test_a_non_executable_move_stops_and_leaves_the_structure(
    tee8_failing: tuple[Task, Plan], tmp_path: Path
) -> None:
    from maniskill_recon.sim.execute import execute_plan

    task, failing = tee8_failing
    video = tmp_path / "v.mp4"
    out = execute_plan(task, failing, video=video)
    assert not out["success"] and out["failed_move"] == 1 and out["moves_done"] == 1
    assert out["reason"].startswith("no base face") and out["moves"][1]["reason"] == out["reason"]
    after = task.initial.apply(failing.moves[0])
    rows = out["final"]["structure"]
    assert [r["cell"] for r in rows] == [list(c) for c in after.cells]  # move 0 done, move 1 not
    moved = failing.moves[0].module
    # the carried module rests where the arm docked it (measured), every other one is untouched
    assert max(r["pos_error_m"] for r in rows if r["id"] != moved) < 1e-6
    assert max(r["angle_error_deg"] for r in rows if r["id"] != moved) < 1e-3
    assert 0.0 < next(r["pos_error_m"] for r in rows if r["id"] == moved) <= 2e-3
    assert video.stat().st_size > 1000


def test_cli_exit_codes_for_a_failing_move_and_bad_input(
    tee8_failing: tuple[Task, Plan], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    task, failing = tee8_failing
    # The state right before the failing move as its own task: exit 1 without simulating anything.
    start = Task("tee8-mid", task.initial.apply(failing.moves[0]), task.target)
    task_file, plan_file = tmp_path / "t.json", tmp_path / "p.json"
    write_json_atomic(task_file, task_to_dict(start))
    write_json_atomic(plan_file, plan_to_dict(Plan(start.name, failing.moves[1:])))
    assert main(["execute", str(task_file), str(plan_file)]) == 1
    assert "move 0: no base face" in capsys.readouterr().err
    other = tmp_path / "other.json"
    write_json_atomic(other, plan_to_dict(Plan("someone-else", failing.moves[1:])))
    assert main(["execute", str(task_file), str(other)]) == 2
    assert main(["execute", str(tmp_path / "missing.json"), str(plan_file)]) == 2
    assert not np.any([p.name.endswith(".tmp") for p in tmp_path.iterdir()])


def test_a_time_limit_or_ctrl_c_stops_the_run_and_writes_the_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from maniskill_recon.sim import execute

    task = bundled_task("example-L4")
    p = best_plan(task)
    report = tmp_path / "r.json"
    out = execute.execute_plan(task, p, report=report, walking="kinematic", time_limit=0.0)
    assert out["moves_done"] == 0 and out["reason"] == "time limit: 0 s reached before move 0"
    assert json.loads(report.read_text())["reason"] == out["reason"] and not out["interrupted"]
    # a limit inside a move stops that move (a carry takes seconds of wall time)
    out = execute.execute_plan(task, p, walking="kinematic", time_limit=0.2)
    assert out["moves_done"] == 0 and out["reason"] == "time limit: 0.2 s reached during move 0"

    real, calls = execute.run_carry, []

    def interrupted_second_carry(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(execute, "run_carry", interrupted_second_carry)
    out = execute.execute_plan(task, p, report=report, walking="kinematic")
    saved = json.loads(report.read_text())
    assert out["interrupted"] and saved["interrupted"] and saved["moves_done"] == 1
    assert saved["reason"] == "interrupted during move 1" and saved["moves"][0]["success"]


def test_an_episode_is_connected_from_where_the_arm_is() -> None:
    """A start off the plan (a perturbed or measured state) gets a quintic onto the planned first
    posture: it starts at the start, at rest, and ends on the plan; a start on the plan adds nothing."""
    from maniskill_recon.sim.episodes import CONNECT_MIN_S, Perturbation, connected

    plan = np.hstack(
        [np.linspace([0.1, 0.2, 0.3, 0.4, 0.5], [0.5, 0.4, 0.3, 0.2, 0.1], 20), np.zeros((20, 5))]
    )
    assert connected(plan[0, :5], plan, 0.05) is plan
    q0, _ = Perturbation(seed=3, init_noise=0.01).start(plan[0, :5])
    assert 0.0 < np.abs(q0 - plan[0, :5]).max() < 0.05  # the noise is real and small
    out = connected(q0, plan, 0.05)
    head = out[: len(out) - len(plan)]
    assert len(head) >= round(CONNECT_MIN_S / 0.05)
    np.testing.assert_array_equal(out[len(head) :], plan)
    np.testing.assert_allclose(head[-1, :5], plan[0, :5], atol=1e-12)
    assert np.abs(head[0, :5] - q0).max() < np.abs(q0 - plan[0, :5]).max() / 10  # it leaves from q0
    assert np.abs(head[-1, 5:]).max() < 1e-9  # and arrives at rest
    again, _ = Perturbation(seed=3, init_noise=0.01).start(plan[0, :5])
    np.testing.assert_array_equal(again, q0)  # deterministic per seed


def test_a_perturbed_swing_start_keeps_the_standing_foot_out_of_its_face() -> None:
    """Joint noise on a walking swing's start would often push foot_b, which stands on a face,
    into its module (PhysX then shoves it out: a 26 mm jump in default16's move 1, seed 9). The
    noise is halved until the plate is out; the positive control is the same seeds unchecked."""
    from maniskill_recon.kinematics import fk
    from maniskill_recon.motion.handling import PLATE_CORNERS
    from maniskill_recon.motion.surface_map import face_frame
    from maniskill_recon.sim.episodes import START_PENETRATION_M, Perturbation

    root = face_frame((0, 0, 0), 4)
    on = face_frame((2, 0, 0), 4)
    (q,) = [s for s in ik(np.linalg.inv(root) @ on)][:1]
    bottom = PLATE_CORNERS[PLATE_CORNERS[:, 2] == 0.0].T

    def depth(qq: np.ndarray) -> float:
        plate = (root @ fk(qq) @ bottom)[:3].T
        return float(-((plate - on[:3, 3]) @ on[:3, 2]).min())

    def outside(qq: np.ndarray) -> bool:
        return depth(qq) <= START_PENETRATION_M

    inside = 0
    for seed in range(30):
        free, _ = Perturbation(seed, 0.01).start(q)
        inside += depth(free) > START_PENETRATION_M
        checked, _ = Perturbation(seed, 0.01).start(q, outside)
        assert depth(checked) <= START_PENETRATION_M
        assert np.abs(checked - q).max() <= np.abs(free - q).max()  # the same noise, scaled down
    assert inside >= 5  # unchecked, the noise puts the plate into the face

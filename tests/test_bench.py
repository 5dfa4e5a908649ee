import json

from maniskill_recon.bench.planning import summarise
from maniskill_recon.bench.provenance import provenance, write_tables
from maniskill_recon.cli import main


def _rec(task, planner, moves, lb, optimal, wall, solved=True):
    return {
        "suite": "s",
        "task_hash": task,
        "planner": planner,
        "moves": moves,
        "lb": lb,
        "optimal": optimal,
        "solved": solved,
        "wall_s": wall,
    }


def test_summary_values():
    records = [
        _rec("a", "p", 10, 10, True, 1.0),
        _rec("b", "p", 12, 10, False, 3.0),
        _rec("a", "q", 11, 10, False, 2.0),
        _rec("b", "q", None, 10, False, 5.0, solved=False),
        _rec("b", "r", 11, 10, True, 1.0),
    ]
    rows = {r["planner"]: r for r in summarise(records, ["p", "q", "r"])}
    assert rows["p"]["solved_pct"] == 100.0 and rows["q"]["solved_pct"] == 50.0
    assert rows["p"]["moves_per_lb"] == 1.1  # (1.0 + 1.2) / 2
    assert rows["p"]["opt_known"] == 2  # a: 10 proven by p, b: 11 proven by r
    assert rows["p"]["gap_to_opt_pct"] == round((0 + 1 / 11 * 100) / 2, 2)
    assert rows["q"]["gap_to_opt_pct"] == 10.0 and rows["p"]["proven_optimal_pct"] == 50.0
    assert rows["p"]["wall_median_s"] == 2.0


def test_tables_carry_provenance(tmp_path):
    prov = provenance(["recon", "bench", "planning"])
    assert prov["command"] == "recon bench planning" and prov["commit"] and "cores" in prov["machine"]
    paths = write_tables(tmp_path, "x", "T", prov, ["a", "b"], [{"a": 1, "b": 2.5}], "note")
    md = paths[0].read_text()
    assert "commit:" in md and "| 1 | 2.5 |" in md
    assert json.loads(paths[2].read_text())["rows"] == [{"a": 1, "b": 2.5}]
    assert paths[1].read_text().splitlines() == ["a,b", "1,2.5"]


def test_quick_benchmarks_run_and_write_nothing(tmp_path, capsys):
    assert main(["bench", "planning", "--quick", "--out-dir", str(tmp_path)]) == 0
    assert main(["bench", "throughput", "--quick", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "reshape16" in out and "SyncVectorEnv" in out
    assert list(tmp_path.iterdir()) == []


def test_arm_and_robustness_benchmarks_quick(tmp_path, capsys):
    """The executable-planning and robustness benches plan, execute and report (quick: nothing written)."""
    assert main(["bench", "arm", "--quick", "--out-dir", str(tmp_path)]) == 0
    assert "'solved': True" in capsys.readouterr().out
    assert main(["bench", "robustness", "--quick", "--out-dir", str(tmp_path)]) == 0
    assert "'successes': 2" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []


def test_arm_bench_summary_counts_solved_and_impossible():
    from maniskill_recon.bench.arm_planning import summarise as arm_summary

    rows = [
        dict(
            solved=True,
            impossible=False,
            optimal=True,
            carries=4,
            lb=2,
            walking_steps=3,
            plan_s=1.0,
            executed=True,
        ),
        dict(
            solved=False, impossible=True, optimal=False, carries=None, lb=1, walking_steps=None, plan_s=3.0
        ),
    ]
    row = arm_summary("small", rows)
    assert row["solved_pct"] == 50.0 and row["impossible_pct"] == 50.0 and row["carries_per_lb"] == 2.0
    assert row["executed_pct"] == 100.0 and row["plan_s_median"] == 2.0


def test_arm_bench_keeps_each_solved_task_and_plan_as_files():
    """The per-task record holds the task and plan files that replay the result."""
    from maniskill_recon.assets import bundled_task
    from maniskill_recon.bench.arm_planning import run_task
    from maniskill_recon.model.checker import check_plan
    from maniskill_recon.model.files import plan_from_dict, task_from_dict

    row = run_task(bundled_task("example-L4"), 30.0, "kinematic", execute=False)
    task, plan = task_from_dict(row["files"]["task"]), plan_from_dict(row["files"]["plan"])
    assert task.initial == bundled_task("example-L4").initial and len(plan.moves) == row["carries"]
    assert check_plan(task, plan).ok


def test_arm_bench_planners_default_to_the_search_and_refuse_lattice_planners():
    import pytest

    from maniskill_recon.bench.arm_planning import arm_planners
    from maniskill_recon.bench.planning import DEFAULT_PLANNERS
    from maniskill_recon.model.errors import ReconError

    assert arm_planners(DEFAULT_PLANNERS) == ["arm_aware"]
    assert arm_planners("arm_aware,il_a3c_arm") == ["arm_aware", "il_a3c_arm"]
    with pytest.raises(ReconError, match="unknown planner\\(s\\) best"):
        arm_planners("il_a3c_arm,best")


def test_arm_bench_rows_name_their_planner():
    from maniskill_recon.assets import bundled_task
    from maniskill_recon.bench.arm_planning import run_task, summarise

    row = run_task(bundled_task("example-L4"), 30.0, "kinematic", execute=False, planner="il_a3c_arm")
    assert row["planner"] == "il_a3c_arm" and row["solved"] and row["replay_executable"]
    assert summarise("bundled", [row], "il_a3c_arm")["planner"] == "il_a3c_arm"
    # the policy counts no walks itself: the column is the replay's count, not a missing value
    from maniskill_recon.model.files import plan_from_dict
    from maniskill_recon.motion.feasibility import count_executable

    plan = plan_from_dict(row["files"]["plan"])
    assert row["walking_steps"] == count_executable(bundled_task("example-L4"), plan)["walking_steps"]


def test_arm_bench_summary_averages_only_known_walk_counts():
    from maniskill_recon.bench.arm_planning import summarise

    base = dict(solved=True, impossible=False, optimal=False, carries=2, lb=2, plan_s=1.0)
    assert summarise("s", [dict(base, walking_steps=None)])["walking_steps"] is None
    rows = [dict(base, walking_steps=None), dict(base, walking_steps=4)]
    assert summarise("s", rows)["walking_steps"] == 4.0


def test_planning_bench_writes_into_a_new_folder(tmp_path):
    """`recon bench all --quick` points it at a folder that does not exist yet."""
    out = tmp_path / "new" / "dir"
    args = ["bench", "planning", "--planners", "greedy", "--time-limit", "0.2", "--tasks-per-suite", "1"]
    assert main([*args, "--out-dir", str(out)]) == 0
    assert (out / "planning.json").is_file() and (out / ".planning-runs.jsonl").is_file()

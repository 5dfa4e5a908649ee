import json
import subprocess
import sys

import pytest

from maniskill_recon.cli import main
from tests.conftest import SPACECRAFT, mutate

EXAMPLE_TASK = str(SPACECRAFT / "example-L4.task.json")
EXAMPLE_PLAN = str(SPACECRAFT / "example-L4.plan.json")


def test_check_accepts_the_example(capsys):
    assert main(["check", EXAMPLE_TASK, EXAMPLE_PLAN]) == 0
    assert "ok: 3 moves reach the target" in capsys.readouterr().out


def test_check_reports_the_first_illegal_move(tmp_path, capsys, example_plan_dict):
    # moving module 1 first splits the structure: 0-1-2 is a line, 1 is in the middle
    def fn(d):
        d["moves"][0], d["moves"][1] = d["moves"][1], d["moves"][0]

    bad = tmp_path / "bad.plan.json"
    bad.write_text(json.dumps(mutate(example_plan_dict, fn)))
    assert main(["check", EXAMPLE_TASK, str(bad)]) == 1
    assert capsys.readouterr().err.strip() == "move 0: removing module 1 splits the structure"


def test_check_reports_a_plan_that_stops_short(tmp_path, capsys, example_plan_dict):
    short = tmp_path / "short.plan.json"
    short.write_text(json.dumps(mutate(example_plan_dict, lambda d: d["moves"].pop())))
    assert main(["check", EXAMPLE_TASK, str(short)]) == 1
    assert "1 target entries unsatisfied" in capsys.readouterr().err


def test_plan_to_stdout_is_a_valid_plan(capsys, tmp_path):
    assert main(["plan", EXAMPLE_TASK]) == 0
    out = capsys.readouterr().out
    plan = json.loads(out)
    assert plan["format"] == "recon-plan/1" and plan["task"] == "example-L4" and len(plan["moves"]) == 3
    path = tmp_path / "p.json"
    path.write_text(out)
    assert main(["check", EXAMPLE_TASK, str(path)]) == 0


@pytest.mark.parametrize("planner", ["greedy", "astar", "beam", "best"])
def test_plan_out_writes_the_file(tmp_path, planner):
    out = tmp_path / "tee8.plan.json"
    assert (
        main(
            [
                "plan",
                str(SPACECRAFT / "tee8.task.json"),
                "--planner",
                planner,
                "--out",
                str(out),
                "--time-limit",
                "20",
                "--seed",
                "1",
            ]
        )
        == 0
    )
    assert main(["check", str(SPACECRAFT / "tee8.task.json"), str(out)]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["tee8.plan.json"]


def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.task.json"
    bad.write_text('{"format": "recon-task/1", "name": "x", "modules": [], "target": []}')
    out = tmp_path / "plan.json"
    assert main(["plan", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "modules must be a non-empty list" in err
    assert not out.exists()


def test_check_refuses_a_plan_for_another_task(tmp_path, capsys, example_plan_dict):
    other = tmp_path / "other.plan.json"
    other.write_text(json.dumps(mutate(example_plan_dict, lambda d: d.update(task="other"))))
    assert main(["check", EXAMPLE_TASK, str(other)]) == 2
    assert "the plan is for task 'other'" in capsys.readouterr().err


def test_unknown_planner_and_bad_time_limit_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["plan", EXAMPLE_TASK, "--planner", "nope"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["plan", EXAMPLE_TASK, "--time-limit", "-1"])
    assert e.value.code == 2


def test_console_script_runs_without_traceback(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text("{")
    proc = subprocess.run(
        [sys.executable, "-m", "maniskill_recon.cli", "check", str(bad), str(bad)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "invalid JSON" in proc.stderr


def test_generate_writes_valid_tasks(tmp_path):
    out = tmp_path / "r.task.json"
    assert main(["generate", "random", "--modules", "12", "--seed", "3", "--out", str(out)]) == 0
    assert main(["plan", str(out), "--planner", "greedy", "--out", str(tmp_path / "r.plan.json")]) == 0
    assert main(["generate", "scramble", "--depth", "4", "--out", str(tmp_path / "s.task.json")]) == 0


def test_demo_prints_the_lattice_table_and_its_proof(capsys):
    """The demo's first stage on default16 (the whole pipeline is tested on example-L4 in
    test_demo.py): the table and the proof that 15 moves are optimal."""
    from rich.console import Console

    from maniskill_recon.assets import default_task
    from maniskill_recon.planners import plan
    from maniskill_recon.report import print_result, proof

    task = default_task()
    result = plan(task, "best", time_limit=30)
    print_result(task, result, Console(width=120))
    out = capsys.readouterr().out
    assert "default16" in out and "optimal (proven)" in out
    assert proof(task, result).startswith("optimal: 15 moves = the lower bound (15 target cells")


def _bench_all_lines(capsys, *args):
    assert main(["bench", "all", "--dry-run", *args]) == 0
    return capsys.readouterr().out.splitlines()


def test_bench_all_quick_dry_run_prints_the_quick_commands(tmp_path, capsys, monkeypatch):
    from maniskill_recon.bench.all import QUICK_DIR, STEPS

    monkeypatch.chdir(tmp_path)
    lines = _bench_all_lines(capsys, "--quick")
    runs = [ln.split(": ", 1)[1] for ln in lines if ln.startswith("[") and not ln.startswith("[page]")]
    assert len(runs) == len(STEPS) and all(r.endswith(f"--out-dir {QUICK_DIR}") for r in runs[:-1])
    assert runs[-1] == f"recon figures --only fig10,fig11 --out {QUICK_DIR}/figures"
    assert runs[0] == "recon bench planning --planners greedy,best --time-limit 2 --tasks-per-suite 1 " + (
        f"--out-dir {QUICK_DIR}"
    )
    assert lines[-1] == f"[page] recon page --leaderboard-dir {QUICK_DIR}"
    assert not (tmp_path / QUICK_DIR).exists()  # a dry run runs nothing


def test_bench_all_uses_the_committed_commands(capsys):
    """Into leaderboard/ the commands are the ones each committed table names, word for word
    (learning's named temporary folders, kinematics an explicit --out-dir: not compared)."""
    from tests.conftest import ROOT

    lines = _bench_all_lines(capsys)
    printed = {}
    for ln in lines[1:-1]:  # "[k/n] name: recon ..." or "[k/n] name: done ..., skipped (recon ...)"
        printed[ln.split("]")[1].split(":")[0].strip()] = ln.split("recon ", 1)[1].rstrip(")")
    stems = (
        "planning",
        "planning_scale",
        "arm_planning",
        "execution",
        "oracle",
        "robustness",
        "throughput",
        "depth_docking",
    )
    for stem in stems:
        md = (ROOT / "leaderboard" / f"{stem}.md").read_text()
        committed = (
            md.split("- command: `recon ", 1)[1].split("`", 1)[0].replace(" --out-dir leaderboard", "")
        )
        assert printed[stem] == committed, stem


def test_bench_all_skips_a_table_complete_at_this_commit(tmp_path, capsys):
    from maniskill_recon.bench.provenance import git_commit

    def table(commit, rows=({"x": 1},), exts=("json", "md", "csv")):
        for ext in exts:
            data = {"provenance": {"commit": commit}, "rows": list(rows)}
            (tmp_path / f"throughput.{ext}").write_text(json.dumps(data) if ext == "json" else "x")

    def skipped():
        lines = _bench_all_lines(capsys, "--out-dir", str(tmp_path))
        return any("throughput: done at this commit, skipped" in ln for ln in lines)

    table(git_commit())
    assert skipped()
    table("0" * 40)  # another commit
    assert not skipped()
    table(git_commit(), rows=())  # no rows
    assert not skipped()
    (tmp_path / "throughput.csv").unlink()
    table(git_commit(), exts=("json", "md"))  # a file missing
    assert not skipped()


def test_bench_all_skips_figures_made_at_this_commit(tmp_path, capsys):
    from maniskill_recon.bench.all import STEPS
    from maniskill_recon.bench.provenance import git_commit

    names = next(s.stems for s in STEPS if s.figures)
    folder = tmp_path / "figures"
    folder.mkdir()
    for name in names:
        (folder / name).write_bytes(b"png")

    def skipped(commit, files):
        prov = {"provenance": {"commit": commit}, "files": files}
        (folder / "provenance.json").write_text(json.dumps(prov))
        lines = _bench_all_lines(capsys, "--out-dir", str(tmp_path))
        return any("figures: done at this commit, skipped" in ln for ln in lines)

    assert skipped(git_commit(), list(names))
    assert not skipped(git_commit(), list(names[:2]))  # fig12 not made
    assert not skipped("0" * 40, list(names))

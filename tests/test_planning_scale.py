"""``recon bench planning --scale``, the Ray job runner, and the refusal of huge task files."""

from __future__ import annotations

import json
import sys
import types

import pytest

from maniskill_recon.bench.distributed import run_jobs
from maniskill_recon.bench.planning_scale import exponent, run_task, scale_suites
from maniskill_recon.cli import MAX_PLAN_MODULES, main
from maniskill_recon.model.errors import ReconError

MEASURED = ("wall_s", "peak_mb", "rss_mb")


def test_exponent_is_the_log_log_slope():
    assert exponent({128: 1.0, 256: 4.0, 512: 16.0}) == 2.0
    assert exponent({100: 3.0, 1000: 30.0}) == 1.0
    assert exponent({100: 1.0}) is None


def test_quick_scale_bench_runs_and_writes_nothing(tmp_path, capsys):
    args = ["bench", "planning", "--scale", "--quick", "--sizes", "70,80", "--time-limit", "0.5"]
    assert main([*args, "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "reshape70-0" in out and "scramble80-0" in out and "time exponent" in out
    assert "constructive" in out and "best" in out  # the scale default planners
    assert list(tmp_path.iterdir()) == []


def test_scale_bench_writes_tables_and_plot_with_provenance(tmp_path):
    cmd = ["bench", "planning", "--scale", "--sizes", "70,140", "--tasks-per-suite", "1"]
    assert main([*cmd, "--planners", "constructive", "--out-dir", str(tmp_path)]) == 0
    md = (tmp_path / "planning_scale.md").read_text()
    assert "- commit: `" in md and "- command: `" in md and "cores" in md
    data = json.loads((tmp_path / "planning_scale.json").read_text())
    assert set(data["time_exponent"]) == {"constructive"}
    rows = {(r["modules"], r["suite"]): r for r in data["rows"]}
    assert set(rows) == {(70, "reshape"), (70, "scramble"), (140, "reshape"), (140, "scramble")}
    assert all(r["solved_pct"] == 100.0 and r["moves_per_lb"] >= 1.0 for r in rows.values())
    assert (tmp_path / "planning_scale.png").read_bytes()[:4] == b"\x89PNG"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # written atomically


def _fake_ray(monkeypatch) -> list[str]:
    """A stand-in for Ray that runs remote calls in this process and records what it was asked."""
    calls: list[str] = []
    ray = types.ModuleType("ray")

    def init(address=None, ignore_reinit_error=False):
        calls.append(f"init {address}")

    def remote(num_cpus=1):
        def wrap(fn):
            return types.SimpleNamespace(remote=lambda *a: ("ref", fn, a))

        return wrap

    def get(ref):
        calls.append("get")
        return ref[1](*ref[2])

    ray.init, ray.remote, ray.get = init, remote, get
    monkeypatch.setitem(sys.modules, "ray", ray)
    return calls


def test_ray_runs_give_the_local_results(monkeypatch):
    suites = scale_suites([48], 1, seed=3)
    jobs = [(s, t, ["constructive"], 10.0, 3) for s, ts in suites.items() for t in ts]
    local = [r for recs in run_jobs(run_task, jobs) for r in recs]
    calls = _fake_ray(monkeypatch)
    remote = [r for recs in run_jobs(run_task, jobs, "ray://head:10001") for r in recs]
    assert calls[0] == "init ray://head:10001" and calls.count("get") == len(jobs)

    def strip(rs):
        return [{k: v for k, v in r.items() if k not in MEASURED} for r in rs]

    assert strip(remote) == strip(local) and all(r["solved"] for r in local)


def test_worker_processes_give_the_local_results_in_order():
    suites = scale_suites([48], 2, seed=5)
    jobs = [(s, t, ["constructive"], 10.0, 5) for s, ts in suites.items() for t in ts]
    local = [r for recs in run_jobs(run_task, jobs) for r in recs]
    pooled = [r for recs in run_jobs(run_task, jobs, workers=2) for r in recs]

    def strip(rs):
        return [{k: v for k, v in r.items() if k not in MEASURED} for r in rs]

    assert len(jobs) == 4 and strip(pooled) == strip(local) and all(r["solved"] for r in local)
    assert [r["task"] for r in pooled] == [r["task"] for r in local]


def test_ray_address_without_ray_is_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ReconError, match="needs Ray"):
        list(run_jobs(run_task, [("s", None, [], 1.0, 0)], "local"))


def test_a_100000_module_task_is_refused_in_one_line(tmp_path, capsys):
    """No attempt to plan (and so no chance of running out of memory): exit 2, one clear line."""
    side = (50, 50, 40)
    cells = [[x, y, z] for x in range(side[0]) for y in range(side[1]) for z in range(side[2])]
    faces = ["+x", "+y", "-x", "-y", "+z", "-z"]
    modules = [
        {"id": n, "type": "core" if n == 0 else "box", "cell": c, "faces": faces} for n, c in enumerate(cells)
    ]
    target = [{"type": m["type"], "cell": m["cell"], "faces": None} for m in modules]
    path = tmp_path / "huge.task.json"
    path.write_text(
        json.dumps({"format": "recon-task/1", "name": "huge", "modules": modules, "target": target})
    )
    assert len(modules) == 100_000 > MAX_PLAN_MODULES
    assert main(["plan", str(path), "--out", str(tmp_path / "plan.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "100000 modules" in err and str(MAX_PLAN_MODULES) in err
    assert not (tmp_path / "plan.json").exists()

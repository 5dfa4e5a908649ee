"""The learning benchmark: held-out suites, statistics, evaluation order, run bookkeeping, figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from maniskill_recon.assets import default_task, generalisation_task
from maniskill_recon.bench import learning, learning_stats
from maniskill_recon.bench.learning_plots import CURVES, PER_STEP, plot_all
from maniskill_recon.envs.task_sources import TaskList
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.generators import scramble
from maniskill_recon.policies.network import SequencePolicy
from maniskill_recon.policies.rollout import evaluate_tasks, make_env


def test_heldout_suites_are_fixed_nontrivial_and_complete() -> None:
    a, b = learning.heldout_suites(per_depth=2, unseen=3), learning.heldout_suites(per_depth=2, unseen=3)
    assert list(a) == [f"scramble16-d{d}" for d in learning.DEPTHS] + ["station16", "unseen16"]
    for name in a:
        assert [t.initial for t in a[name]] == [t.initial for t in b[name]]  # seeded: the same every run
        assert all(t.num_modules == 16 and t.lower_bound() > 0 for t in a[name])
    assert a["station16"][0].target == generalisation_task().target
    assert all(t.target == default_task().target for t in a["scramble16-d8"])
    assert len(a["station16"]) == 1 + len(learning.DEPTHS) and len(a["unseen16"]) == 3


def test_mean_ci_is_the_t_interval() -> None:
    m, h, n = learning_stats.mean_ci([1.0, 2.0, 3.0, None, float("nan")])
    assert (m, n) == (2.0, 3)
    assert h == pytest.approx(4.302652729911275 / math.sqrt(3))
    assert learning_stats.mean_ci([5.0])[:2] == (5.0, None)
    assert learning_stats.mean_ci([None]) == (None, None, 0)
    assert learning_stats.fmt([90.0, 100.0]) == "95.0 ± 63.5"


def test_first_step_reaching_reads_the_curve_in_step_order() -> None:
    hist = [
        {"step": 20, "success_rate": 0.95},
        {"step": 0, "success_rate": 0.1},
        {"step": 10, "success_rate": 0.9},
    ]
    assert learning_stats.first_step_reaching(hist, 0.9) == 10
    assert learning_stats.first_step_reaching(hist, 0.99) is None


def test_aggregate_pools_seeds_per_method() -> None:
    def rec(method: str, seed: int, ok: list[bool]) -> dict:
        res = {"success": ok, "moves": [4] * len(ok), "lb": [2] * len(ok)}
        return {
            "method": method,
            "seed": seed,
            "train_env_steps": 100,
            "train_wall_s": 1.0,
            "steps_to_90": 50 if all(ok) else None,
            "history": [{"step": 100, "success_rate": 0.5}],
            "heldout": {"unseen16": {"greedy": res}},
        }

    rows = learning_stats.aggregate([rec("a3c", 1, [True, False]), rec("a3c", 2, [True, True])], ["unseen16"])
    (row,) = rows
    assert row["method"] == "a3c" and row["seeds"] == 2
    assert row["unseen16_success"].startswith("75.0 ± ")
    assert row["unseen16_moves_per_lb"] == "2.000 ± 0.000"
    assert row["steps_to_90"] == "50 (1/2)"
    assert "scr16_d2_8_success" not in row


def test_task_index_reset_plays_every_listed_task_in_order() -> None:
    base = default_task()
    rng = np.random.default_rng(0)
    tasks = [scramble(base, base.initial.types, d, rng) for d in (1, 3, 5)]
    env = make_env(TaskList(tasks), 3, 0)
    _, info = env.reset(seed=0, options={"task_index": torch.tensor([2, 0, 1])})
    assert info["lower_bound"].tolist() == [tasks[i].lower_bound() for i in (2, 0, 1)]
    with pytest.raises(ReconError, match="task_index has 2 entries for 3 envs"):
        env.reset(options={"task_index": [0, 1]})
    with pytest.raises(ReconError, match="must index the source's 3 listed tasks"):
        env.reset(options={"task_index": [0, 1, 3]})
    ep = evaluate_tasks(SequencePolicy(), tasks)
    assert ep["lb"].tolist() == [t.lower_bound() for t in tasks]
    assert (ep["moves"] <= 4 * 16).all() and (ep["moves"][ep["success"]] >= ep["lb"][ep["success"]]).all()


def test_a_run_folder_with_other_settings_is_refused(tmp_path: Path) -> None:
    cmd = learning.train_command("a3c", "il", 1, tmp_path, 1000)
    assert cmd[cmd.index("--init") + 1] == str(tmp_path / "il-s1" / "policy.safetensors")
    assert cmd[cmd.index("--eval-interval") + 1] == "100"
    run_dir = tmp_path / "a3c-il-s1"
    run_dir.mkdir()
    (run_dir / "bench.json").write_text(
        json.dumps({"command": learning.train_command("a3c", "il", 1, tmp_path, 9)})
    )
    with pytest.raises(ReconError, match="trained with other settings"):
        learning._finished(run_dir, cmd, "a3c", 1000)
    (run_dir / "bench.json").write_text(json.dumps({"command": cmd}))
    assert not learning._finished(run_dir, cmd, "a3c", 1000)
    (run_dir / "summary.json").write_text(json.dumps({"step": 999}))
    assert not learning._finished(run_dir, cmd, "a3c", 1000)  # interrupted: resume, not reuse
    (run_dir / "summary.json").write_text(json.dumps({"step": 1000}))
    assert learning._finished(run_dir, cmd, "a3c", 1000)


def test_figures_are_drawn_from_the_log(tmp_path: Path) -> None:
    hist = [{"step": s, "success_rate": s / 100, "mean_return": -1 + s / 100} for s in (0, 50, 100)]
    runs = [
        {
            "method": m,
            "algo": m.split("+")[-1],
            "seed": s,
            "history": hist,
            **({"per_step_reward": {"default16": [-0.5, -0.25, 0.0]}} if m == "il+a3c" else {}),
        }
        for m in ("a3c", "il+a3c")
        for s in (1, 2)
    ]
    path = tmp_path / "learning.json"
    path.write_text(
        json.dumps({"provenance": {"commit": "abc", "command": "recon bench learning"}, "runs": runs})
    )
    out = plot_all(path, tmp_path)
    assert [p.name for p in out] == [CURVES, PER_STEP]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in out)


def test_quick_bench_trains_evaluates_and_reuses_its_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from maniskill_recon.cli import main

    runs, out = tmp_path / "runs", tmp_path / "lb"
    argv = [
        "bench",
        "learning",
        "--quick",
        "--algos",
        "a3c",
        "--seeds",
        "1",
        "--total-steps",
        "200",
        "--runs-dir",
        str(runs),
        "--out-dir",
        str(out),
        "--beam-time",
        "0.2",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for method in ("method=il ", "method=a3c ", "method=il+a3c ", "method=il+a3c beam "):
        assert method in printed
    assert not out.exists()  # --quick writes no leaderboard
    summary = runs / "a3c-il-s1" / "summary.json"
    history = json.loads(summary.read_text())["history"]
    assert history[0]["step"] == 0 and history[-1]["step"] >= 200  # the curve starts at the IL policy
    stamp = summary.stat().st_mtime_ns
    assert main(argv) == 0  # finished runs and their held-out results are reused, not retrained
    assert summary.stat().st_mtime_ns == stamp
    assert (runs / "a3c-il-s1" / "heldout.json").exists()

"""The learning benchmark: held-out suites, statistics, evaluation order, run bookkeeping, figures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from maniskill_recon.assets import default_task, generalisation_task
from maniskill_recon.bench import learning, learning_methods, learning_stats
from maniskill_recon.bench import learning_suites as suites_mod
from maniskill_recon.bench.learning_plots import CURVES, GENERALISATION, PER_STEP, band, plot_all
from maniskill_recon.envs.task_sources import TaskList
from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.generators import scramble
from maniskill_recon.policies.network import SequencePolicy
from maniskill_recon.policies.rollout import evaluate_tasks, make_env


def test_heldout_suites_are_fixed_nontrivial_and_complete() -> None:
    a, b = learning.heldout_suites(per_depth=2, unseen=3), learning.heldout_suites(per_depth=2, unseen=3)
    depths = [f"-d{d}" for d in suites_mod.DEPTHS]
    assert list(a)[:8] == ["scramble16" + d for d in depths]
    assert list(a)[8:16] == ["unseen16" + d for d in depths]
    assert {"reshape16", "station16", "random8-d4", "random24-d16", "random32-d8"} <= set(a)
    for name in a:
        assert [t.initial for t in a[name]] == [t.initial for t in b[name]]  # seeded: the same every run
        assert all(t.lower_bound() > 0 for t in a[name])
    assert a["station16"][0].target == generalisation_task().target
    assert all(t.target == default_task().target for t in a["scramble16-d8"])
    assert len(a["station16"]) == 1 + len(suites_mod.DEPTHS) and len(a["reshape16"]) == 3
    assert {t.num_modules for t in a["random32-d16"]} == {32} and {
        t.num_modules for t in a["unseen16-d2"]
    } == {16}
    # unseen targets: each task its own target, with type names the default spacecraft does not use
    unseen = a["unseen16-d4"]
    assert len({t.target for t in unseen}) == len(unseen)
    assert not set(unseen[0].initial.types) & set(default_task().initial.types)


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


def _record(method: str, seed: int, ok: list[bool], targets: str = "default16") -> dict:
    res = {"success": ok, "moves": [4] * len(ok), "lb": [2] * len(ok)}
    return {
        "method": method,
        "targets": targets,
        "seed": seed,
        "train_env_steps": 100,
        "train_wall_s": 1.0,
        "steps_to_90": 50 if all(ok) else None,
        "history": [
            {"step": 0, "success_rate": 0.1, "mean_return": -2.0},
            {"step": 100, "success_rate": 0.5, "mean_return": -1.0},
        ],
        "heldout": {"reshape16": {"greedy": res}, "unseen16-d4": {"greedy": res}},
    }


def test_aggregate_pools_seeds_per_method_and_rows_have_exactly_the_columns() -> None:
    recs = [
        _record("a3c", 1, [True, False]),
        _record("a3c", 2, [True, True]),
        _record("a3c", 1, [False] * 2, "random"),
    ]
    rows, per_suite = learning_stats.aggregate(recs, ["reshape16", "unseen16-d4"])
    assert [(r["method"], r["targets"], r["seeds"]) for r in rows] == [
        ("a3c", "default16", 2),
        ("a3c", "random", 1),
    ]
    assert all(list(r) == learning_stats.COLUMNS for r in rows)  # the leaderboard schema: keys are columns
    row = rows[0]
    assert row["reshape16_success"].startswith("75.0 ± ") and row["unseen16_d2_8_success"].startswith(
        "75.0 ± "
    )
    assert row["reshape16_moves_per_lb"] == "2.000 ± 0.000"
    assert row["steps_to_90"] == "50 (1/2)"
    assert row["scr16_success"] is None and row["random32_success"] is None
    assert rows[1]["reshape16_success"] == "0.0"  # one seed: no interval
    by_suite = {(p["targets"], p["suite"]): p for p in per_suite}
    assert by_suite[("default16", "unseen16-d4")]["success"] == 75.0
    assert by_suite[("random", "reshape16")] == {
        "method": "a3c",
        "targets": "random",
        "suite": "reshape16",
        "seeds": 1,
        "success": 0.0,
        "moves_per_lb": None,
        "steps": None,
    }


def test_the_job_graph_orders_sweeps_parents_and_seeds() -> None:
    jobs = learning.build_jobs(["bc+gail+a3c", "sac"], ["default16", "random"], [1, 2])
    names = {j.name: j for j in jobs}
    assert "sac-random-s1" in names and "sac-default16-s1-lr0" in names  # SAC on random targets too
    paper = names["bc_gail_a3c-random-s2"]
    deps = sorted(d.name for d in paper.deps)
    assert deps == ["bc_gail-random-s2"] + [f"bc_gail_a3c-random-s1-lr{g}" for g in range(3)]
    sweep = names["bc_gail_a3c-random-s1-lr2"]
    assert [d.name for d in sweep.deps] == ["bc_gail-random-s1"]  # the sweep starts from the first seed
    assert [d.name for d in names["bc_gail-random-s1"].deps][0] == "bc-random-s1"
    assert names["bc_gail_a3c-default16-s1-tableI"].kind == "tableI"
    assert len(names) == len(jobs)  # every run once


def test_the_rate_is_chosen_on_validation(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    sweep = [learning.Job("a3c", "default16", 1, "sweep", g) for g in range(3)]
    scores = {
        "a3c-default16-s1-lr0": (50.0, 1.2),
        "a3c-default16-s1-lr1": (80.0, 1.5),
        "a3c-default16-s1-lr2": (80.0, 1.1),
    }
    monkeypatch.setattr(learning, "validation_score", lambda run_dir, tasks: scores[run_dir.name])
    grid, table = learning.choose_rate(sweep, tmp_path, [])
    assert grid == 2 and [r["validation_success"] for r in table] == [50.0, 80.0, 80.0]
    scores["a3c-default16-s1-lr2"] = (80.0, 1.5)
    assert learning.choose_rate(sweep, tmp_path, [])[0] == 1  # a tie goes to the lower index
    assert learning_methods.rates("a3c", 0) == {"actor_lr": 1e-5, "critic_lr": 2e-5}  # index 0 is Table I
    assert learning_methods.rates("ppo", 2) == {"learning_rate": pytest.approx(1e-3)}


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
    budget = learning_methods.BUDGETS["full"]
    job = learning.Job("bc+a3c", "default16", 1, "full")
    cmd = learning.command(job, tmp_path, {"full": 1000, "sweep": 10}, budget, 1, False)
    assert cmd[cmd.index("--init") + 1] == str(tmp_path / "bc-default16-s1" / "policy.safetensors")
    assert cmd[cmd.index("--eval-interval") + 1] == "100"
    assert cmd[cmd.index("--actor-lr") + 1] == "0.0001" and cmd[cmd.index("--critic-lr") + 1] == "0.0002"
    run_dir = tmp_path / job.name
    run_dir.mkdir()
    other = learning.command(job, tmp_path, {"full": 9, "sweep": 10}, budget, 1, False)
    (run_dir / "bench.json").write_text(json.dumps({"command": other}))
    with pytest.raises(ReconError, match="trained with other settings"):
        learning._finished(run_dir, cmd, 1000, False)
    (run_dir / "bench.json").write_text(json.dumps({"command": cmd}))
    assert not learning._finished(run_dir, cmd, 1000, False)
    (run_dir / "summary.json").write_text(json.dumps({"step": 999}))
    assert not learning._finished(run_dir, cmd, 1000, False)  # interrupted: resume, not reuse
    (run_dir / "summary.json").write_text(json.dumps({"step": 1000}))
    assert learning._finished(run_dir, cmd, 1000, False)


def test_figures_are_drawn_from_the_log(tmp_path: Path) -> None:
    runs = []
    for m in ("a3c", "bc+gail+a3c"):
        for seed in (1, 2):
            r = _record(m, seed, [True, seed == 1])
            r["heldout"] = {
                **{f"unseen16-d{d}": {"greedy": {"success": [d < 8]}} for d in suites_mod.DEPTHS},
                **{
                    f"random{n}-d{d}": {"greedy": {"success": [n < 24]}}
                    for n in (8, 24, 32)
                    for d in (4, 8, 16)
                },
            }
            if m == "bc+gail+a3c":
                r["per_step_reward"] = {"default16": [-0.5, -0.25, 0.0]}
            runs.append(r)
    path = tmp_path / "learning.json"
    path.write_text(
        json.dumps({"provenance": {"commit": "abc", "command": "recon bench learning"}, "runs": runs})
    )
    out = plot_all(path, tmp_path)
    assert [p.name for p in out] == [CURVES, GENERALISATION, PER_STEP]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in out)


def test_the_band_is_the_95_percent_t_interval() -> None:
    mean, lo, hi = band([[0.0, 10.0], [2.0, 10.0], [4.0, None]])
    assert mean.tolist() == [2.0, 10.0]
    half = learning_stats.mean_ci([0.0, 2.0, 4.0])[1]
    assert hi[0] - mean[0] == pytest.approx(half) and mean[0] - lo[0] == pytest.approx(half)
    assert lo[1] == hi[1] == 10.0  # no spread between the two seeds that have the point


def test_quick_bench_trains_evaluates_and_reuses_its_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from maniskill_recon.cli import main

    runs, out = tmp_path / "runs", tmp_path / "lb"
    argv = [
        "bench",
        "learning",
        "--quick",
        "--methods",
        "bc,bc+a3c",
        "--targets",
        "default16",
        "--seeds",
        "1",
    ]
    argv += ["--runs-dir", str(runs), "--out-dir", str(out), "--beam-time", "0.2"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for method in ("method=bc ", "method=bc+a3c "):
        assert method in printed
    assert not out.exists()  # --quick writes no leaderboard
    assert sorted(p.name for p in runs.iterdir()) == ["bc-default16-s1"] + [
        f"bc_a3c-default16-s1{t}" for t in ("", "-lr0", "-lr1", "-lr2")
    ]
    full = runs / "bc_a3c-default16-s1"
    summary = full / "summary.json"
    history = json.loads(summary.read_text())["history"]
    assert history[0]["step"] == 0 and history[-1]["step"] >= 200  # the curve starts at the BC policy
    chosen = json.loads((full / "bench.json").read_text())["rate"]
    assert chosen in (0, 1, 2)
    record = json.loads((full / "policy.json").read_text())["extra"]["training"]
    assert [s["algo"] for s in record] == ["bc", "a3c"]
    assert record[1]["rates"] == learning_methods.rates("a3c", chosen)
    stamp = summary.stat().st_mtime_ns
    assert main(argv) == 0  # finished runs and their held-out results are reused, not retrained
    assert summary.stat().st_mtime_ns == stamp
    assert (full / "heldout.json").exists() and (
        runs / "bc_a3c-default16-s1-lr0" / "validation.json"
    ).exists()


def test_the_beam_row_falls_back_on_the_shorter_greedy_plan() -> None:
    """As the planner il_a3c_beam: a task counts as solved by the beam row when the beam or the greedy
    roll-out solved it, with the shorter plan's moves; a task neither solved stays unsolved."""
    beam = {"success": [True, False, True, False], "moves": [6, 0, 4, 0], "lb": [2] * 4}
    greedy = {"success": [True, True, True, False], "moves": [8, 5, 3, 9], "lb": [2] * 4}
    ok, moves = learning_stats.with_greedy_fallback(beam, greedy)
    assert ok == [True, True, True, False] and moves == [6, 5, 3, 0]
    result = {"unseen16-d4": {"beam": beam, "greedy": greedy}}
    metrics = learning_stats.suite_metrics(result, ["unseen16-d4"], "beam")
    assert metrics["success"] == 75.0 and metrics["moves_per_lb"] == (3 + 2.5 + 1.5) / 3
    assert learning_stats.suite_metrics(result, ["unseen16-d4"], "greedy")["success"] == 75.0
    beam_only = {"unseen16-d4": {"beam": beam, "greedy": {**greedy, "success": [False] * 4}}}
    assert learning_stats.suite_metrics(beam_only, ["unseen16-d4"], "beam")["success"] == 50.0

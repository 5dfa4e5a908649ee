"""Which changed tracked files make a benchmark's provenance say ``+dirty``."""

from __future__ import annotations

from maniskill_recon.bench.provenance import dirty_paths, is_output


def test_an_earlier_table_in_the_same_checkout_is_not_dirt() -> None:
    status = (
        " M leaderboard/arm_planning.md\n"
        " M leaderboard/arm_planning_tasks.json\n"
        " M leaderboard/figures/fig12_sequence.png\n"
    )
    assert dirty_paths(status) == []


def test_code_and_the_demos_cached_plan_are_dirt() -> None:
    status = (
        " M leaderboard/execution.md\n"
        " M maniskill_recon/motion/trajectory.py\n"
        "M  leaderboard/videos/default16.arm_aware.plan.json\n"
    )
    assert dirty_paths(status) == [
        "maniskill_recon/motion/trajectory.py",
        "leaderboard/videos/default16.arm_aware.plan.json",
    ]
    assert not is_output("leaderboard/videos/default16.arm_aware.plan.json")
    assert is_output("leaderboard/videos/default16.mp4")


def test_a_rename_counts_by_both_names() -> None:
    assert dirty_paths("R  maniskill_recon/a.py -> leaderboard/a.md\n") == ["maniskill_recon/a.py"]
    assert dirty_paths('R  leaderboard/x.md -> "tests/odd name.py"\n') == ["tests/odd name.py"]

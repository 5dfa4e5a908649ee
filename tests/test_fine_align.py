"""The fine alignment of a carried module that its scripted dock left out of tolerance
(:mod:`maniskill_recon.sim.fine_align`): driven by the arm's own estimate (encoders, latch, where it
left the module), never by the simulation's pose of the module."""

from __future__ import annotations

import numpy as np
import pytest

#: default16's first carry (the best plan's first move), given to skip the planner
FIRST_MOVE = dict(module=1, onto=0, face=3, faces=("+x", "+y", "-x", "-y", "+z", "-z"))
#: How far the module starts from its lattice pose, deeper along its grasp face's normal: what
#: the latch's standoff, carry after carry, leaves a module with (module 8 of unseen16-d8-s0-4
#: starts its seventh carry 1.9 mm deep and ends it 2.2 mm off).
SHIFT_M = 2.3e-3


def _carry() -> tuple:
    from maniskill_recon.assets import default_task
    from maniskill_recon.model import Move
    from maniskill_recon.motion.handling import pose_matrix
    from maniskill_recon.motion.oracle import ORACLE

    task = default_task()
    setup = ORACLE.plan(task.initial, Move(**FIRST_MOVE))
    n = setup.module_index
    lattice = pose_matrix(task.initial.cells[n], task.initial.orientations[n])
    shifted = lattice.copy()
    shifted[:3, 3] -= SHIFT_M * setup.grasp_frames[setup.roll][:3, 2]
    return task, setup, lattice, shifted


def test_the_estimate_and_the_correction_are_exact_kinematics() -> None:
    """What the arm estimates from its joints round-trips, and the correction's last posture puts
    the estimated module on its goal (a translation of the dock the 5-DOF arm reaches exactly),
    leaving from the measured joints and ending at rest."""
    from maniskill_recon.kinematics import fk
    from maniskill_recon.sim.fine_align import (
        ALIGN_S,
        HOLD_STEPS,
        correction_targets,
        estimated_pose,
        latched_in_foot,
        pose_error,
    )

    _, setup, lattice, shifted = _carry()
    base, q_grasp, q_dock = setup.base_pose, setup.path.q_key[0], setup.path.q_key[-1]
    in_foot = latched_in_foot(base, q_grasp, shifted)
    np.testing.assert_allclose(estimated_pose(base, q_grasp, in_foot), shifted, atol=1e-12)
    at_dock = estimated_pose(base, q_dock, in_foot)
    pos, angle = pose_error(at_dock, setup.goal_pose)
    assert pos == pytest.approx(SHIFT_M, abs=1e-6) and angle < 1e-6  # the offset rides along
    dt = 0.05
    rows = correction_targets(base, q_dock, in_foot, setup.goal_pose, dt)
    assert rows.shape == (round(ALIGN_S / dt) + HOLD_STEPS, 10)
    assert np.abs(rows[0, :5] - q_dock).max() < 1e-3  # one control step out of the measured joints
    np.testing.assert_array_equal(rows[-HOLD_STEPS:, 5:], 0.0)  # held at rest
    end = base @ fk(rows[-1, :5]) @ in_foot
    pos, angle = pose_error(end, setup.goal_pose)
    assert pos < 1e-6 and angle < 1e-6
    with pytest.raises(AssertionError):  # the correction is not a no-op
        np.testing.assert_allclose(rows[-1, :5], q_dock, atol=1e-4)


def test_a_carry_on_lattice_docks_untouched_and_an_offset_one_misses_without_the_correction() -> None:
    """The positive control: the module starting 2.3 mm deep on its grasp normal ends beyond the
    2 mm tolerance without the fine alignment; a module on its lattice pose docks in its script,
    where the alignment never acts."""
    from maniskill_recon.sim.episodes import run_carry

    task, setup, lattice, shifted = _carry()
    n = setup.module_index
    plain = run_carry(task, task.initial, setup)
    assert plain["docked"] and plain["dock_pos_error_mm"] < 0.5 and "fine_alignment" not in plain
    # the arm's estimate of where it left the module: its encoders and its latch, within 0.02 mm
    assert np.linalg.norm(plain["estimated_pose"][:3, 3] - plain["poses"][n][:3, 3]) < 2e-5
    off = run_carry(
        task, task.initial, setup, poses={setup.move.module: shifted}, believed=shifted, align=False
    )
    assert not off["docked"] and off["unexpected_contact_steps"] == 0
    assert off["module_pos_error_m"] > SHIFT_M > 2e-3  # the offset and the latch's standoff
    assert "fine_alignment" not in off


def test_the_correction_docks_an_offset_module_from_the_arms_estimate_only() -> None:
    """With the arm's estimate of where it left the module, one correction docks it well inside
    the tolerance; with a wrong estimate (the lattice pose: what the arm would believe had it not
    kept track) the same correction leaves it out: the simulation's pose is never used."""
    from maniskill_recon.sim.episodes import run_carry

    task, setup, lattice, shifted = _carry()
    n = setup.module_index
    fixed = run_carry(task, task.initial, setup, poses={setup.move.module: shifted}, believed=shifted)
    assert fixed["docked"] and fixed["unexpected_contact_steps"] == 0
    assert fixed["dock_pos_error_mm"] < 0.5 and fixed["dock_angle_error_deg"] < 0.05
    (step,) = fixed["fine_alignment"]
    assert step["estimated_pos_error_mm"] > 2.0
    assert abs(step["estimated_pos_error_mm"] - 1e3 * SHIFT_M) < 0.6  # the offset and the standoff
    assert np.linalg.norm(fixed["poses"][n][:3, 3] - fixed["estimated_pose"][:3, 3]) < 5e-5
    wrong = run_carry(task, task.initial, setup, poses={setup.move.module: shifted}, believed=lattice)
    assert not wrong["docked"] and wrong["fine_alignment"]
    assert wrong["fine_alignment"][0]["estimated_pos_error_mm"] < 1.0  # it sees only the standoff
    assert wrong["module_pos_error_m"] > 2e-3
    # the estimate is off by exactly what the arm did not know
    miss = wrong["estimated_pose"][:3, 3] - wrong["poses"][n][:3, 3]
    assert np.linalg.norm(miss) == pytest.approx(SHIFT_M, abs=5e-5)

"""Play a reconfiguration plan in SAPIEN: walk, grasp, carry, dock, release, move after move.

The carries are always simulated; the walks are simulated with the default
``walking="physical"`` and only planned (not played in physics) with ``"kinematic"``
(``report["walking"]`` says which):

* **Carries.** Each move runs in its own ``SpacecraftHandling-v1`` episode built on the current
  configuration, rooted at the base face chosen by
  :func:`~maniskill_recon.motion.feasibility.executable`: PhysX simulates the arm under
  ``pd_joint_pos_vel`` control tracking the scripted handling trajectory (approach, latch,
  retreat, swing, dock) and carrying the module, a dynamic body held by a spring latch; the env
  latches and releases it. Joint tracking, foot_b's distance from its planned path, every contact
  by class (:mod:`maniskill_recon.contacts`) and the docking error before the release are measured
  in the simulation. A move fails on any unexpected contact, on a path deviation beyond the
  planner's 1 cm clearance (:data:`~maniskill_recon.sim.tracking.PATH_TOL_MM`), or when the
  module does not dock. A carry whose script ends without the dock is first fine-aligned
  (:mod:`maniskill_recon.sim.fine_align`) on the arm's own estimate of the module (its encoders at
  the latch and where it left the module: the report's ``fine_alignment``); a carry that docks in
  its script is untouched.
* **Walking** (physical mode). Between carries the arm walks along the surface map's A* footholds
  (:mod:`maniskill_recon.motion.swing_plan` plans each swing: lift, quintic swing, lower, free of the arm
  model's collisions with the structure and itself; a step with no such swing is detoured around,
  and when no detour helps the run stops before the arm moves). Every swing is one
  ``SpacecraftWalkStep-v1`` episode rooted at the foot that stands, PD-tracking the swing; a foot
  that ends more than 2 mm / 0.5 deg off its foothold stops the run. Then the role swap: the next
  episode is rooted at the foot that just docked (the same URDF: walker5 is symmetric), at the joint
  vector :func:`~maniskill_recon.motion.walking.reroot` gives. A last swing brings the free foot to
  the carry's start pose.
* **One continuous state.** Every episode starts from the measured end state of the one before:
  the joints and joint rates (carried through a role swap as the same relative motion), the root
  where the foot that stands really is (the swap happens where foot_b landed, a few micrometres
  off the face; the next steps and the carry are planned from there, by the nearest poses the
  5-DOF arm reaches: :meth:`~maniskill_recon.motion.handling.HandlingSetup.rebased`), and every
  module where its carry docked it. Nothing is re-placed on its lattice pose between episodes;
  ``base_offset_mm`` / ``base_offset_deg`` give how far each carry's root was off its face. With
  ``walking="kinematic"`` the walks are not simulated: each carry then starts at rest at its
  planned start, on its face (the modules still stay where they docked).

* **Free-floating spacecraft** (``bus="free"``). The structure is one free rigid body, the root
  of the arm's articulation (:mod:`maniskill_recon.sim.bus`); every episode runs in the bus frame
  and starts with the bus moving as the last one left it; errors are measured in its frame; each
  move reports the bus drift and rotation and the momentum check.

The arm starts on the first move's base face at that carry's start pose. A move that the arm
cannot do (illegal, or not executable from a walkable base) stops the run before anything moves,
with its reason; the modules stay exactly where they were. A carry that does not dock in the
simulation also stops the run (the other modules are untouched; the carried one is reported where
the simulation left it). The report JSON is written atomically.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import tempfile
import threading
import time
from functools import partial
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import maniskill_recon.sim  # noqa: F401  (registers walker5 and the two task envs)
from maniskill_recon import contacts
from maniskill_recon.model import Plan, Task
from maniskill_recon.model.files import write_json_atomic
from maniskill_recon.motion.feasibility import executable
from maniskill_recon.motion.handling import HandlingSetup, L, pose_matrix
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.motion.surface_map import SurfaceMap
from maniskill_recon.motion.swing_plan import WalkError
from maniskill_recon.motion.walking import ArmState, new_stats, walk
from maniskill_recon.render.recorder import Recorder, save_samples
from maniskill_recon.render.video import MAX_SECONDS, write_video
from maniskill_recon.sim.bus import BusTracker
from maniskill_recon.sim.carry_start import FINISH_OPTIONS, reaches_a_carry, to_carry_start
from maniskill_recon.sim.episodes import Perturbation, run_carry, swing_runner
from maniskill_recon.sim.execute_report import bus_totals, final_errors, spread, summarise_walk
from maniskill_recon.sim.scene_gc import frozen_between_scenes
from maniskill_recon.sim.tracking import motion_error


class _TimeLimit(BaseException):
    """Raised by the alarm of ``execute_plan(time_limit=...)`` inside a move. Not an ``Exception``:
    the alarm fires wherever the move is, and library code that turns any ``Exception`` into its
    own error (numpy's ``norm`` does, for its ``axis`` argument) would hide it."""


def _raise_time_limit(signum: int, frame: Any) -> None:
    raise _TimeLimit


def execute_plan(
    task: Task,
    plan: Plan,
    video: str | os.PathLike[str] | None = None,
    report: str | os.PathLike[str] | None = None,
    walking: str = "physical",
    seed: int = 0,
    init_noise: float = 0.0,
    time_limit: float | None = None,
    progress: bool = False,
    bus: str = "fixed",
    video_seconds: float = MAX_SECONDS,
    recorder: Recorder | None = None,
) -> dict[str, Any]:
    """Execute ``plan`` move by move (see the module docstring) and return the report dict.

    ``init_noise`` (rad, default 0): Gaussian noise on the joints at the start of every episode
    (carries and swings), drawn per episode from ``seed``: what the robustness table measures.

    ``report["success"]``: every move executed and every target module within 2 mm and 0.5 deg of
    its lattice pose. On the first failing move the run stops: ``failed_move``/``reason`` say which
    and why, ``moves[-1]`` holds it. ``video``: an mp4 of what is simulated (optional), drawn
    after the run from the states recorded during it (:mod:`maniskill_recon.render.video`: one
    fixed camera, at most ``video_seconds`` of playback); ``report["video"]`` describes it, and
    the recorded states are kept beside it (``.states.npz``: ``recon figures --states``).
    ``recorder``: where those states go (a video needs none given; the figures pass their own).
    ``walking="physical"`` (the default) simulates every swing; ``"kinematic"`` plans the walks but
    does not simulate them (the carries always are). The report says which.

    ``time_limit`` (wall seconds): the run stops there, in a move or before one, with that
    reason; Ctrl-C stops the run too: either way the report and the video are written up to
    there (``report["interrupted"]`` for Ctrl-C; a Ctrl-C while the video renders closes it with
    the frames done, ``report["video"]["complete"]`` False). ``progress``: progress bars over the
    moves and the video's frames.

    ``bus="free"``: the structure floats free (:mod:`maniskill_recon.sim.bus`); every error is
    measured in its frame, and each move reports how far it moved the bus (``bus_drift_mm`` of
    the structure's centroid, ``bus_rotation_deg``) and the worst momentum drift of its episodes
    (``momentum_ratio``: over the arm's peak link momentum; ``body_momentum_ratio``: over the
    peak momentum of any one body but the bus, a carried module's); ``report["bus"]`` has the totals.
    It needs ``walking="physical"`` (the bus moves while the arm walks).
    """
    if walking not in ("physical", "kinematic"):
        raise ValueError(f"walking must be 'physical' or 'kinematic', not {walking!r}")
    if bus not in ("fixed", "free"):
        raise ValueError(f"bus must be 'fixed' or 'free', not {bus!r}")
    if bus == "free" and walking != "physical":
        raise ValueError("bus='free' needs walking='physical': the spacecraft moves while the arm walks")
    # ManiSkill runs a full gc.collect() twice per env; freezing what lives between scenes
    # (planner caches, the task) keeps those collections from walking it again every episode
    with frozen_between_scenes():
        return _execute_plan(
            task,
            plan,
            video,
            report,
            walking == "physical",
            Perturbation(seed, init_noise),
            time_limit,
            progress,
            BusTracker(bus, centroid=np.asarray(task.initial.cells, dtype=float).mean(axis=0) * L),
            video_seconds,
            recorder,
        )


def _execute_plan(
    task: Task,
    plan: Plan,
    video: str | os.PathLike[str] | None,
    report: str | os.PathLike[str] | None,
    physical: bool,
    perturb: Perturbation,
    time_limit: float | None = None,
    progress: bool = False,
    tracker: BusTracker | None = None,
    video_seconds: float = MAX_SECONDS,
    recorder: Recorder | None = None,
) -> dict[str, Any]:
    tracker = tracker or BusTracker()
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg_"))  # SAPIEN wants one
    config = task.initial
    poses = {
        mid: pose_matrix(c, o)
        for mid, c, o in zip(config.ids, config.cells, config.orientations, strict=True)
    }
    # where the arm believes each module is: its lattice pose until the arm carries it, then the
    # arm's own estimate where it released it (encoders and latch: sim.fine_align), never `poses`
    believed = dict(poses)
    if recorder is None and video is not None:
        recorder = Recorder(task)
    base: int | None = None
    state: ArmState | None = None  # the arm as the last episode left it (None: not yet placed)
    moves: list[dict[str, Any]] = []
    first_episode: dict[int, int] = {}  # move -> index of its first episode in tracker.history
    failed: tuple[int, str] | None = None
    wall0 = time.perf_counter()
    bar = tqdm(total=len(plan.moves), desc=f"execute {task.name}", unit="move", disable=not progress)
    # the limit also stops a move in progress (a walk whose planning takes minutes), from the main
    # thread only (where signals are delivered)
    alarm = (
        time_limit is not None and time_limit > 0 and threading.current_thread() is threading.main_thread()
    )
    if alarm:
        previous = signal.signal(signal.SIGALRM, _raise_time_limit)
        signal.setitimer(signal.ITIMER_REAL, float(time_limit))
    try:
        for n, move in enumerate(plan.moves):
            t0 = time.perf_counter()
            row: dict[str, Any] = dict(index=n, move=move.to_dict(), success=False)
            first_episode[n] = len(tracker.history)
            moves.append(row)
            if time_limit is not None and time.perf_counter() - wall0 > time_limit:
                failed = (n, f"time limit: {time_limit:g} s reached before move {n}")
                row["reason"] = failed[1]
                break
            bar.set_postfix_str(f"move {n + 1}: planning")
            smap = SurfaceMap.build(config) if base is not None else None
            ok, reason, det = executable(config, move, base, smap)
            if not ok:
                failed, row["reason"] = (n, reason), reason
                break
            setup: HandlingSetup = det["setup"]
            row.update(base=list(setup.base), grasp_face=setup.grasp_face, roll=setup.roll)
            walk_stats = new_stats(det["walk"])
            if recorder is not None:
                recorder.start_move(n, len(plan.moves), config, move, carries_done=n)
            start_state = None  # kinematic walking: the carry starts at rest at its planned start
            if state is not None and smap is not None:
                bar.set_postfix_str(f"move {n + 1}: walking")
                run = swing_runner(task, config, recorder, perturb, poses, tracker) if physical else None
                carries = list(islice(ORACLE.setups(config, move, setup.base), FINISH_OPTIONS))
                finish = partial(reaches_a_carry, carries, np.asarray(config.cells, dtype=float) * L)
                try:
                    state, walk_stats = walk(config, smap, det["walk"], state, run, finish=finish)
                    setup, start_state = to_carry_start(
                        config, move, setup, state, run, walk_stats, row, smap, det["base_node"]
                    )
                except WalkError as err:
                    failed, row["reason"] = (n, f"walking: {err}"), f"walking: {err}"
                    summarise_walk(walk_stats)
                    row["walk"] = walk_stats
                    break
            summarise_walk(walk_stats)
            row["walk"] = walk_stats
            bar.set_postfix_str(f"move {n + 1}: carrying")
            res = run_carry(
                task, config, setup, recorder, perturb, start_state, poses, tracker, believed[move.module]
            )
            hidden = ("poses", "q_end", "qd_end", "docked", "estimated_pose")
            row.update({k: v for k, v in res.items() if k not in hidden})
            row["wall_time_s"] = time.perf_counter() - t0
            for mid, T in zip(config.ids, res["poses"], strict=True):
                poses[mid] = T
            why = motion_error(res)
            if why is not None:
                failed, row["reason"] = (n, why), why
                break
            if not res["docked"]:
                reason = (
                    f"module {move.module} not docked: {res['module_pos_error_m'] * 1e3:.2f} mm, "
                    f"{res['module_angle_error_deg']:.2f} deg from its target"
                )
                failed, row["reason"] = (n, reason), reason
                break
            row.update(success=True, reason="ok")
            if res["estimated_pose"] is not None:
                believed[move.module] = res["estimated_pose"]
            if recorder is not None:
                recorder.end(carried=True)
            bar.update()
            config, base = config.apply(move), det["base_node"]
            measured = state is not None and state.measured  # the root a walk left a hair off its face
            state = ArmState(setup.base_pose, res["q_end"], res["qd_end"], measured)
    except KeyboardInterrupt:  # keep what was measured: the report and the video up to here
        n = len(moves) - 1
        failed = (max(n, 0), f"interrupted during move {n}")
        if moves:
            moves[-1]["reason"] = failed[1]
    except _TimeLimit:
        n = len(moves) - 1
        failed = (max(n, 0), f"time limit: {time_limit:g} s reached during move {n}")
        if moves:
            moves[-1]["reason"] = failed[1]
    finally:
        bar.close()
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    if tracker.free:  # each move's bus motion over its episodes
        bounds = [first_episode[m["index"]] for m in moves] + [len(tracker.history)]
        for m, a, b in zip(moves, bounds[:-1], bounds[1:], strict=True):
            m.update(tracker.summary(a, b))
    final = final_errors(task, config, poses)
    walks = [m["walk"] for m in moves if "walk" in m]
    carry_time = sum(m.get("sim_time_s", 0.0) for m in moves)
    sim_time = carry_time + sum(w["sim_time_s"] for w in walks)
    wall = time.perf_counter() - wall0
    out: dict[str, Any] = dict(
        format="recon-execution/1",
        task=task.name,
        walking="physical" if physical else "kinematic",
        seed=perturb.seed,
        init_noise_rad=perturb.init_noise,
        success=failed is None and final["within_tolerance"],
        moves_total=len(plan.moves),
        moves_done=sum(m["success"] for m in moves),
        failed_move=None if failed is None else failed[0],
        reason=None if failed is None else failed[1],
        interrupted=failed is not None and failed[1].startswith("interrupted"),
        moves=moves,
        final=final,
        bus=bus_totals(tracker),
        totals=dict(
            sim_time_s=sim_time,
            carry_sim_time_s=carry_time,
            wall_time_s=wall,
            sim_to_wall=sim_time / wall if wall > 0 else None,
            walking_steps=sum(w["steps"] for w in walks),
            # carries that needed the closed-loop fine alignment after their script (sim.fine_align)
            fine_aligned_moves=sum("fine_alignment" in m for m in moves),
            walking_time_s=sum(w["sim_time_s"] for w in walks),
            walking_contact_steps=sum(w["unexpected_contact_steps"] for w in walks),
            carry_contact_steps=sum(m.get("unexpected_contact_steps", 0) for m in moves),
            contacts=contacts.merge(
                [m["contacts"] for m in moves if "contacts" in m] + [w["contacts"] for w in walks]
            ),
            max_path_deviation_mm=max(
                [m.get("max_path_deviation_mm", 0.0) for m in moves]
                + [w.get("max_path_deviation_mm", 0.0) for w in walks],
                default=0.0,
            ),
            dock_pos_error_mm=spread([m["dock_pos_error_mm"] for m in moves if m.get("success")]),
            dock_angle_error_deg=spread([m["dock_angle_error_deg"] for m in moves if m.get("success")]),
            walking_collision_samples=sum(w["collision_samples"] for w in walks),
            walking_self_collision_samples=sum(w["self_collision_samples"] for w in walks),
            walking_max_tracking_error_rad=max((w["max_tracking_error_rad"] for w in walks), default=0.0),
            walking_max_foot_error_mm=max((w["max_foot_error_mm"] for w in walks), default=0.0),
        ),
    )
    if recorder is not None:
        recorder.finish()
    if video is not None and recorder is not None and recorder.samples:
        # the states first: a video stopped while it renders can be rendered again from them
        states = Path(video).with_suffix(".states.npz")
        save_samples(states, task, recorder.samples)
        info = write_video(video, recorder, out["walking"], max_seconds=video_seconds, progress=progress)
        out["video"] = dict(dataclasses.asdict(info), states=str(states))
    if report is not None:
        write_json_atomic(report, out)
    return out

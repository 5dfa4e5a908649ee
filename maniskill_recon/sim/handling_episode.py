"""The episodes of ``SpacecraftHandling-v1``: a carry drawn per reset, or one fixed carry.

An episode is ``(task, setup)``: the structure and the :class:`HandlingSetup` the memoised oracle
solved for one move (where the arm stands, which face of the module it grasps, the joint path).
A randomised env draws it per reset from its episode seed
(:class:`~maniskill_recon.sim.randomization.HandlingSampler`, through
:meth:`~maniskill_recon.sim.episode_mixin.EpisodeMixin.reset`); a fixed env (what the plan
executor builds) is given it once and runs it at every reset. Its scripted solution is the setup's
handling path (:meth:`HandlingEpisode.scripted_actions`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from maniskill_recon.model import Move, Task
from maniskill_recon.motion.handling import HandlingSetup
from maniskill_recon.motion.oracle import ORACLE
from maniskill_recon.sim.task_setup import best_first_move, resolve_task


class HandlingEpisode:
    """Mixin of :class:`~maniskill_recon.sim.handling_env.SpacecraftHandlingEnv`: its episodes
    (the hooks :class:`~maniskill_recon.sim.episode_mixin.EpisodeMixin` calls) and their
    scripted solutions."""

    CONTROL_FREQ: int
    sampler: Any
    task: Task
    base_pose: np.ndarray
    carried_index: int | None
    held: np.ndarray | None
    free_bus: bool
    control_mode: str
    _episodes: dict[int, Any]
    _explicit_qpos: np.ndarray | None
    _scene_setup: HandlingSetup

    def _fixed_setup(
        self,
        task: Any,
        move: Move | dict | None,
        base_face: tuple[int, int] | None,
        base_pose: np.ndarray | None,
        setup: HandlingSetup | None,
        held: np.ndarray | None,
        bus: str,
    ) -> None:
        """The one episode of a fixed env (every reset the same)."""
        self.task = resolve_task(task)
        if setup is not None:  # a carry chosen by the caller (one of ORACLE.setups)
            move = setup.move
        elif move is None:
            move = best_first_move(self.task)
        elif isinstance(move, dict):
            move = Move.from_dict(move)
        chosen = ORACLE.plan(self.task.initial, move, base_face) if setup is None else setup
        if base_pose is not None:  # foot_a where a walk really left it, a hair off the face
            chosen = chosen.rebased(base_pose)
        if bus == "free":  # the carry starts latched: the module welded to foot_b (ideally, by default)
            self.held = chosen.module_in_foot[chosen.roll] if held is None else np.asarray(held, dtype=float)
        self._use_scene_episode((self.task, chosen))

    def _draw(self, rng: np.random.Generator, scene: Any) -> tuple[Task, HandlingSetup]:
        if scene is None:
            return self.sampler.sample(rng)
        return self.sampler.sample(rng, task=scene[0], module=scene[1].move.module)

    def _scene_key(self, episode: tuple[Task, HandlingSetup]) -> Any:
        task, setup = episode
        return task.initial, setup.module_index

    def _use_scene_episode(self, episode: tuple[Task, HandlingSetup]) -> None:
        self.task, setup = episode
        self._scene_setup = setup
        self.base_pose, self.carried_index = setup.base_pose, setup.module_index

    def _setup_of(self, env: int) -> HandlingSetup:
        """The carry env ``env`` runs now (the scene's own one before any reset drew one)."""
        return self._episodes.get(env, (None, self._scene_setup))[1]

    @property
    def setup(self) -> HandlingSetup:
        """The carry env 0 runs now (its scripted solution: :meth:`scripted_actions`)."""
        return self._setup_of(0)

    def _start_qpos(self, setup: HandlingSetup) -> np.ndarray:
        if self._explicit_qpos is not None:
            return self._explicit_qpos
        return setup.path.q_key[0] if self.free_bus else setup.init_qpos

    @property
    def init_qpos(self) -> np.ndarray:
        """Env 0's start posture (before the noise)."""
        return self._start_qpos(self.setup)

    def scripted_actions(self, env: int = 0) -> np.ndarray:
        """The scripted solution of env ``env``'s episode, one action a row, for the control mode
        (``pd_joint_pos`` targets, ``pd_joint_pos_vel`` targets and velocities; the closest
        tracking is ``pd_joint_pos_vel``)."""
        setup = self._setup_of(env)
        mode = self.control_mode
        if mode not in ("pd_joint_pos", "pd_joint_pos_vel"):
            raise ValueError(f"the scripted solution is given in pd_joint_pos(_vel), not {mode!r}")
        return setup.joint_targets(1.0 / self.CONTROL_FREQ, velocities=mode == "pd_joint_pos_vel").astype(
            np.float32
        )

"""What the ManiSkill tasks add to ``BaseEnv`` for randomised episodes, replay and flat states.

* :attr:`EpisodeMixin.spec`: gymnasium's spec with the id ``maniskill_recon:<id>``, which is what
  ``RecordEpisode`` stores: ManiSkill's ``replay_trajectory``, in a fresh process that imports only
  ManiSkill, then imports this package when it makes the env from the recorded id. A ``task``
  given as a ``Task`` is stored as its recon-task/1 mapping (JSON; the env takes it back).
* :meth:`EpisodeMixin.reset`: with a sampler, each reset env first draws its episode from its
  episode seed, and a full reset whose scene differs reconfigures.
* :meth:`EpisodeMixin._unflatten`: a flat ``get_state()`` vector as a state dict, task state
  included (ManiSkill's ``set_state`` reads only the bodies).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from mani_skill.utils import common

from maniskill_recon.model import Task
from maniskill_recon.model.files import task_to_dict
from maniskill_recon.registration import MODULE_PREFIX


def _jsonable_task(spec: Any) -> Any:
    """A task spec with every :class:`~maniskill_recon.model.Task` in it as its recon-task/1
    mapping (which the spec also accepts): what ``RecordEpisode`` can store."""
    if isinstance(spec, Task):
        return task_to_dict(spec)
    if isinstance(spec, (list, tuple)):
        return [_jsonable_task(t) for t in spec]
    return spec


class EpisodeMixin:
    """Mixin of :class:`~maniskill_recon.sim.structure_env.SpacecraftStructureEnv` (before
    ``BaseEnv`` in its bases)."""

    num_envs: int
    _episodes: dict[int, Any]
    _scene_episode: Any

    # -- gymnasium spec -------------------------------------------------------------------------
    @property
    def spec(self) -> Any:
        """gymnasium's spec of this env, its id as ``maniskill_recon:<id>``: what a recorded
        trajectory stores, so that a fresh process (ManiSkill's ``replay_trajectory``) imports
        this package when it makes the env from the id alone."""
        return self.__dict__.get("_spec")

    @spec.setter
    def spec(self, value: Any) -> None:
        if value is not None:
            changes: dict[str, Any] = {}
            if ":" not in value.id:
                changes["id"] = f"{MODULE_PREFIX}:{value.id}"
            if "task" in (value.kwargs or {}):  # a Task object as its recon-task/1 mapping
                changes["kwargs"] = {**value.kwargs, "task": _jsonable_task(value.kwargs["task"])}
            value = dataclasses.replace(value, **changes)
        self.__dict__["_spec"] = value

    # -- randomised episodes ----------------------------------------------------------------------
    #: The sampler of randomised episodes (:mod:`maniskill_recon.sim.randomization`), or None
    #: for a fixed episode (every reset the same, as the plan executor builds them).
    sampler: Any = None

    def _draw(self, rng: np.random.Generator, scene: Any) -> Any:
        """One episode drawn with ``rng``; with ``scene`` one that fits the loaded scene."""
        raise NotImplementedError

    def _scene_key(self, episode: Any) -> Any:
        """What of an episode the loaded scene depends on (a change means a reconfiguration)."""
        raise NotImplementedError

    def _use_scene_episode(self, episode: Any) -> None:
        """Make ``episode`` the one the scene is (re)built for."""
        raise NotImplementedError

    def episode(self, env: int = 0) -> Any:
        """The episode env ``env`` runs now (what the sampler drew at its last reset)."""
        return self._episodes[env]

    def reset(self, seed: Any = None, options: dict | None = None) -> Any:
        """ManiSkill's reset; with a sampler, each reset env first draws its episode from its
        episode seed (an unseeded reset draws the seed from the main RNG, as ManiSkill does, and
        passes it on: the recorded episode seed rebuilds the episode). A full reset whose
        structure or carried module differs from the loaded scene's reconfigures; a partial
        reset (``options["env_idx"]``) draws episodes that fit the loaded scene."""
        options = dict(options or {})
        if self.sampler is None or "reset_to_env_states" in options:
            return super().reset(seed=seed, options=options)
        n = self.num_envs
        idx = [int(i) for i in options["env_idx"]] if "env_idx" in options else list(range(n))
        full = len(idx) == n
        if seed is None:
            main = getattr(self, "_batched_main_rng", None)
            if main is not None and getattr(self, "_main_seed", None) is not None:
                seeds = [int(s) for s in np.asarray(main[np.asarray(idx)].randint(2**31)).reshape(-1)]
            else:
                seeds = np.random.RandomState().randint(2**31, size=len(idx)).tolist()
        else:
            seeds = [int(s) for s in (seed if np.iterable(seed) else [seed])]
            if len(seeds) == 1 and len(idx) > 1:  # ManiSkill's expansion of one seed
                seeds += np.random.RandomState(seeds[0]).randint(2**31, size=len(idx) - 1).tolist()
        scene = self._scene_episode
        for k, (i, s) in enumerate(zip(idx, seeds, strict=True)):
            rng = np.random.default_rng(s)
            if full and k == 0:
                ep = self._draw(rng, None)
                if scene is None or self._scene_key(ep) != self._scene_key(scene):
                    options["reconfigure"] = True
                scene = ep
            else:
                ep = self._draw(rng, scene)
            self._episodes[i] = ep
        self._scene_episode = scene
        self._use_scene_episode(scene)
        if not full:
            return super().reset(seed=None if seed is None else seeds, options=options)
        return super().reset(seed=seeds[0] if n == 1 else seeds, options=options)

    # -- flat states ----------------------------------------------------------------------------
    def _unflatten(self, state: torch.Tensor) -> dict:
        """A flat state (``get_state()``) as a state dict, laid out as this scene's
        ``get_state_dict()`` (ManiSkill's own ``set_state`` reads only the bodies)."""
        state = state.reshape(-1, state.shape[-1])
        layout = self.get_state_dict()
        out: dict = {}
        start = 0
        for group, entries in layout.items():
            if not isinstance(entries, dict):
                start += entries.shape[-1]
                continue
            out[group] = {}
            for key, value in entries.items():
                width = (
                    common.flatten_state_dict(value, use_torch=True).shape[-1]
                    if isinstance(value, dict)
                    else value.shape[-1]
                )
                out[group][key] = state[:, start : start + width]
                start += width
        if start != state.shape[-1]:
            raise ValueError(f"a flat state of width {state.shape[-1]} does not fit this scene's {start}")
        out.pop("controller", None)  # the controllers' targets are set from the next action
        return out

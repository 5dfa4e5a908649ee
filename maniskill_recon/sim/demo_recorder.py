"""The demonstration generator's recorder: ManiSkill's ``RecordEpisode`` with cheaper bookkeeping.

ManiSkill's recorder concatenates every array of its trajectory buffer at every step (quadratic
in the episode's length) and converts the state dict leaf by leaf. :func:`buffered_recorder` keeps
each step's arrays in a list and joins them once per episode, before a flush or a reset; a state
dict of ``(1, w)`` float32 tensors (every one the spacecraft tasks give on the CPU) is kept as one
float32 row per step and cut into its leaves only then. The files written are ManiSkill's own
(``tests/test_demo_speed.py`` compares them).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from maniskill_recon.sim.fast_reads import FlatState

#: The per-step fields of ``RecordEpisode``'s trajectory buffer, in its order.
_FIELDS = ("state", "observation", "action", "reward", "terminated", "truncated", "done", "success", "fail")


def _joined(first: Any, rows: list[Any]) -> Any:
    """``first`` with ``rows`` appended along the time axis, leaf by leaf (nested dicts of arrays):
    what ``common.append_dict_array`` gives when applied row by row."""
    if isinstance(first, dict):
        return {k: _joined(v, [r[k] for r in rows]) for k, v in first.items()}
    if any(r.ndim != first.ndim for r in rows):  # ManiSkill's own shape fix-ups, one at a time
        from mani_skill.utils import common

        for r in rows:
            first = common.append_dict_array(first, r)
        return first
    return np.concatenate([first, *rows])


def _row(x: Any) -> Any:
    """``common.to_numpy(common.batch(x))`` of one step's value (a leading axis of 1), copied (the
    row is kept until the episode is flushed, and the env may reuse its tensors)."""
    if isinstance(x, torch.Tensor):
        try:  # a CPU tensor without grad (every one the CPU env gives): its own array
            return x.numpy()[None].copy()
        except (RuntimeError, TypeError):
            return x.detach().cpu().numpy()[None].copy()
    if isinstance(x, dict):
        return {k: _row(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.reshape(1, 1).copy() if x.shape == () else x[None].copy()
    from mani_skill.utils import common

    return common.to_numpy(common.batch(x))


def state_row(state: dict) -> Any:
    """One step's state dict as a :class:`~maniskill_recon.sim.fast_reads.FlatState`, or as
    :func:`_row` gives it where it is not two levels of ``(1, w)`` float32 CPU tensors without
    grad (the values are the same either way: the row is a new array, so nothing the env reuses
    is kept)."""
    layout: list[tuple[str, str, int]] = []
    leaves: list[torch.Tensor] = []
    for group, entries in state.items():
        if not isinstance(entries, dict):
            return _row(state)
        for key, v in entries.items():
            if type(v) is not torch.Tensor or v.dtype != torch.float32 or v.ndim != 2 or v.shape[0] != 1:
                return _row(state)
            if not v.is_cpu or v.requires_grad:
                return _row(state)
            layout.append((group, key, v.shape[1]))
            leaves.append(v)
    if not leaves:
        return _row(state)
    return FlatState(tuple(layout), torch.cat(leaves, dim=1).numpy())


def _joined_states(first: Any, rows: list[Any]) -> Any:
    """:func:`_joined` of state rows, :class:`FlatState` ones among them: the rows of one layout
    (every step of an episode) cut into their leaves once."""
    flat = [r for r in rows if isinstance(r, FlatState)]
    if flat and len(flat) == len(rows) and all(r.layout == flat[0].layout for r in flat):
        return _joined(first, [flat[0].leaves(np.stack([r.row for r in flat]))])
    return _joined(first, [r.leaves(r.row[None]) if isinstance(r, FlatState) else r for r in rows])


def buffered_recorder(env: Any, **kwargs: Any) -> Any:
    """ManiSkill's ``RecordEpisode`` (trajectories only, no video) that keeps each step's arrays
    in a list and joins them once, before a flush or a reset (see the module docstring)."""
    import gymnasium as gym
    from mani_skill.utils.wrappers.record import RecordEpisode

    class BufferedRecordEpisode(RecordEpisode):
        def __init__(self, env: Any, **kw: Any) -> None:
            if kw.pop("save_video", False):
                raise ValueError("the buffered recorder writes trajectories only (save_video=False)")
            super().__init__(env, save_video=False, **kw)
            self._rows: list[dict[str, Any]] = []
            # the spacecraft tasks read their state as one row straight away (no tensors)
            self._flat_state = getattr(self.base_env, "flat_state_dict", None)

        def step(self, action: Any) -> Any:
            obs, rew, terminated, truncated, info = gym.Wrapper.step(self, action)
            if self.save_trajectory:
                row = dict(
                    state=self._state() if self.record_env_state else None,
                    observation=_row(obs),
                    action=_row(action),
                    reward=_row(rew) if self.record_reward else None,
                    terminated=_row(terminated),
                    truncated=_row(truncated),
                    done=_row(terminated | truncated),
                    success=_row(info["success"]) if "success" in info else None,
                    fail=_row(info["fail"]) if "fail" in info else None,
                )
                self._rows.append(row)
            self._elapsed_record_steps += 1
            return obs, rew, terminated, truncated, info

        def _state(self) -> Any:
            flat = None if self._flat_state is None else self._flat_state()
            return state_row(self.base_env.get_state_dict()) if flat is None else flat

        def _fold(self) -> None:
            rows, self._rows = self._rows, []
            buf = self._trajectory_buffer
            if not rows or buf is None:
                return
            for name in _FIELDS:
                first = getattr(buf, name)
                if name in ("success", "fail") and rows[-1][name] is None:
                    setattr(buf, name, None)  # as ManiSkill: the info of the last step decides
                elif first is not None and rows[0][name] is not None:
                    join = _joined_states if name == "state" else _joined
                    setattr(buf, name, join(first, [r[name] for r in rows]))

        def reset(self, *args: Any, **kw: Any) -> Any:
            self._fold()
            return super().reset(*args, **kw)

        def flush_trajectory(self, *args: Any, **kw: Any) -> Any:
            self._fold()
            return super().flush_trajectory(*args, **kw)

    return BufferedRecordEpisode(env, **kwargs)

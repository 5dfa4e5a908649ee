"""The batched planning env seen through numpy: what gymnasium's vector wrappers expect.

:class:`~maniskill_recon.envs.batched.BatchedSpacecraftReconfigEnv` returns torch tensors on its
device (a trainer keeps them there). gymnasium's vector wrappers (``RecordEpisodeStatistics``,
``NormalizeReward``, ...) compute with numpy, so put :class:`TorchToNumpy` under them::

    env = gym.make_vec("SpacecraftReconfig-v1", num_envs=8, vectorization_mode="vector_entry_point")
    env = gym.wrappers.vector.RecordEpisodeStatistics(TorchToNumpy(env))

(gymnasium's own ``ArrayConversion`` does the same but needs the ``array_api_compat`` package.)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch


def to_numpy(x: Any) -> Any:
    """Tensors (nested in dicts, lists and tuples) as numpy arrays, on the host."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, dict):
        return {k: to_numpy(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(to_numpy(v) for v in x)
    return x


class TorchToNumpy(gym.vector.VectorWrapper):
    """Observations, rewards, flags and infos as numpy arrays; actions may be numpy or torch."""

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        super().__init__(env)
        self._device = getattr(env.unwrapped, "device", torch.device("cpu"))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        return to_numpy(obs), to_numpy(info)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = torch.as_tensor(np.asarray(to_numpy(actions)), device=self._device)
        obs, reward, terminated, truncated, info = self.env.step(actions)
        return to_numpy(obs), to_numpy(reward), to_numpy(terminated), to_numpy(truncated), to_numpy(info)

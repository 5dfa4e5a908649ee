"""The planning env's declared spaces against what it returns, and gymnasium's vector wrappers on
the batched torch env (through :class:`~maniskill_recon.envs.numpy_vector.TorchToNumpy`)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import maniskill_recon  # noqa: F401  (registers SpacecraftReconfig-v1)
from maniskill_recon.envs.numpy_vector import TorchToNumpy, to_numpy

ENV_ID = "SpacecraftReconfig-v1"


def _dtypes_match(space: gym.spaces.Dict, obs: dict) -> None:
    assert set(space.spaces) == set(obs)
    for key, sub in space.spaces.items():
        value = obs[key]
        got = value.numpy().dtype if isinstance(value, torch.Tensor) else np.asarray(value).dtype
        assert got == sub.dtype, (key, got, sub.dtype)


@pytest.mark.parametrize("full_mask", [True, False])
def test_batched_env_returns_what_its_spaces_declare(full_mask: bool) -> None:
    env = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", full_mask=full_mask)
    obs, _ = env.reset(seed=0)
    _dtypes_match(env.single_observation_space, {k: v[0] for k, v in obs.items()})
    assert env.observation_space.contains(to_numpy(obs))
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(to_numpy(obs))


def test_single_env_returns_what_its_spaces_declare() -> None:
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    _dtypes_match(env.observation_space, obs)
    assert env.observation_space.contains(obs)


def test_record_episode_statistics_on_the_batched_env() -> None:
    steps = 5
    env = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", max_steps=steps)
    with pytest.raises(TypeError):  # the torch env as it is: gymnasium's wrapper computes in numpy
        w = gym.wrappers.vector.RecordEpisodeStatistics(env)
        w.reset(seed=0)
        w.step(env.action_space.sample())
    env = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", max_steps=steps)
    w = gym.wrappers.vector.RecordEpisodeStatistics(TorchToNumpy(env))
    obs, _ = w.reset(seed=0)
    assert isinstance(obs["cells"], np.ndarray) and obs["action_mask"].dtype == bool
    total = np.zeros(3)
    for t in range(steps):
        obs, reward, terminated, truncated, info = w.step(w.action_space.sample())
        assert isinstance(reward, np.ndarray) and isinstance(terminated, np.ndarray)
        total += reward
        if t < steps - 1:
            assert "episode" not in info or not info["_episode"].any()
    # random moves from a scrambled start do not solve default16 in 5 steps: all truncate together
    assert truncated.all() and info["_episode"].all()
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-5)
    np.testing.assert_array_equal(info["episode"]["l"], np.full(3, steps))

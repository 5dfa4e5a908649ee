"""Expert data per the paper (Sec. IV.A, Fig. 2): random walks from the target, reversed.

A random walk of ``f`` legal moves starting at a realisation of the target, read backwards, is a
demonstration that ends exactly at the target (:func:`maniskill_recon.model.generators.reversed_random_walk`).
This module turns such trajectories into (observation, action index) pairs with the environment's
own encoding (:mod:`maniskill_recon.envs.spaces` and the single env's legality mask), batched as
torch tensors, so a policy trained here acts in ``SpacecraftReconfig-v1`` unchanged.

Observations carry the compact ``move_mask`` (N*N*6) rather than the 24x larger ``action_mask``;
the networks accept either (legality never depends on the orientation).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence

import numpy as np
import torch

from maniskill_recon.envs.action_layout import encode
from maniskill_recon.envs.single import move_mask
from maniskill_recon.envs.spaces import encode_configuration, encode_target
from maniskill_recon.model.generators import ExpertTrajectory, reversed_random_walk
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import orientation_from_faces
from maniskill_recon.model.spacecraft import Configuration
from maniskill_recon.model.task import Task

ObsBatch = dict[str, torch.Tensor]


def encode_observation(
    task: Task, config: Configuration, target_obs: Mapping[str, np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """The env observation of ``config`` under ``task`` (as ``SpacecraftReconfigEnv._obs``), with
    ``move_mask`` (N*N*6 bool) in place of the flat ``action_mask``."""
    obs = encode_configuration(task, config)
    obs.update({k: np.array(v) for k, v in (target_obs or encode_target(task)).items()})
    obs["move_mask"] = move_mask(config).reshape(-1)
    return obs


def action_index(config: Configuration, move: Move) -> int:
    """The env's flat action index of ``move`` in ``config`` (positions are modules sorted by id)."""
    i, j = config.index_of(move.module), config.index_of(move.onto)
    if i is None or j is None:
        raise ValueError(f"move {move} names a module that is not in the configuration")
    return encode(len(config), i, j, move.face, orientation_from_faces(move.faces))


def trajectory_pairs(
    traj: ExpertTrajectory, keep_solved: bool = False
) -> list[tuple[dict[str, np.ndarray], int]]:
    """(observation, action) pairs of one trajectory, in order.

    The trajectory is cut at its first state that already satisfies the target (unless
    ``keep_solved``): a random walk can pass through the goal (a module moved away and back, or a
    free-orientation module turned in place), and the env ends an episode there, so the detour after
    it is no demonstration of solving the task.
    """
    task, target_obs = traj.task, encode_target(traj.task)
    pairs = []
    for config, move in zip(traj.configs, traj.moves, strict=False):
        if not keep_solved and task.target.is_reached(config):
            break
        pairs.append((encode_observation(task, config, target_obs), action_index(config, move)))
    return pairs


def take_obs(obs: Mapping[str, torch.Tensor], index: torch.Tensor | slice) -> ObsBatch:
    """Rows ``index`` of a batched observation dict."""
    return {k: v[index] for k, v in obs.items()}


def cat_obs(parts: Sequence[Mapping[str, torch.Tensor]]) -> ObsBatch:
    """Concatenate batched observation dicts (same module count, same keys)."""
    return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}


class ExpertDataset:
    """Expert (observation, action) pairs as batched tensors.

    ``obs`` is a dict of (M, ...) tensors in the env's observation layout (with ``move_mask``),
    ``actions`` (M,) long flat action indices, ``steps_to_go`` (M,) the expert's remaining moves
    from each state (useful as a value target).
    """

    def __init__(self, obs: ObsBatch, actions: torch.Tensor, steps_to_go: torch.Tensor) -> None:
        self.obs, self.actions, self.steps_to_go = obs, actions, steps_to_go

    @classmethod
    def from_trajectories(
        cls, trajectories: Sequence[ExpertTrajectory], keep_solved: bool = False
    ) -> ExpertDataset:
        obs_rows: list[dict[str, np.ndarray]] = []
        actions: list[int] = []
        to_go: list[int] = []
        for traj in trajectories:
            pairs = trajectory_pairs(traj, keep_solved)
            obs_rows.extend(o for o, _ in pairs)
            actions.extend(a for _, a in pairs)
            to_go.extend(range(len(pairs), 0, -1))
        if not obs_rows:
            raise ValueError("no expert pairs (every trajectory starts at the goal)")
        obs = {k: torch.as_tensor(np.stack([r[k] for r in obs_rows])) for k in obs_rows[0]}
        obs["move_mask"] = obs["move_mask"].bool()
        return cls(obs, torch.as_tensor(actions, dtype=torch.long), torch.as_tensor(to_go, dtype=torch.long))

    @classmethod
    def reversed_walks(
        cls, task: Task, num_walks: int, min_length: int = 1, max_length: int = 8, seed: int = 0
    ) -> ExpertDataset:
        """The paper's expert data for ``task``'s target: ``num_walks`` reversed random walks whose
        lengths ("step size f") are uniform in ``[min_length, max_length]``; deterministic for ``seed``."""
        rng = np.random.default_rng(seed)
        types = task.initial.types
        walks = [
            reversed_random_walk(
                task.target,
                types,
                int(rng.integers(min_length, max_length + 1)),
                rng,
                name=f"{task.name}-expert",
            )
            for _ in range(num_walks)
        ]
        return cls.from_trajectories(walks)

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def num_modules(self) -> int:
        return int(self.obs["cells"].shape[1])

    def batch(self, index: torch.Tensor) -> tuple[ObsBatch, torch.Tensor]:
        """(observations, actions) at ``index``."""
        return take_obs(self.obs, index), self.actions[index]

    def sample(
        self, batch_size: int, generator: torch.Generator | None = None
    ) -> tuple[ObsBatch, torch.Tensor]:
        """A uniform minibatch (with replacement)."""
        return self.batch(torch.randint(len(self), (batch_size,), generator=generator))

    def batches(
        self, batch_size: int, generator: torch.Generator | None = None
    ) -> Iterator[tuple[ObsBatch, torch.Tensor]]:
        """One shuffled epoch of minibatches (the last one may be smaller)."""
        order = torch.randperm(len(self), generator=generator)
        for start in range(0, len(self), batch_size):
            yield self.batch(order[start : start + batch_size])

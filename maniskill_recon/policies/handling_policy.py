"""Low-level learned control of ``SpacecraftHandling-v1``: the env makers, the Gaussian MLP policy
that PPO (``baselines/ppo_handling.py``) and BC (``baselines/bc_handling.py``) share, and its
checkpoints.

- :func:`make_cpu_env` / :func:`make_cpu_vector_env`: the CPU recipe for parallel envs. physx_cpu
  runs one env per process, so several processes go through gymnasium's ``AsyncVectorEnv`` of
  single envs, each behind ManiSkill's ``CPUGymWrapper`` (numpy, no batch dimension);
  ``autoreset_mode=SAME_STEP`` returns the next episode's first observation at once and the
  finished one's in ``info["final_obs"]``.
- :class:`HandlingPolicy`: state observation -> ``tanh``-free Gaussian over the normalised action
  (the env clips to ``[-1, 1]``), with a value head; the observation scaling is a buffer, so it is
  saved with the weights.
- :func:`save_policy` / :func:`load_policy` / :func:`save_training_state` /
  :func:`load_training_state`: safetensors weights with the JSON sidecar of
  :mod:`.checkpoint` (same format, hash checked on load), plus the optimiser state for ``--resume``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from torch import nn

from maniskill_recon.model.files import write_bytes_atomic
from maniskill_recon.policies.checkpoint import FORMAT, load_state, sidecar_path
from maniskill_recon.policies.rollout import load_optimizer_tensors, optimizer_tensors

ENV_ID = "SpacecraftHandling-v1"
#: The action space the learned policies act in (the demos' ``pd_joint_pos`` is converted to it).
CONTROL_MODE = "pd_joint_delta_pos"
REWARD_MODE = "normalized_dense"
CLASS_NAME = "HandlingPolicy"


# -- envs --------------------------------------------------------------------------------------
def make_cpu_env(
    control_mode: str = CONTROL_MODE, max_episode_steps: int | None = None, task: Any = None
) -> Any:
    """One ``SpacecraftHandling-v1`` on physx_cpu (state observations, normalised dense reward),
    numpy in and out (``CPUGymWrapper``)."""
    os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="xdg-"))
    import gymnasium as gym
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    import maniskill_recon  # noqa: F401  (registers the ids)

    kwargs: dict[str, Any] = dict(
        obs_mode="state",
        control_mode=control_mode,
        reward_mode=REWARD_MODE,
        sim_backend="physx_cpu",
        render_backend="cpu",
    )
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    if task is not None:
        kwargs["task"] = task
    return CPUGymWrapper(gym.make(ENV_ID, **kwargs))


def make_cpu_vector_env(
    num_envs: int, control_mode: str = CONTROL_MODE, max_episode_steps: int | None = None, task: Any = None
) -> Any:
    """``num_envs`` worker processes, one env each (see the module docstring)."""
    import gymnasium as gym

    fn = functools.partial(make_cpu_env, control_mode, max_episode_steps, task)
    # forkserver: workers start from a clean interpreter (no forked SAPIEN/torch threads), as
    # ManiSkill's own CPU evaluation envs do
    return gym.vector.AsyncVectorEnv(
        [fn] * num_envs, context="forkserver", autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )


def delta_scale(env: Any) -> np.ndarray:
    """The joint step (rad) of a full ``pd_joint_delta_pos`` action, per joint, from the env's
    controller configuration (``(5,)``)."""
    cfg = env.unwrapped.agent.controller.configs["arm"]
    return np.broadcast_to(np.asarray(cfg.upper, dtype=np.float64), (5,)).copy()


def pos_to_delta(targets: np.ndarray, qpos: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``pd_joint_pos`` targets as ``pd_joint_delta_pos`` actions: the step from the joint
    positions ``qpos`` (``(..., 5)``, where the arm is when the action is set) to the target, over
    the full step ``scale``, clipped to ``[-1, 1]``. Exact for steps within ``scale`` (that
    controller's new target is ``qpos + action * scale``)."""
    return np.clip((np.asarray(targets) - np.asarray(qpos)) / scale, -1.0, 1.0).astype(np.float32)


# -- the network -------------------------------------------------------------------------------
@dataclass
class HandlingRunArgs:
    """The command-line arguments ``baselines/ppo_handling.py`` and ``bc_handling.py`` share (each
    script's ``Args`` derives from this, adds its own fields and overrides ``exp_name`` and
    ``checkpoint_interval``)."""

    exp_name: str = "handling"
    """name of the run: files go to ``runs/{exp_name}`` unless ``--run-dir`` is given"""
    run_dir: str | None = None
    """folder for checkpoints, logs and ``summary.json``"""
    seed: int = 1
    """seed of every random draw of the run"""
    torch_threads: int = 1
    """intra-op threads of the learner (0 = torch default)"""
    hidden: int = 256
    """MLP width (ignored with ``--resume``)"""
    checkpoint_interval: int = 10
    """updates (PPO) or gradient steps (BC) between two checkpoints"""
    resume: bool = False
    """continue from ``run_dir``'s checkpoint"""
    eval_episodes: int = 50
    """held-out evaluation episodes of the final policy (0: none)"""
    eval_seed: int = 1_000_000
    """first held-out episode seed (training episodes are seeded far below)"""
    eval_max_steps: int = 1000
    """evaluation episode limit"""
    eval_workers: int = 2
    """evaluation worker processes"""
    progress: bool = True
    """show progress bars"""


@dataclass(frozen=True)
class PolicyConfig:
    """Sizes of :class:`HandlingPolicy` (saved in the checkpoint's sidecar)."""

    obs_dim: int
    act_dim: int
    hidden: int = 256
    layers: int = 3
    init_logstd: float = -0.5


def _mlp(cfg: PolicyConfig, out: int, out_std: float) -> nn.Sequential:
    dims = [cfg.obs_dim] + [cfg.hidden] * cfg.layers
    mods: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        mods += [_init(nn.Linear(a, b), np.sqrt(2)), nn.Tanh()]
    mods.append(_init(nn.Linear(dims[-1], out), out_std))
    return nn.Sequential(*mods)


def _init(layer: nn.Linear, std: float) -> nn.Linear:
    # CleanRL / ManiSkill PPO initialisation: orthogonal weights, zero bias
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, 0.0)
    return layer


class HandlingPolicy(nn.Module):
    """Actor (mean of a diagonal Gaussian with a learned state-independent log-std) and critic,
    both MLPs on the scaled observation ``(obs - obs_mean) / obs_std``."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        self.register_buffer("obs_mean", torch.zeros(config.obs_dim))
        self.register_buffer("obs_std", torch.ones(config.obs_dim))
        self.critic = _mlp(config, 1, 1.0)
        self.actor_mean = _mlp(config, config.act_dim, 0.01 * np.sqrt(2))
        self.actor_logstd = nn.Parameter(torch.full((1, config.act_dim), config.init_logstd))

    def set_obs_scaling(self, obs: torch.Tensor) -> None:
        """Scale observations by the mean and std of ``obs`` (``(n, obs_dim)``); constant
        entries (std below 1e-6) are only centred."""
        std = obs.std(0)
        self.obs_mean.copy_(obs.mean(0))
        self.obs_std.copy_(torch.where(std < 1e-6, torch.ones_like(std), std))

    def _scaled(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B,)`` state values."""
        return self.critic(self._scaled(obs)).squeeze(-1)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, act_dim)`` the deterministic action (the Gaussian's mean)."""
        return self.actor_mean(self._scaled(obs))

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.mean_action(obs)
        return torch.distributions.Normal(mean, self.actor_logstd.expand_as(mean).exp())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mean_action(obs)


# -- checkpoints -------------------------------------------------------------------------------
def save_policy(
    model: HandlingPolicy, path: str | os.PathLike[str], extra: dict[str, Any] | None = None
) -> Path:
    """Weights (safetensors) and sidecar in :mod:`.checkpoint`'s format, both atomic, sidecar last."""
    path = Path(path)
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    data = st_save(tensors, metadata={"format": FORMAT, "class": CLASS_NAME})
    write_bytes_atomic(path, data)
    meta = {
        "format": FORMAT,
        "class": CLASS_NAME,
        "config": asdict(model.config),
        "sha256": hashlib.sha256(data).hexdigest(),
        "torch": torch.__version__,
        "extra": extra or {},
    }
    write_bytes_atomic(sidecar_path(path), (json.dumps(meta, indent=1, sort_keys=True) + "\n").encode())
    return path


def load_policy(path: str | os.PathLike[str]) -> tuple[HandlingPolicy, dict[str, Any]]:
    """(model in eval mode, sidecar metadata); the class, format and hash are checked."""
    state, meta = load_state(path)
    if meta.get("class") != CLASS_NAME:
        raise ValueError(f"{path}: a {meta.get('class')!r} checkpoint, not a {CLASS_NAME}")
    model = HandlingPolicy(PolicyConfig(**meta["config"]))
    model.load_state_dict(state, strict=True)
    return model.eval(), meta


def save_training_state(
    run_dir: str | os.PathLike[str],
    model: HandlingPolicy,
    opt: torch.optim.Optimizer,
    step: int,
    extra: dict[str, Any],
) -> Path:
    """``policy.optim.safetensors`` first, then the policy (its sidecar holds the step): a crash
    leaves the previous complete checkpoint or the new one."""
    run_dir = Path(run_dir)
    write_bytes_atomic(
        run_dir / "policy.optim.safetensors", st_save(optimizer_tensors(opt), metadata={"step": str(step)})
    )
    return save_policy(model, run_dir / "policy.safetensors", extra={"step": step, **extra})


def load_training_state(
    run_dir: str | os.PathLike[str], lr: float
) -> tuple[HandlingPolicy, torch.optim.Optimizer, dict[str, Any]]:
    """The model, its Adam optimiser (state restored) and the sidecar's ``extra`` of a run."""
    run_dir = Path(run_dir)
    model, meta = load_policy(run_dir / "policy.safetensors")
    opt = torch.optim.Adam(model.parameters(), lr=lr, eps=1e-5)
    optim = run_dir / "policy.optim.safetensors"
    if optim.exists():
        load_optimizer_tensors(opt, st_load(optim.read_bytes()))
    return model.train(), opt, meta["extra"]

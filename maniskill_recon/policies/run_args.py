"""The command-line arguments the training scripts in ``baselines/`` share.

Each script's ``Args`` dataclass (parsed by ``tyro``, one docstring per field) derives from one of
these and adds its algorithm's own fields: :class:`RunArgs` for every script (``il.py``),
:class:`RLArgs` for the reinforcement-learning scripts (``sac.py``), :class:`GailRLArgs` for those
that can add the GAIL reward (``a3c.py``, ``ppo.py``). A script overrides ``exp_name``'s default.
:func:`tensorboard_writer` opens the run's log.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any


@dataclass
class RunArgs:
    exp_name: str = "run"
    """name of the run: logs and checkpoints go to ``runs/{exp_name}`` unless ``--run-dir`` is given"""
    run_dir: str | None = None
    """folder for TensorBoard logs, checkpoints and ``summary.json``"""
    seed: int = 1
    """seed of every random draw of the run: network initialisation, envs, sampling, batches"""
    torch_threads: int = 1
    """intra-op threads (0 = torch default); 1 is fastest for these small tensors"""
    task: str = "default16"
    """bundled task name (or task file / folder) whose target the episodes reach"""
    scramble_min: int = 1
    """fewest random moves of a scrambled start (with ``scramble_max > 0``)"""
    scramble_max: int = 8
    """most random moves of a scrambled start; 0 = start from the task's own initial configuration"""
    dim: int = 32
    """network width (ignored with ``--init``/``--resume``: the checkpoint's config is used)"""
    eval_episodes: int = 64
    """greedy evaluation episodes (fixed seed, same tasks every time)"""
    track: bool = True
    """write TensorBoard logs"""
    targets: str = "task"
    """training targets: 'task' (scrambles of --task's target) or 'random' (random targets, --sizes)"""
    sizes: str = "8,12,16,20,24"
    """module counts of the random targets (with --targets random), one batched env each"""
    curriculum: float = 0.0
    """fraction of the budget over which the deepest scramble grows from scramble_min to scramble_max"""
    reshape_p: float = 0.0
    """share of random-target tasks that are random reshapes instead of scrambles"""
    bank_size: int = 128
    """random-target tasks per env bank (new targets at every refresh)"""
    refresh_interval: int = 20
    """updates of a module count between two banks of new random targets"""
    exclude_heldout: bool = True
    """never train on a target of the benchmark's held-out or validation suites (random targets)"""
    walk_min: int = 1
    """shortest expert walk (step size f)"""
    walk_max: int = 16
    """longest expert walk (step size f; capped by the current scramble depth)"""


@dataclass
class RLArgs(RunArgs):
    max_episode_steps: int | None = None
    """episode step limit (default 4 N)"""
    total_steps: int = 2_000_000
    """env-step budget (transitions, over all workers and batched envs)"""
    gamma: float = 0.99
    """discount factor (Table I)"""
    init: str | None = None
    """IL policy checkpoint to start from (``baselines/il.py`` writes ``policy.safetensors``)"""
    eval_interval: int = 100_000
    """evaluate greedily and checkpoint every this many env steps"""
    resume: bool = False
    """continue from ``run_dir``'s checkpoints (networks, optimiser state, step counter)"""
    progress: bool = True
    """show a progress bar"""


@dataclass
class GailRLArgs(RLArgs):
    gail: bool = False
    """add the GAIL reward -log(1 - D(s, a)) of the IL discriminator to the env reward"""
    disc: str | None = None
    """discriminator checkpoint for ``--gail`` (default: ``discriminator.safetensors`` beside ``--init``)"""
    gail_coef: float = 0.1
    """weight of the GAIL reward"""


def tensorboard_writer(args: RunArgs, run_dir: str | os.PathLike[str]) -> Any:
    """The run's TensorBoard ``SummaryWriter`` in ``run_dir`` with the arguments as its
    hyperparameter table, or None without ``--track``."""
    if not args.track:
        return None
    from torch.utils.tensorboard import SummaryWriter  # lazy: TensorBoard is slow to import

    writer = SummaryWriter(str(run_dir))
    table = "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items())
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)
    return writer


def finish_run(
    algo: str,
    run_dir: Path,
    start_step: int,
    step: int,
    final: dict[str, Any],
    history: list[dict[str, Any]],
    wall: float,
    pbar: Any,
    writer: Any,
    **extra: Any,
) -> dict[str, Any]:
    """Close a training run's progress bar and TensorBoard writer, write its ``summary.json``
    (``extra``: the algorithm's own entries) and return the summary."""
    from maniskill_recon.policies.rollout import write_json

    pbar.close()
    if writer:
        writer.close()
    summary = {
        "algo": algo,
        "start_step": start_step,
        "step": step,
        "final": final,
        "history": history,
        **extra,
        "wall_s": wall,
        "steps_per_s": (step - start_step) / max(wall, 1e-9),
        "run_dir": str(run_dir),
    }
    write_json(Path(run_dir) / "summary.json", summary)
    return summary

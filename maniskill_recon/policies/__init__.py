"""Learned sequence policies for ``SpacecraftReconfig-v1`` (the paper's IL + RL planner, Sec. IV.A).

- :mod:`.network`     goal-conditioned, masked, relational policy/value network and GAIL discriminator
- :mod:`.expert`      expert data: reversed random walks as (observation, action) tensors
- :mod:`.imitation`   behaviour cloning, the GAIL discriminator loss and reward, rollouts, evaluation
- :mod:`.checkpoint`  atomic safetensors checkpoints with a JSON sidecar
- :mod:`.gail`        the adversarial imitation loop (Alg. 1's first loop) with an actor-critic step
- :mod:`.actor_critic` the advantage actor-critic loss A3C and GAIL share
- :mod:`.curriculum`  the training distribution: one target or random targets, depth curriculum
- :mod:`.training_record` how a checkpoint was trained (stages in its sidecar)
"""

from maniskill_recon.policies.checkpoint import load_checkpoint, save_checkpoint
from maniskill_recon.policies.expert import ExpertDataset
from maniskill_recon.policies.imitation import (
    bc_loss,
    discriminator_loss,
    evaluate,
    gail_reward,
    train_bc,
    train_discriminator,
)
from maniskill_recon.policies.network import Discriminator, NetConfig, SequencePolicy, as_batch

__all__ = [
    "Discriminator",
    "ExpertDataset",
    "NetConfig",
    "SequencePolicy",
    "as_batch",
    "bc_loss",
    "discriminator_loss",
    "evaluate",
    "gail_reward",
    "load_checkpoint",
    "save_checkpoint",
    "train_bc",
    "train_discriminator",
]

"""Every environment id of the package, registered with gymnasium without importing its code.

``import maniskill_recon`` calls :func:`register_all`: the planning env ``SpacecraftReconfig-v1``
and the ManiSkill tasks ``SpacecraftHandling-v1`` and ``SpacecraftWalkStep-v1`` become known to
``gymnasium.make`` through string entry points, so SAPIEN and ManiSkill are imported only when a
ManiSkill task is made (the planning side never loads them). The ManiSkill specs carry what
ManiSkill's own ``register_env`` would register (its time limit wrapper, no env checker).

Tools that run in a fresh process and know only the id (ManiSkill's ``replay_trajectory``) find
the tasks because their spec id is ``maniskill_recon:<id>`` once made (see
:class:`~maniskill_recon.sim.structure_env.SpacecraftStructureEnv`): gymnasium imports the module
before a ``module:id`` lookup.
"""

from __future__ import annotations

from gymnasium.envs.registration import WrapperSpec, register, registry

PLANNING_ENV_ID = "SpacecraftReconfig-v1"
HANDLING_ENV_ID = "SpacecraftHandling-v1"
WALK_ENV_ID = "SpacecraftWalkStep-v1"
#: ManiSkill task id -> (maker function in :mod:`maniskill_recon.sim.registration`, episode steps)
#: (a carry with a via-posture detour takes up to about 70 s at 20 Hz control: 2000 steps leave room)
MANISKILL_ENVS: dict[str, tuple[str, int]] = {
    HANDLING_ENV_ID: ("handling", 2000),
    WALK_ENV_ID: ("walk_step", 1000),
}
#: The module gymnasium imports for a ``module:id`` lookup (this package's root).
MODULE_PREFIX = "maniskill_recon"


def register_all() -> None:
    """Register every env id that is not registered yet (idempotent)."""
    if PLANNING_ENV_ID not in registry:
        register(
            id=PLANNING_ENV_ID,
            entry_point="maniskill_recon.envs.single:SpacecraftReconfigEnv",
            vector_entry_point="maniskill_recon.envs.batched:BatchedSpacecraftReconfigEnv",
        )
    for env_id, (maker, steps) in MANISKILL_ENVS.items():
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point=f"maniskill_recon.sim.registration:make_{maker}",
            vector_entry_point=f"maniskill_recon.sim.registration:make_{maker}_vec",
            max_episode_steps=steps,
            disable_env_checker=True,  # ManiSkill's choice: its observation spaces may be empty
            kwargs={},
            additional_wrappers=(
                WrapperSpec(
                    "MSTimeLimit",
                    entry_point="mani_skill.utils.registration:TimeLimitWrapper",
                    kwargs=dict(max_episode_steps=steps),
                ),
            ),
        )

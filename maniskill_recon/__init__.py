"""maniskill-recon: self-reconfiguration of modular spacecraft.

The package is laid out as the pipeline it implements:

- :mod:`maniskill_recon.model`    lattice model, orientations, moves, task and plan files, generators
- :mod:`maniskill_recon.envs`     the planning environment ``SpacecraftReconfig-v1`` (single and batched)
- :mod:`maniskill_recon.sim`      the ManiSkill tasks ``SpacecraftHandling-v1`` and ``SpacecraftWalkStep-v1``
- :mod:`maniskill_recon.planners` search planners (greedy, exact A*, beam/anytime) and the planner registry
- :mod:`maniskill_recon.bench`    benchmark suites and leaderboard writers
- :mod:`maniskill_recon.cli`      the ``recon`` command
"""

__version__ = "0.1.0"

from maniskill_recon.registration import register_all as _register_all

# Every env id, lazily: the ManiSkill tasks import SAPIEN only when one is made.
_register_all()

from maniskill_recon import envs as _envs  # noqa: E402, F401  (the planning env's package, no SAPIEN)

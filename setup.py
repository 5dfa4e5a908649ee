"""Build hook: the wheel carries the repository's ``assets/`` as ``maniskill_recon/_assets``.

The top-level ``assets/`` folder stays where the repository's scripts and docs expect it; an
installed package finds its copy next to its code (:mod:`maniskill_recon.assets`). Everything
else about the package is declared in ``pyproject.toml``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ASSETS = Path(__file__).resolve().parent / "assets"
PACKAGED = Path("maniskill_recon") / "_assets"


class BuildPyWithAssets(build_py):
    """``build_py`` plus a plain copy of ``assets/`` (no symlinks, no caches) into the build."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):  # an editable install reads the source tree
            return
        target = Path(self.build_lib) / PACKAGED
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(ASSETS, target, symlinks=False, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildPyWithAssets})

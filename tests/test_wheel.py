"""An installed package works, not only the checkout: build the wheel, install it in a fresh venv
outside the checkout and run ``recon plan`` on the installed ``default16`` and
``gym.make("SpacecraftHandling-v1")``.

Offline and fast: the wheel is built without build isolation (the project venv's setuptools) from a
copy of the sources; the fresh venv gets no dependencies of its own but sees the project venv's
site-packages through a path file (which adds the folder to ``sys.path`` without running the
editable install's hooks, so the wheel's copy of the package is the one imported).
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # about 35 s: a wheel build, a venv and two fresh processes

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "assets", "maniskill_recon")


def _run(cmd: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 120) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} -> {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return proc.stdout


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy2)(
            ROOT / name,
            src / name,
            **({"ignore": shutil.ignore_patterns("__pycache__")} if (ROOT / name).is_dir() else {}),
        )
    out = tmp_path_factory.mktemp("wheel")
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            ".",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
        ],
        src,
    )
    (whl,) = out.glob("maniskill_recon-*.whl")
    return whl


def test_wheel_ships_the_assets_the_code_loads(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for rel in (
        "spacecraft/default16.task.json",
        "spacecraft/station16.task.json",
        "robots/walker5/walker5.urdf",
        "modules/module_masses.json",
        "modules/module_generic.glb",
        "checkpoints/ppo.safetensors",
    ):
        assert f"maniskill_recon/_assets/{rel}" in names, rel
    assert not any(n.startswith("assets/") for n in names)  # nothing loose in site-packages


def test_installed_wheel_plans_and_makes_the_maniskill_task(wheel: Path, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path)
    py = venv / "bin" / "python"
    purelib = _run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path
    ).strip()
    # the project's dependencies, visible but not the checkout (the path file adds no hooks)
    deps = [p for p in site.getsitepackages() if Path(p).is_dir()]
    Path(purelib, "project_deps.pth").write_text("\n".join(deps) + "\n", encoding="utf-8")
    _run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)], tmp_path
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RECON_ASSETS")}
    env.setdefault("XDG_RUNTIME_DIR", str(tmp_path))
    # `recon plan` takes a task file: the installed copy of the bundled default16
    task = _run(
        [str(py), "-c", "from maniskill_recon.assets import DEFAULT_TASK_FILE as f; print(f)"], tmp_path, env
    )
    assert task.strip().startswith(purelib)
    plan = json.loads(_run([str(venv / "bin" / "recon"), "plan", task.strip()], tmp_path, env))
    assert plan["task"] == "default16" and len(plan["moves"]) > 0
    script = (
        "import gymnasium as gym, maniskill_recon, numpy as np\n"
        "from maniskill_recon.assets import ASSETS_DIR\n"
        "env = gym.make('SpacecraftHandling-v1', render_backend='cpu')\n"
        "obs, _ = env.reset(seed=0)\n"
        "env.step(np.zeros(5, dtype=np.float32))\n"
        "print(maniskill_recon.__file__, ASSETS_DIR, env.unwrapped.agent.urdf_path)\n"
    )
    where, assets, urdf = _run([str(py), "-c", script], tmp_path, env).split()[-3:]
    assert where.startswith(purelib) and assets.startswith(purelib) and urdf.startswith(purelib)

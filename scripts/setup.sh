#!/usr/bin/env bash
# Idempotent set-up of a new machine: .venv at the repository root with the project, its dependencies
# and the dev tools; then a Vulkan device for SAPIEN rendering if none works yet.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PYTHON --version)"
  "$PYTHON" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  echo "[setup] installing torch first (constraints/torch-cpu.txt), so that no CUDA build is pulled in"
  .venv/bin/python -m pip install -q -r constraints/torch-cpu.txt
fi
echo "[setup] installing maniskill-recon and its dependencies into .venv"
.venv/bin/python -m pip install -q -e ".[dev]" 2>&1 | grep -v "^WARNING: Location" || true
.venv/bin/python -c "import maniskill_recon, torch, sapien, mani_skill" \
  || { echo "[setup] ERROR: the install is incomplete"; exit 1; }
bash scripts/ensure_vulkan.sh
echo "[setup] done"

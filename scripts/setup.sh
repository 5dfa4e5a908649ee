#!/usr/bin/env bash
# Idempotent set-up of a new machine: .venv at the repository root with the project, its dependencies
# and the dev tools; then a Vulkan device for SAPIEN rendering if none works yet, and Chromium for the
# results page's browser test.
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
# The results page's test renders leaderboard/index.html in headless Chromium: Debian's chromium
# package, from the machine's configured apt sources. Without it that one test is skipped.
if command -v chromium >/dev/null 2>&1; then
  echo "[setup] chromium for the results page's test: found"
else
  SUDO=""
  if [ "$(id -u)" != "0" ] && command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO="sudo -n"; fi
  if [ "$(id -u)" != "0" ] && [ -z "$SUDO" ]; then
    echo "[setup] WARNING: chromium is missing and installing it needs root: run 'apt-get install -y chromium'" \
      "as root (until then the results page's browser test is skipped)"
  else
    echo "[setup] installing Debian's chromium package (the results page's test renders the page in it)"
    apt_install() { DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null 2>&1; }
    # the package lists may be stale or absent on a new machine: refresh them only when needed
    if apt_install || { $SUDO apt-get update -qq >/dev/null 2>&1 && apt_install; }; then
      echo "[setup] chromium: installed ($(chromium --version 2>/dev/null || echo 'version unknown'))"
    else
      echo "[setup] WARNING: apt-get could not install chromium; the results page's browser test is skipped"
    fi
  fi
fi
echo "[setup] done"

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
.venv/bin/python -m pip install -q -e ".[dev,pointcloud]" 2>&1 | grep -v "^WARNING: Location" || true
.venv/bin/python -c "import maniskill_recon, torch, sapien, mani_skill" \
  || { echo "[setup] ERROR: the install is incomplete"; exit 1; }
bash scripts/ensure_vulkan.sh
# Debian packages from the machine's configured apt sources (root or passwordless sudo); the
# package lists may be stale or absent on a new machine: refreshed only when an install fails.
apt_install() {
  local SUDO=""
  if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO="sudo -n"; else return 2; fi
  fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null 2>&1 \
    || { $SUDO apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@" >/dev/null 2>&1; }
}
# open3d (depth-based docking) links the system library libusb-1.0
if ! .venv/bin/python -c "import open3d" >/dev/null 2>&1; then
  echo "[setup] open3d does not import: installing Debian's libusb-1.0-0 (open3d links it)"
  apt_install libusb-1.0-0 || true
  .venv/bin/python -c "import open3d" >/dev/null 2>&1 \
    || echo "[setup] WARNING: open3d still does not import (run 'apt-get install -y libusb-1.0-0' as root); depth docking needs it"
fi
# The results page's test renders leaderboard/index.html in headless Chromium: Debian's chromium
# package. Without it that one test is skipped.
if command -v chromium >/dev/null 2>&1; then
  echo "[setup] chromium for the results page's test: found"
else
  echo "[setup] installing Debian's chromium package (the results page's test renders the page in it)"
  if apt_install chromium; then
    echo "[setup] chromium: installed ($(chromium --version 2>/dev/null || echo 'version unknown'))"
  else
    echo "[setup] WARNING: could not install chromium (needs root or sudo: 'apt-get install -y chromium');" \
      "the results page's browser test is skipped"
  fi
fi
echo "[setup] done"

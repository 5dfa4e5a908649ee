#!/usr/bin/env bash
# Make sure SAPIEN finds a Vulkan device (it renders through Vulkan; on a machine without a GPU that
# is Mesa's CPU driver lavapipe). Does nothing when a device already works. Debian 12's own Mesa
# (22.3) lacks VK_KHR_external_semaphore_fd, which SAPIEN needs, so Mesa comes from bookworm-backports,
# using the same mirror as the machine's configured Debian sources.
set -uo pipefail
cd "$(dirname "$0")/.."
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"

probe() {
  # a subprocess: a failed device search can crash the interpreter on exit
  .venv/bin/python -c "import sapien; sapien.render.RenderSystem()" >/dev/null 2>&1
}

if probe; then
  echo "[setup] Vulkan device for SAPIEN rendering: found"
  exit 0
fi
echo "[setup] no Vulkan device that SAPIEN can use: installing Mesa's lavapipe (CPU Vulkan driver)"
. /etc/os-release 2>/dev/null || true
if [ "${VERSION_CODENAME:-}" != "bookworm" ]; then
  echo "[setup] WARNING: not Debian 12; install a Vulkan driver (e.g. Mesa >= 23) yourself. Rendering stays off."
  exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "[setup] WARNING: need root to install mesa-vulkan-drivers; rendering stays off."; exit 0
  fi
fi
src=/etc/apt/sources.list.d/backports.sources
if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
  uri=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null)
  if [ -z "$uri" ]; then
    uri=$(awk '$1 == "deb" && $3 ~ /^bookworm/ {print $2; exit}' /etc/apt/sources.list 2>/dev/null)
  fi
  if [ -z "$uri" ]; then
    echo "[setup] WARNING: no Debian mirror configured; rendering stays off."; exit 0
  fi
  echo "[setup] adding the bookworm-backports suite of $uri as $src"
  printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
    "$uri" | $SUDO tee "$src" >/dev/null
fi
$SUDO apt-get update -qq >/dev/null
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
if probe; then
  echo "[setup] Vulkan device for SAPIEN rendering: installed (Mesa lavapipe)"
else
  echo "[setup] WARNING: SAPIEN still finds no Vulkan device; rendering stays off."
fi
exit 0

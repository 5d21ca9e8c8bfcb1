#!/usr/bin/env bash
# One setup path for README, CI and newcomers: a venv in .venv with regime installed
# editable with every domain extra, the dev and the ray extras, and on CPU-only Debian 12
# Mesa's lavapipe Vulkan driver from bookworm-backports, which SAPIEN needs even for
# state-only simulation, and Debian's chromium for the report's headless-browser test.
# Idempotent: a second run checks and returns in seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${REGIME_VENV:-.venv}"
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3

say() { printf 'setup: %s\n' "$*"; }

# pip, minus this machine's harmless "Location ... is ignored" notes about local indexes
pip_install() {
  "$VENV/bin/python" -m pip install -q --progress-bar off "$@" 2>&1 | { grep -v "is ignored" || true; }
  return "${PIPESTATUS[0]}"
}

vulkan_ok() {
  "$VENV/bin/python" - <<'PY' 2>/dev/null
import sapien, sys
s = sapien.render.get_device_summary()
sys.exit(0 if s.strip() else 1)
PY
}

install_lavapipe() {
  # Nothing to do where a GPU's Vulkan ICD or a new enough Mesa is already present.
  if ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 && dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -q '^2[5-9]\.'; then
    return 0
  fi
  if [ -e /usr/share/vulkan/icd.d/nvidia_icd.json ]; then return 0; fi
  if ! grep -qs 'bookworm' /etc/os-release; then
    say "not Debian 12: install a Vulkan driver yourself (Mesa >= 25 lavapipe, or a GPU driver); SAPIEN needs one"
    return 1
  fi
  if [ "$(id -u)" != 0 ]; then
    say "need root to install mesa-vulkan-drivers from bookworm-backports; run: sudo $0"
    return 1
  fi
  if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
    say "adding the bookworm-backports apt source"
    cat > /etc/apt/sources.list.d/bookworm-backports.sources <<SRC
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
  fi
  say "installing mesa-vulkan-drivers (lavapipe) from bookworm-backports"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
}

install_chromium() {
  # Only the browser test of REPRODUCTION.html needs it (it skips without one).
  if command -v chromium >/dev/null 2>&1; then return 0; fi
  if ! grep -qs 'ID=debian' /etc/os-release; then
    say "not Debian: install Chromium yourself for the report's browser test (it skips without)"
    return 1
  fi
  if [ "$(id -u)" != 0 ]; then
    say "need root to install chromium (the report's browser test skips without it); run: sudo $0"
    return 1
  fi
  say "installing chromium (headless browser for the report's browser test)"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null
}

if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
pip_install --upgrade pip >/dev/null
# The pinned CPU torch first: an open 'torch' requirement would pull a multi-GB CUDA build.
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  say "installing torch==2.13.0 (CPU)"
  pip_install torch==2.13.0
fi
if ! "$VENV/bin/python" -c "import regime, sapien, overcooked_ai_py" 2>/dev/null || [ pyproject.toml -nt "$VENV/.regime-installed" ]; then
  say "installing regime and its dependencies"
  pip_install -e '.[all,dev,ray]'
  touch "$VENV/.regime-installed"
fi
install_lavapipe || true
install_chromium || true
if vulkan_ok; then
  say "ok: $("$VENV/bin/python" -c 'import sapien; print(sapien.render.get_device_summary().strip().splitlines()[0])' 2>/dev/null)"
else
  say "missing: a Vulkan device for SAPIEN (ManiSkill domain will not run)"
  exit 1
fi

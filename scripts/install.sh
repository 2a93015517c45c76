#!/usr/bin/env bash
# Create .venv and install animz with pinned dependencies; install the Debian libraries
# Open3D needs when they are missing (as root), or print the apt-get line to run.
set -euo pipefail
cd "$(dirname "$0")/.."

DEB_PKGS="libusb-1.0-0 libegl1 libgl1 libgl1-mesa-dri mesa-vulkan-drivers"
missing=""
if command -v dpkg-query >/dev/null 2>&1; then
  for p in $DEB_PKGS; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
fi
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing Debian packages:$missing"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends $missing
  else
    echo "animz: Open3D needs Debian packages that are missing. Run:" >&2
    echo "  sudo apt-get install -y$missing" >&2
  fi
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -r requirements.lock
.venv/bin/python -m pip install -q --no-deps -e .
.venv/bin/python -c "import numpy, scipy, zstandard, click, jsonschema, pxr.Usd, open3d" \
  || { echo "animz: the installed environment does not import; see the messages above" >&2; exit 1; }
bash scripts/build_native.sh
touch .venv/.installed
echo "animz installed in .venv ($(.venv/bin/animz --version))"

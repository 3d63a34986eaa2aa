#!/usr/bin/env bash
# Set up tunnelbot on a fresh Debian/Ubuntu machine: the system libraries it needs, a
# virtual environment in .venv, and the package (editable) with its test and bench tools.
# Usage: bash scripts/install.sh        (PYTHON=python3.12 to pick another interpreter)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# open3d's wheel links libusb-1.0 and libgomp; gcc compiles the boards' generated C in the tests.
pkgs=(libusb-1.0-0 libgomp1 gcc)
"$PY" -c 'import ensurepip, venv' 2>/dev/null || pkgs+=(python3-venv)
missing=()
for p in "${pkgs[@]}"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "install: system packages: ${missing[*]}"
    if [ "$(id -u)" -eq 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO=sudo; else
        echo "install: need root or sudo to apt-get install ${missing[*]}" >&2; exit 1
    fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[dev,bench]'
.venv/bin/tunnelbot --version
echo "install: done. Run the tests with: bash scripts/test.sh"

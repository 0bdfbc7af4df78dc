#!/usr/bin/env bash
# Install everything this project needs on a fresh Debian machine: Debian packages, a virtual environment
# at .venv/ with the CPU build of torch, and the project itself (editable) with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 libgomp1 >/dev/null
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
pipq() {  # pip, without the machine's notes about local index folders that do not exist
    .venv/bin/python -m pip "$@" 2>&1 | { grep -vE "^WARNING: Location 'file:|BuildBackendWarning|^ *!!|^ *\*+$|^ *$" || true; }
}
pipq install -q --upgrade pip
# torch first, from the pinned CPU build; everything else is constrained to keep it.
pipq install -q torch==2.13.0
pipq install -q -c constraints.txt -e ".[dev]"
echo "setup: .venv ready ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"

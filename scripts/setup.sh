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
mkdir -p .state
pipq() {  # pip, its chatter kept in .state/setup-pip.log and shown only when it fails
    if ! .venv/bin/python -m pip "$@" >>.state/setup-pip.log 2>&1; then
        grep -vE "^WARNING: Location 'file:" .state/setup-pip.log | tail -40 >&2
        echo "setup: pip $* failed (full log: .state/setup-pip.log)" >&2
        return 1
    fi
}
: >.state/setup-pip.log
pipq install -q --upgrade pip
# torch first, from the pinned CPU build; everything else is constrained to keep it.
pipq install -q torch==2.13.0
pipq install -q -c constraints.txt -e ".[dev]"
echo "setup: .venv ready ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
# The drape check's warp/newton and numba kernels compile once into .state/ (~75 s cold, ~10 s warm), here
# rather than inside the first `dvc repro` or test session; a failure only means they compile on first use.
if .venv/bin/garmage warm-up >.state/setup-warm-up.log 2>&1; then
    echo "setup: kernels ready $(tail -1 .state/setup-warm-up.log)"
else
    echo "setup: kernel warm-up failed, they compile on first use ($(tail -1 .state/setup-warm-up.log))" >&2
fi

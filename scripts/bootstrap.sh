#!/usr/bin/env bash
# Create/refresh the project's virtual environment idempotently.
# Installs the apt package libusb-1.0-0 when missing (as root), pins torch to the
# CPU wheel that lies on this machine's disk, then installs the project with its
# dev extra in editable mode (dev = all, i.e. the daemon and trainer extras, plus the
# test and lint tools) and compiles the numba kernels (trainer.topology.warmup).
set -euo pipefail
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "bootstrap: installing libusb-1.0-0 (needed by pyrealsense2 and open3d)"
    apt-get install -y libusb-1.0-0 >/dev/null 2>&1 || { apt-get update >/dev/null && apt-get install -y libusb-1.0-0 >/dev/null; }
  else
    echo "bootstrap: libusb-1.0-0 is missing; install it with: sudo apt-get install -y libusb-1.0-0" >&2
    exit 1
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "bootstrap: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
# pip's notes about this machine's unused local index paths are noise: filter them.
quiet() { "$@" 2>&1 | { grep -v "^WARNING: Location 'file:" || true; }; return "${PIPESTATUS[0]}"; }
quiet "$VENV/bin/python" -m pip install -q --upgrade pip
# torch first, pinned: an unpinned torch pulls a multi-GB CUDA build.
if ! "$VENV/bin/python" -c 'import torch, sys; sys.exit(0 if torch.__version__.startswith("2.13.0") else 1)' 2>/dev/null; then
  echo "bootstrap: installing torch==2.13.0 (CPU)"
  quiet "$VENV/bin/python" -m pip install -q torch==2.13.0
fi
echo "bootstrap: installing topo-nbv[dev]"
quiet "$VENV/bin/python" -m pip install -q -e '.[dev]'
# Compile the Betti engine's numba kernels into numba's disk cache now rather than at a
# user's first command (about 15 s the first time, under a second once cached).
"$VENV/bin/python" -m trainer.topology.warmup

#!/usr/bin/env bash
# The main job on the emulated rig (grown by each issue into capture -> train -> evaluate).
set -euo pipefail
OUT=${DEMO_OUT:-demo-out}
echo "demo: not yet wired" >&2
exit 1

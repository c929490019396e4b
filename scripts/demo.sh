#!/usr/bin/env bash
# The main job on the emulated rig: the NBV benchmark at its demo size (capture one
# object of every catalogue family -> verify -> TUR views -> Betti hash table ->
# cross-validated training over the development families -> one evaluation on the test
# families, single step and multi-view), then a look at the recordings and one
# prediction with the CLIs a user would run on a real rig, and a live episode (the rig
# server and the explorer choosing six views). A rerun reuses what is done.
#
# The benchmark's sizes (bench/nbv_bench.py --size demo|medium|paper) are the same
# pipeline; demo keeps it to minutes: one object per family, an 8 x 4 grid (the paper's
# is 20 x 10), 100 poses per object (the paper's 5,000+) and the D415's 848x480 mode.
set -euo pipefail

OUT=${DEMO_OUT:-demo-out}
SIZE=${DEMO_SIZE:-demo}
PY=${PYTHON:-python}

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }
start=$(date +%s)
mkdir -p "$OUT"

step "1/4 the NBV benchmark, size $SIZE (capture, views, hash table, k-fold training, test families)"
"$PY" bench/nbv_bench.py --size "$SIZE" -o "$OUT" --no-progress

REC="$OUT/recordings"
step "2/4 inspect and verify the recordings"
nbv-rec ls "$REC"
nbv-rec verify "$REC"
test_obj=$(find "$REC" -mindepth 1 -maxdepth 1 -type d -name 'torus_knot' | head -n 1)
test_obj=${test_obj:-$(find "$REC" -mindepth 1 -maxdepth 1 -type d ! -name '.*' | head -n 1)}
nbv-rec info "$test_obj" | head -n 20
nbv-rec plot "$test_obj" -o "$OUT/poses-$(basename "$test_obj").png"

step "3/4 predict the next best view of one capture of a test object (the paper network)"
session=$(find "$test_obj" -mindepth 1 -maxdepth 1 -type d | head -n 1)
nbv-train predict --model "$OUT/report/models/paper-final.pt" --recording "$session" --capture 0

step "4/4 a live episode: the emulated rig served over its socket, six views chosen by the paper network"
rm -rf "$OUT/explore"
nbv-train explore --sim --object "$(basename "$test_obj")" --model "$OUT/report/models/paper-final.pt" \
    --views 6 -o "$OUT/explore" --sim-arg=--camera-config=firmware_config/camera/d415-848x480.toml

echo
echo "demo: done in $(( $(date +%s) - start )) s; report: $OUT/report/report.md"

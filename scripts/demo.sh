#!/usr/bin/env bash
# The main job on the emulated rig: capture -> verify -> TUR -> Betti hash -> train ->
# evaluate (held-out object) -> predict. Every stage is a console script a user would
# run on a real rig too; only --sim and the reduced sizes below differ.
#
# Sizes are chosen so a newcomer's run takes minutes, not hours: a coarse
# yaw x pitch grid (the paper's is 20 x 10 = 200 actions) and a few hundred poses per
# object (the paper's is 5,000+). Override any of them from the environment.
set -euo pipefail

OUT=${DEMO_OUT:-demo-out}
OBJECTS=${DEMO_OBJECTS:-"perforated_cube mug bracket"}
HELDOUT=${DEMO_HELDOUT:-torus_knot}
POSES=${DEMO_POSES:-200}
YAW_BUCKETS=${DEMO_YAW_BUCKETS:-8}
PITCH_BUCKETS=${DEMO_PITCH_BUCKETS:-4}
CYCLES=${DEMO_CYCLES:-40}
BATCHES=${DEMO_BATCHES:-64}
SEED=${DEMO_SEED:-0}
# 848x480 instead of 1280x720: ~1 mm point spacing, ~8x cheaper Betti numbers.
CAMERA_CONFIG=${DEMO_CAMERA_CONFIG:-firmware_config/camera/d415-848x480.toml}

REC="$OUT/recordings"
STORE="$OUT/viewstore"
DB="$OUT/betti.sqlite"
MODEL="$OUT/model.pt"
REPORT="$OUT/report"
GRID=(--yaw-buckets "$YAW_BUCKETS" --pitch-buckets "$PITCH_BUCKETS")

step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }
start=$(date +%s)
mkdir -p "$OUT"

step "1/7 capture on the emulated rig: $OBJECTS $HELDOUT ($POSES poses each)"
for obj in $OBJECTS $HELDOUT; do
  # Re-running resumes: a finished session is left as it is.
  nbv-capture run --sim --sim-speed 100 --object "$obj" --poses "$POSES" --seed "$SEED" \
    --camera-config "$CAMERA_CONFIG" --out "$REC" --no-fsync --no-progress
done

step "2/7 inspect and verify the recordings"
nbv-rec ls "$REC"
nbv-rec verify "$REC"
nbv-rec plot "$REC/$HELDOUT" -o "$OUT/poses-$HELDOUT.png"

step "3/7 TUR: register every bucket's representative view ($YAW_BUCKETS x $PITCH_BUCKETS grid)"
nbv-train views build --recordings "$REC" --store "$STORE" "${GRID[@]}"

step "4/7 Betti hash table: every view and every unordered pair of views"
nbv-train hash --recordings "$REC" --store "$STORE" --db "$DB" "${GRID[@]}" --no-progress

step "5/7 train the bandit policy (paper protocol, $CYCLES cycles of $BATCHES + $BATCHES batches)"
nbv-train train --db "$DB" -o "$MODEL" --heldout-objects "$HELDOUT" --seed "$SEED" \
  --cycles "$CYCLES" --train-batches "$BATCHES" --test-batches "$BATCHES"

step "6/7 evaluate against baselines (held-out views and the held-out object $HELDOUT)"
nbv-train eval --model "$MODEL" --db "$DB" --view-store "$STORE" -o "$REPORT" -q

step "7/7 predict the next best view of one capture of the held-out object"
session=$(find "$REC/$HELDOUT" -mindepth 1 -maxdepth 1 -type d | head -n 1)
nbv-train predict --model "$MODEL" --recording "$session" --capture 0

echo
echo "demo: done in $(( $(date +%s) - start )) s; report: $REPORT/report.md"

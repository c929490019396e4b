#!/usr/bin/env bash
# One install per program (#20), checked end to end (`make extras`, run by .ci/run):
#
#   1. builds the project's wheel once from a copy of the working tree (tracked and
#      untracked files, not the ignored ones), so that nothing is written here and no
#      venv can import from the checkout;
#   2. base: a fresh venv with topo-nbv alone (the recording format): `nbv-rec ls`,
#      `verify`, `info` and `plot` work on the installed sample recording; `nbv-rec
#      export` (open3d), `nbv-capture` and `nbv-train` refuse, naming their extras;
#   3. daemon: a fresh venv with only topo-nbv[daemon]: torch, numba and scikit-learn are
#      absent; every catalogue mesh builds; `nbv-capture run --sim` records 5 poses of the
#      mug; `nbv-rec ls`, `verify` and `export` read them; `nbv-train` refuses with the
#      'trainer' extra's message;
#   4. trainer: a fresh venv with torch==2.13.0 (pinned and first: an unpinned torch pulls
#      a multi-GB CUDA build) and topo-nbv[trainer]: dynamixel-sdk and pyrealsense2 are
#      absent; `nbv-train views build` on the installed sample recording, `nbv-rec export`
#      of one of its clouds and `nbv-train betti` on it work, and `nbv-train predict` with
#      the shipped model when the wheel has one (trainer/pretrained/*.npz); `nbv-capture`
#      refuses with the 'daemon' extra's message.
#
# The venvs are plain `python3 -m venv` (no system site packages) under a temporary
# directory, removed at the end (KEEP=1 keeps it and prints where). The trainer's venv
# installs while the base's and the daemon's are checked (pip is mostly one core and the
# disk); pip's cache (or a local index)
# saves the downloads, --no-compile the byte-compilation of what is installed.
# REF=HEAD checks a commit (git archive) instead of the working tree.
#   PYTHON=python3.11 KEEP=1 REF=HEAD ./scripts/check_extras.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
# Under /dev/shm when it has room (the venvs take about 4 GB; removing that many files
# from a disk mounted with online discard took minutes here), else under $TMPDIR or
# /tmp; CHECK_EXTRAS_TMP chooses.
if [ -z "${CHECK_EXTRAS_TMP:-}" ]; then
  CHECK_EXTRAS_TMP=${TMPDIR:-/tmp}
  shm_free_kb=$(df -Pk /dev/shm 2>/dev/null | awk 'NR == 2 { print $4 }')
  mem_free_kb=$(awk '/^MemAvailable:/ { print $2 }' /proc/meminfo 2>/dev/null)
  if [ "${shm_free_kb:-0}" -gt 8000000 ] && [ "${mem_free_kb:-0}" -gt 12000000 ]; then
    CHECK_EXTRAS_TMP=/dev/shm
  fi
fi
TMP=$(mktemp -d "$CHECK_EXTRAS_TMP/check-extras.XXXXXX")
export TMPDIR=$TMP  # pip's build and unpack directories too
# the catalogue's mesh cache (default ~/.cache/topo-nbv) is shared between installs: the
# daemon's venv builds its own meshes
export TOPO_NBV_CACHE_DIR=$TMP/mesh-cache
if [ "${KEEP:-0}" = "1" ]; then
  trap 'echo "check_extras: kept $TMP"' EXIT
else
  trap 'rm -rf "$TMP"' EXIT
fi
start=$(date +%s)
last=$start
step() {  # step NAME: the seconds since the previous step, then the next one's name
  local now; now=$(date +%s)
  [ -z "${current:-}" ] || printf 'check_extras: %-58s %4d s\n' "$current" $((now - last))
  current=$1; last=$now
}
fail() { echo "check_extras: FAILED: $*" >&2; exit 1; }
# pip's notes about this machine's unused local index paths are noise: filter them.
quiet() { "$@" 2>&1 | { grep -v "^WARNING: Location 'file:" || true; }; return "${PIPESTATUS[0]}"; }
PIP_OPTS=(-q --no-compile --disable-pip-version-check)
# none of the modules "$@" is installed in the venv whose python is $PY
absent() { "$PY" - "$@" <<'EOF'
import importlib.util, sys
found = [m for m in sys.argv[1:] if importlib.util.find_spec(m) is not None]
sys.exit(f"installed, but must not be: {', '.join(found)}" if found else 0)
EOF
}
# the program "$1" of the venv refuses with exit 2 and names extra "$2"
refuses() {
  local out code=0
  out=$("$BIN/$1" --help 2>&1) || code=$?
  [ "$code" = 2 ] || fail "$1 --help exited $code, not 2 (missing extra): $out"
  case $out in
    *"needs the '$2' extra: pip install 'topo-nbv[$2]'"*) echo "  $1: $out" ;;
    *) fail "$1 --help does not name the '$2' extra: $out" ;;
  esac
}
# the installed package's directory of module "$1" (site-packages, not the checkout)
installed() {
  local dir
  dir=$("$PY" -c "import importlib, pathlib, sys; print(pathlib.Path(importlib.import_module(sys.argv[1]).__file__).parent)" "$1")
  case $dir in "$TMP"/*/site-packages/*) echo "$dir" ;; *) fail "$1 is imported from $dir" ;; esac
}

session() { local d; for d in "$1"/*/; do echo "${d%/}"; return; done; fail "no session in $1"; }

step "source copy and wheel"
mkdir -p "$TMP/src" "$TMP/dist"
if [ -n "${REF:-}" ]; then  # a commit instead of the working tree
  git archive "$REF" | tar -xf - -C "$TMP/src"
else
  git ls-files -co --exclude-standard -z \
    | while IFS= read -r -d '' f; do [ -e "$f" ] && printf '%s\0' "$f"; done \
    | tar --null -T - -cf - | tar -xf - -C "$TMP/src"
fi
"$PYTHON" -m venv "$TMP/daemon"  # its pip builds the wheel
quiet "$TMP/daemon/bin/python" -m pip wheel -q --disable-pip-version-check --no-deps "$TMP/src" -w "$TMP/dist"
WHEEL=$(ls "$TMP"/dist/topo_nbv-*.whl)
step ""
cd "$TMP"  # no checkout on the path: the programs run from site-packages

base_checks() {
  step "base: venv, pip install topo-nbv (no extra)"
  "$PYTHON" -m venv "$TMP/base"
  BIN=$TMP/base/bin PY=$TMP/base/bin/python
  quiet "$PY" -m pip install "${PIP_OPTS[@]}" "$WHEEL"

  step "base: nbv-rec ls, verify, info, plot (the installed sample)"
  local samples
  samples=$(installed recordings)/samples
  "$BIN/nbv-rec" ls "$samples" >/dev/null
  "$BIN/nbv-rec" verify "$samples" >/dev/null
  "$BIN/nbv-rec" info "$samples" >/dev/null
  "$BIN/nbv-rec" plot "$samples" -o "$TMP/sample-poses.png" >/dev/null
  local out code=0
  out=$("$BIN/nbv-rec" export "$(session "$samples/mug")" --capture 0 --format ply \
    -o "$TMP/base.ply" 2>&1) || code=$?
  case "$code $out" in
    "2 nbv-rec export needs the 'daemon' or 'trainer' extras"*) echo "  nbv-rec export: $out" ;;
    *) fail "nbv-rec export without open3d: exit $code: $out" ;;
  esac
  refuses nbv-capture daemon
  refuses nbv-train trainer
}

daemon_checks() {
  base_checks
  BIN=$TMP/daemon/bin PY=$TMP/daemon/bin/python
  step "daemon: pip install topo-nbv[daemon]"
  quiet "$PY" -m pip install "${PIP_OPTS[@]}" "$WHEEL[daemon]"

  step "daemon: torch, numba, scikit-learn absent"
  absent torch numba sklearn ripser
  local fw samples
  fw=$(installed firmware_config)
  samples=$(installed recordings)/samples

  step "daemon: every catalogue object's mesh builds"
  "$PY" -c 'from daemon.sim import catalogue as c; [c.mesh_arrays(n) for n in c.object_names()]'

  step "daemon: nbv-capture run --sim (5 poses of the mug, 848x480)"
  "$BIN/nbv-capture" run --sim --object mug --poses 5 --out "$TMP/captures" \
    --camera-config "$fw/camera/d415-848x480.toml" --no-fsync --no-progress

  step "daemon: nbv-rec ls, verify, export"
  "$BIN/nbv-rec" ls "$TMP/captures"
  "$BIN/nbv-rec" verify "$TMP/captures"
  "$BIN/nbv-rec" ls "$samples" >/dev/null
  "$BIN/nbv-rec" export "$(session "$TMP/captures/mug")" --capture 0 --format ply \
    -o "$TMP/captured-0.ply"
  [ -s "$TMP/captured-0.ply" ] || fail "nbv-rec export wrote no $TMP/captured-0.ply"
  refuses nbv-train trainer
  step ""
}

trainer_checks() {
  step "trainer: venv, torch==2.13.0, pip install topo-nbv[trainer]"
  "$PYTHON" -m venv "$TMP/trainer"
  BIN=$TMP/trainer/bin PY=$TMP/trainer/bin/python
  quiet "$PY" -m pip install "${PIP_OPTS[@]}" torch==2.13.0
  quiet "$PY" -m pip install "${PIP_OPTS[@]}" "$WHEEL[trainer]"
  "$PY" -c 'import importlib.metadata as m, sys; v = m.version("torch"); sys.exit(0 if v.startswith("2.13.0") else f"torch {v}, not 2.13.0")'

  step "trainer: dynamixel-sdk, pyrealsense2 absent"
  absent dynamixel_sdk pyrealsense2
  local samples pretrained
  samples=$(installed recordings)/samples
  pretrained=$(installed trainer.pretrained)

  step "trainer: nbv-train views build (the installed sample)"
  "$BIN/nbv-train" views build --recordings "$samples" --store "$TMP/views"

  step "trainer: nbv-rec export, nbv-train betti (numba compiles)"
  "$BIN/nbv-rec" export "$(session "$samples/mug")" --capture 0 --format ply \
    -o "$TMP/sample-0.ply"
  "$BIN/nbv-train" betti "$TMP/sample-0.ply" --json
  if compgen -G "$pretrained/*.npz" >/dev/null; then
    step "trainer: nbv-train predict (the shipped model)"
    "$BIN/nbv-train" predict --recording "$(session "$samples/mug")" --capture 0 --top-k 3
  else
    echo "  (no trainer/pretrained/*.npz in the wheel: predict with the shipped model not run)"
  fi
  refuses nbv-capture daemon
  step ""
}

# The trainer's venv installs in the background while the daemon's is checked (pip is
# mostly one core and the disk); its output is printed after the daemon's.
(trainer_checks) >"$TMP/trainer.log" 2>&1 &
trainer_pid=$!
(daemon_checks) &  # a job of its own too, so that set -e stops it at its first failure
daemon_pid=$!
daemon_ok=0
wait "$daemon_pid" || daemon_ok=$?
trainer_ok=0
wait "$trainer_pid" || trainer_ok=$?
cat "$TMP/trainer.log"
[ "$daemon_ok" = 0 ] || fail "the daemon's checks (exit $daemon_ok)"
[ "$trainer_ok" = 0 ] || fail "the trainer's checks (exit $trainer_ok)"

echo "check_extras: venvs: base $(du -sh "$TMP/base" | cut -f1), daemon $(du -sh "$TMP/daemon" | cut -f1), trainer $(du -sh "$TMP/trainer" | cut -f1)"
echo "check_extras: passed in $(( $(date +%s) - start )) s"

"""Capture daemon benchmark on the emulated rig: throughput, own overhead, steady memory.

Runs the real sampling loop (:class:`daemon.session.loop.CaptureSession`) in this process
against the emulated rig (dynamixel-sdk driving the motor emulator process on a pty, and
the simulated D415 rendering a catalogue object), with the real MCAP writer.

Figures printed:

* captures per second at a sim speed high enough that motion is not the bottleneck;
* where each capture's wall time goes: moving (driver + emulated motion), grabbing
  (render + D415 noise + librealsense filters and point cloud + crop), and the daemon's
  own overhead = everything else (schedule, building the Capture, MCAP encoding and
  compression, write + fsync, status file, sd_notify, bookkeeping). Target: < 30 ms;
* resident memory (VmRSS) over the run: growth after warm-up, and the slope of a
  least-squares line through the samples (MB per 1,000 captures).

    .venv/bin/python bench/capture_bench.py            # 2,000 captures at 1280x720
    .venv/bin/python bench/capture_bench.py --quick    # 200 captures at 320x180
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from daemon.cli_object import ObjectChoice  # noqa: E402
from daemon.running import (  # noqa: E402
    RigOptions,
    prepare_rig,
    running_capture,
    session_config,
)
from daemon.schedule import ScheduleKind  # noqa: E402
from daemon.session.config import SessionConfig  # noqa: E402
from daemon.session.writer import CaptureWriter, default_writer_factory  # noqa: E402
from recordings.types import Capture, SessionMeta  # noqa: E402

OVERHEAD_TARGET_S = 0.030
MEMORY_GROWTH_LIMIT_MB = 5.0


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Probe:
    """Write times and memory samples, collected by a thin writer wrapper."""

    def __init__(self, rss_every: int) -> None:
        self.rss_every = rss_every
        self.write_s: list[float] = []
        self.rss: list[tuple[int, float]] = []


def writer_factory(probe: Probe):  # type: ignore[no-untyped-def]
    class ProbedWriter:
        def __init__(self, session_dir: Path, meta: SessionMeta, cfg: SessionConfig) -> None:
            self.inner = default_writer_factory(session_dir, meta, cfg)
            self.n = 0

        def write_capture(self, capture: Capture) -> None:
            t0 = time.perf_counter()
            self.inner.write_capture(capture)
            t1 = time.perf_counter()
            probe.write_s.append(t1 - t0)
            self.n += 1
            if self.n % probe.rss_every == 0:
                probe.rss.append((self.n, rss_mb()))

        def close(self) -> None:
            self.inner.close()

    def make(session_dir: Path, meta: SessionMeta, cfg: SessionConfig) -> CaptureWriter:
        return ProbedWriter(session_dir, meta, cfg)

    return make


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="200 captures at 320x180 (seconds)")
    ap.add_argument("--captures", type=int, default=None, help="default 2000 (200 quick)")
    ap.add_argument("--width", type=int, default=None, help="depth width (default 1280)")
    ap.add_argument("--height", type=int, default=None, help="depth height (default 720)")
    ap.add_argument("--sim-speed", type=float, default=1000.0)
    ap.add_argument("--object", default="bunny")
    ap.add_argument("--no-fsync", action="store_true", help="do not fsync every capture")
    ap.add_argument("--no-pipeline", action="store_true",
                    help="write each capture before the next move (no writer thread)")
    ap.add_argument("--out", type=Path, default=None, help="recording root (default: tmp)")
    args = ap.parse_args()
    n = args.captures or (200 if args.quick else 2000)
    width = args.width or (320 if args.quick else 1280)
    height = args.height or (180 if args.quick else 720)

    # the daemon's own wiring (locks, signal handlers, the emulated rig with the object
    # mounted as `nbv-capture run --sim` mounts it), at the bench's frame size
    prepared = prepare_rig(RigOptions(
        choice=ObjectChoice(args.object, None, None, False, "random"), seed=1, sim=True,
        sim_speed=args.sim_speed))
    cam = prepared.camera_cfg
    cam = dataclasses.replace(cam, stream=dataclasses.replace(cam.stream, width=width,
                                                              height=height))
    prepared = dataclasses.replace(prepared, camera_cfg=cam)
    probe = Probe(rss_every=max(1, n // 40))
    tmp = tempfile.TemporaryDirectory(prefix="capture-bench-")
    out = args.out or Path(tmp.name)
    print(f"capture bench: {n} captures of {args.object!r} at {width}x{height}, sim speed "
          f"{args.sim_speed:g}, fsync {'off' if args.no_fsync else 'on'}, writes "
          f"{'inline' if args.no_pipeline else 'pipelined'}, out {out}")
    cfg = session_config(prepared, out, poses=n, schedule=ScheduleKind.UNIFORM,
                         fsync=not args.no_fsync, pipeline_writes=not args.no_pipeline,
                         status_interval_s=1.0)
    with running_capture(prepared, cfg, lock_dir=out / ".locks", run_dir=out / "run",
                         writer_factory=writer_factory(probe)) as capture:
        t0 = time.perf_counter()
        result = capture.session.run()
        wall = time.perf_counter() - t0
    if result.completed != n:
        print(f"FAILED: only {result.completed}/{n} captures ({result.reason})")
        return 1

    tm = result.timing
    overhead = list(tm.samples)  # per capture: loop time not moving, settling, grabbing
    loop_rate = tm.n / tm.total_s
    print(f"  wall time {wall:.1f} s including connect; loop {tm.total_s:.1f} s for {tm.n} "
          f"captures = {loop_rate:.1f} captures/s ({1000 * tm.total_s / tm.n:.1f} ms each)")
    where = "in the writer thread, overlapping the next view" if not args.no_pipeline else \
        "part of the overhead"
    print(f"  per capture (mean): move {1000 * tm.per_pose(tm.move_s):.1f} ms, grab/render "
          f"{1000 * tm.per_pose(tm.grab_s):.1f} ms, write {1000 * tm.per_pose(tm.write_s):.1f} "
          f"ms ({where})")
    mean_ovh = tm.per_pose(tm.overhead_s)
    print(f"  daemon overhead per capture: mean {1000 * mean_ovh:.1f} ms, median "
          f"{1000 * pct(overhead, 50):.1f} ms, p95 {1000 * pct(overhead, 95):.1f} ms, "
          f"max {1000 * max(overhead):.1f} ms  (target < {1000 * OVERHEAD_TARGET_S:.0f} ms: "
          f"{'OK' if mean_ovh < OVERHEAD_TARGET_S else 'MISSED'})")
    print(f"  write (encode + compress + flush{'' if args.no_fsync else ' + fsync'}): median "
          f"{1000 * statistics.median(probe.write_s):.1f} ms, p95 "
          f"{1000 * pct(probe.write_s, 95):.1f} ms")
    size_mb = sum(p.stat().st_size for p in cfg.session_dir.glob("segment-*.mcap")) / 2**20
    print(f"  recording: {size_mb:.1f} MB in {len(list(cfg.session_dir.glob('segment-*')))} "
          f"segment(s), {1024 * size_mb / n:.0f} kB per capture")
    warm = [(i, r) for i, r in probe.rss if i >= n // 10]
    if len(warm) >= 2:
        xs = np.array([i for i, _ in warm], dtype=float)
        ys = np.array([r for _, r in warm])
        slope = float(np.polyfit(xs, ys, 1)[0]) * 1000.0
        growth = ys[-1] - ys[0]
        print(f"  memory (VmRSS): {ys[0]:.1f} MB after {int(xs[0])} captures -> {ys[-1]:.1f} "
              f"MB after {int(xs[-1])}: growth {growth:+.1f} MB, slope {slope:+.2f} MB per "
              f"1,000 captures (limit {MEMORY_GROWTH_LIMIT_MB:g} MB: "
              f"{'OK' if growth < MEMORY_GROWTH_LIMIT_MB else 'MISSED'})")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Write and read throughput of the recording format.

Each capture is a 1280x720 z16 depth frame (1.84 MB raw) plus a 20k-point float32 cloud
(240 kB) of a synthetic scene with sensor-like noise, written with
``recordings.writer.SessionWriter`` (one chunk per capture) and read back with
``recordings.reader.open_session(...).captures()``. The issue's target: the writer
sustains >= 20 captures/s with compression on.

    .venv/bin/python bench/recordings_bench.py            # 100 captures per case
    .venv/bin/python bench/recordings_bench.py --quick    # 12 captures per case

MB/s counts the raw payload (depth + cloud bytes), not the file size.
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recordings.layout import list_segments
from recordings.reader import open_session
from recordings.synthetic import demo_intrinsics, demo_meta, make_demo_capture
from recordings.types import Capture
from recordings.writer import SessionWriter

WIDTH, HEIGHT, POINTS = 1280, 720, 20_000
TARGET_CAPTURES_PER_S = 20.0


@dataclass(frozen=True)
class Case:
    compression: str
    fsync: bool


@dataclass(frozen=True)
class Result:
    case: Case
    captures: int
    payload_mb: float
    file_mb: float
    write_s: float
    read_s: float  # with depth frames decoded
    read_cloud_s: float  # clouds and metadata only (the trainer's usual pass)

    def row(self) -> str:
        n = self.captures
        return (
            f"{self.case.compression:>5} {'on' if self.case.fsync else 'off':>5} "
            f"{n / self.write_s:>9.1f} {self.payload_mb / self.write_s:>8.1f} "
            f"{n / self.read_s:>9.1f} {self.payload_mb / self.read_s:>8.1f} "
            f"{n / self.read_cloud_s:>9.1f} "
            f"{self.file_mb / n:>8.3f} {self.payload_mb / self.file_mb:>6.2f}"
        )


def _fs_type(path: Path) -> str:
    best, kind = "", "?"
    try:
        for line in Path("/proc/mounts").read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3 and str(path.resolve()).startswith(parts[1]) and \
                    len(parts[1]) > len(best):
                best, kind = parts[1], parts[2]
    except OSError:
        pass
    return kind


def make_captures(k: int, seed: int) -> list[Capture]:
    rng = np.random.default_rng(seed)
    intr = demo_intrinsics(WIDTH, HEIGHT)
    return [make_demo_capture(i, rng, intrinsics=intr, n_points=POINTS) for i in range(k)]


def run_case(case: Case, pool: list[Capture], n: int, workdir: Path) -> Result:
    d = workdir / f"{case.compression}-{'fsync' if case.fsync else 'nofsync'}" / "s"
    meta = demo_meta("bench", planned_poses=n, intrinsics=pool[0].intrinsics)
    caps = [dataclasses.replace(pool[i % len(pool)], index=i) for i in range(n)]
    payload = sum(c.points_m.nbytes + (c.depth.nbytes if c.depth is not None else 0)
                  for c in caps) / 1e6
    t0 = time.perf_counter()
    with SessionWriter(d, meta, fsync=case.fsync, compression=case.compression,
                       captures_per_segment=50) as w:
        for c in caps:
            w.write_capture(c)
    write_s = time.perf_counter() - t0
    file_mb = sum(p.stat().st_size for p in list_segments(d)) / 1e6

    t0 = time.perf_counter()
    got = sum(1 for _ in open_session(d).captures(load_depth=True))
    read_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    got_cloud = sum(1 for _ in open_session(d).captures(load_depth=False))
    read_cloud_s = time.perf_counter() - t0
    if got != n or got_cloud != n:
        raise SystemExit(f"read back {got}/{got_cloud} of {n} captures in {d}")
    shutil.rmtree(d.parent)
    return Result(case, n, payload, file_mb, write_s, read_s, read_cloud_s)


def zstd_levels(capture: Capture) -> list[str]:
    """Raw zstandard speed on one capture's payload (mcap's writer uses level 3)."""
    import zstandard

    assert capture.depth is not None
    data = capture.depth.tobytes() + capture.points_m.tobytes()
    lines = []
    for level in (1, 3, 6):
        comp = zstandard.ZstdCompressor(level=level)
        t0 = time.perf_counter()
        reps = 5
        for _ in range(reps):
            out = comp.compress(data)
        dt = (time.perf_counter() - t0) / reps
        lines.append(f"  zstd level {level}: {dt * 1e3:6.1f} ms/capture, ratio "
                     f"{len(data) / len(out):.2f}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="12 captures per case (seconds)")
    ap.add_argument("-n", type=int, default=None, help="captures per case")
    ap.add_argument("--dir", type=Path, default=None, help="where to write (default: a temp "
                    "dir); fsync figures depend on its file system")
    args = ap.parse_args()
    n = args.n or (12 if args.quick else 100)
    base = args.dir or Path(tempfile.gettempdir())
    base.mkdir(parents=True, exist_ok=True)
    workdir = Path(tempfile.mkdtemp(prefix="recordings-bench-", dir=base))
    pool = make_captures(4, seed=0)
    print(f"recordings bench: {n} captures per case, each {WIDTH}x{HEIGHT} z16 depth + "
          f"{POINTS} points; writing to {workdir} ({_fs_type(workdir)})")
    cases = [Case("zstd", True), Case("zstd", False), Case("lz4", True),
             Case("none", True), Case("none", False)]
    print(f"{'comp':>5} {'fsync':>5} {'write/s':>9} {'wMB/s':>8} {'read/s':>9} {'rMB/s':>8} "
          f"{'cloud/s':>9} {'MB/cap':>8} {'ratio':>6}")
    print("  (write/s, read/s: captures per second; cloud/s: read without depth frames)")
    results = []
    try:
        for case in cases:
            r = run_case(case, pool, n, workdir)
            results.append(r)
            print(r.row(), flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    print("raw compression of one capture's payload:")
    for line in zstd_levels(pool[0]):
        print(line)
    z = next(r for r in results if r.case == Case("zstd", True))
    rate = z.captures / z.write_s
    verdict = "meets" if rate >= TARGET_CAPTURES_PER_S else "MISSES"
    print(f"writer, zstd + fsync: {rate:.1f} captures/s ({verdict} the target of "
          f"{TARGET_CAPTURES_PER_S:.0f} captures/s)")


if __name__ == "__main__":
    main()

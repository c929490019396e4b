"""The fault campaign of issue 19 (recordings and trainer classes) as a rerunnable program.

Every case damages an input on purpose and checks what the code does with it:

* **clean**: the expected outcome: every complete capture read back identical to what was
  written (a damaged one skipped and reported), or a one-line error message with the
  expected exit status;
* **traceback**: an exception escaped (or a CLI ended with one);
* **hung**: the case did not finish within its time limit;
* **lost/dup/wrong**: a complete capture that should have been read was not, was read
  twice, or was read with other content, or damage went unreported (a damaged file
  that ``verify`` calls OK, a bad cloud that gives numbers).

Fault classes: truncation of a segment at random offsets; single-byte flips inside
chunks; single-byte flips in the metadata/attachment preamble of one segment of a
two-segment session; malformed cloud files given to ``nbv-train betti``; bad command
line arguments of ``nbv-rec`` and ``nbv-train``. (The daemon's classes, kills, serial
and camera faults, live with the daemon.)

    .venv/bin/python bench/fault_matrix.py            # >= 50 cases per class
    .venv/bin/python bench/fault_matrix.py --quick    # a few per class (the test driver)
    .venv/bin/python bench/fault_matrix.py --json     # the table as JSON
    .venv/bin/python bench/fault_matrix.py --exhaustive  # + every preamble/framing byte

Exit status 0 when no case is a traceback, hung or lost/dup/wrong, else 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import signal
import sqlite3
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

CASE_TIMEOUT_S = 60


class Outcome:
    CLEAN = "clean"
    TRACEBACK = "traceback"
    HUNG = "hung"
    WRONG = "lost/dup/wrong"


class _CaseTimeoutError(Exception):
    pass


class WrongResultError(Exception):
    """A case produced a silently wrong result (raised by the checks)."""


@dataclass
class ClassResult:
    name: str
    cases: int = 0
    counts: dict[str, int] = field(default_factory=lambda: {
        Outcome.CLEAN: 0, Outcome.TRACEBACK: 0, Outcome.HUNG: 0, Outcome.WRONG: 0})
    failures: list[str] = field(default_factory=list)  # first lines of what went wrong

    @property
    def ok(self) -> bool:
        return self.counts[Outcome.CLEAN] == self.cases


@contextlib.contextmanager
def _time_limit(seconds: int) -> Iterator[None]:
    def on_alarm(signum: int, frame: FrameType | None) -> None:
        raise _CaseTimeoutError

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _run_case(res: ClassResult, label: str, case: Callable[[], None]) -> None:
    res.cases += 1
    try:
        with _time_limit(CASE_TIMEOUT_S):
            case()
    except _CaseTimeoutError:
        res.counts[Outcome.HUNG] += 1
        res.failures.append(f"{label}: hung")
    except WrongResultError as exc:
        res.counts[Outcome.WRONG] += 1
        res.failures.append(f"{label}: {exc}")
    except Exception:
        res.counts[Outcome.TRACEBACK] += 1
        res.failures.append(f"{label}: {traceback.format_exc(limit=3).splitlines()[-1]}")
    else:
        res.counts[Outcome.CLEAN] += 1


# --------------------------------------------------------------------------- fixtures
@dataclass(frozen=True)
class Reference:
    session: Path  # a finalized two-segment session
    segment: Path  # its first segment
    originals: dict[int, Any]  # index -> Capture (with depth)
    chunks: tuple[tuple[int, int], ...]  # (start, length) of each chunk of `segment`
    indices: tuple[int, ...]  # capture index of each chunk of `segment`


def make_reference(work: Path, n_captures: int = 8) -> Reference:
    from mcap.reader import make_reader

    from recordings.layout import list_segments
    from recordings.reader import open_session
    from recordings.synthetic import write_demo_session

    d = write_demo_session(work / "rec", "demo", n_captures=n_captures, seed=3, width=32,
                           height=24, n_points=150, failed_every=5,
                           captures_per_segment=n_captures // 2,
                           attachments={"firmware_config/motors/m.toml": b"[yaw]\nid = 2\n"})
    originals = {c.index: c for c in open_session(d).captures(load_depth=True)}
    seg = list_segments(d)[0]
    with seg.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = tuple(sorted((c.chunk_start_offset, c.chunk_length)
                          for c in summary.chunk_indexes))
    return Reference(d, seg, originals, chunks, tuple(range(len(chunks))))


def same_capture(a: Any, b: Any) -> bool:
    fields = ("index", "status", "goal_yaw_ticks", "goal_pitch_ticks", "yaw_ticks",
              "pitch_ticks", "reached_tolerance", "move_duration_s", "stamp_ns",
              "failure_reason")
    if any(getattr(a, f) != getattr(b, f) for f in fields):
        return False
    if not np.array_equal(a.points_m, b.points_m):
        return False
    if (a.depth is None) != (b.depth is None):
        return False
    return a.depth is None or bool(np.array_equal(a.depth, b.depth))


def check_captures(got: Sequence[Any], ref: Reference, must: set[int], may_lose: set[int],
                   what: str) -> None:
    """Every capture read is identical to the original, none twice, and every index of
    ``must`` not in ``may_lose`` is there."""
    seen: set[int] = set()
    for c in got:
        if c.index in seen:
            raise WrongResultError(f"{what}: capture {c.index} read twice")
        seen.add(c.index)
        if c.index not in ref.originals or not same_capture(c, ref.originals[c.index]):
            raise WrongResultError(f"{what}: capture {c.index} differs from what was written")
    lost = sorted(must - may_lose - seen)
    if lost:
        raise WrongResultError(f"{what}: complete capture(s) {lost} lost")


def _cli(main: Any, args: Sequence[str], codes: Sequence[int]) -> str:
    from click.testing import CliRunner

    res = CliRunner().invoke(main, list(args))
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise RuntimeError(f"{' '.join(args)}: {type(res.exception).__name__}: "
                           f"{res.exception}") from res.exception
    if "Traceback" in res.output:
        raise RuntimeError(f"{' '.join(args)}: a traceback in the output")
    if res.exit_code not in codes:
        raise WrongResultError(f"{' '.join(args)}: exit {res.exit_code}, expected {list(codes)}: "
                          f"{res.output.strip()[-200:]}")
    return res.output


# --------------------------------------------------------------------------- classes
def truncation(ref: Reference, work: Path, n: int, rng: np.random.Generator) -> ClassResult:
    from recordings.cli import main as rec_main
    from recordings.reader import read_file
    from recordings.recover import recover_file

    res = ClassResult("truncation at random offsets")
    raw = ref.segment.read_bytes()
    ends = [s + n_ for s, n_ in ref.chunks]
    offsets = sorted(set(rng.integers(0, len(raw), n).tolist()))
    while len(offsets) < n:
        offsets = sorted({*offsets, int(rng.integers(0, len(raw)))})
    for k, off in enumerate(offsets):
        def case(off: int = off, k: int = k) -> None:
            path = work / f"trunc{k}.mcap"
            path.write_bytes(raw[:off])
            expected = {ref.indices[i] for i, e in enumerate(ends) if e <= off}
            got = list(read_file(path, load_depth=True))
            check_captures(got, ref, expected, set(), "read_file")
            if len(got) != len(expected):
                raise WrongResultError(f"read_file: {len(got)} captures, expected {len(expected)}")
            out = work / f"trunc{k}-rec.mcap"
            _cli(rec_main, ["verify", str(path)], (1, 2))
            with contextlib.suppress(Exception):
                out.unlink()
            try:
                r = recover_file(path, out, fsync=False)
            except Exception as exc:
                from recordings.errors import RecordingError

                if isinstance(exc, RecordingError) and not expected:
                    return  # damaged before its metadata, nothing to save: a clean error
                raise
            if r.saved != len(expected):
                raise WrongResultError(f"recover saved {r.saved}, expected {len(expected)}")
            check_captures(list(read_file(out, load_depth=True)), ref, expected, set(),
                           "recovered")
        _run_case(res, f"truncated at {off}", case)
    return res


def _flips(ref: Reference, work: Path, offsets: Sequence[int], name: str, *,
           in_session: bool, footerless_every: int = 0) -> ClassResult:
    from recordings.cli import main as rec_main
    from recordings.errors import RecordingError
    from recordings.layout import list_segments
    from recordings.reader import open_session, read_file
    from recordings.recover import recover_file

    res = ClassResult(name)
    full = ref.segment.read_bytes()
    n_first = len(ref.chunks)
    # a segment whose writer died after its last capture: no summary to resume by
    cut = ref.chunks[-1][0] + ref.chunks[-1][1]
    for k, where in enumerate(offsets):
        footerless = bool(footerless_every) and k % footerless_every == 1
        raw = full[:cut] if footerless else full
        off = where % len(raw)

        def case(off: int = off, k: int = k, raw: bytes = raw) -> None:
            b = bytearray(raw)
            b[off] ^= 1 << (k % 8)
            hit = {ref.indices[i] for i, (s, n_) in enumerate(ref.chunks) if s <= off < s + n_}
            if in_session:
                d = work / f"flip{k}" / "demo" / "s1"
                shutil.copytree(ref.session, d)
                seg, *rest = list_segments(d)
                seg.write_bytes(bytes(b))
                must = set(ref.originals)
                if k % 4 == 3:  # a one-segment session: no other segment to lean on
                    for other in rest:
                        other.unlink()
                    must = set(ref.indices[:n_first])
                got = list(open_session(d).captures(load_depth=True))
                check_captures(got, ref, must, hit, "open_session")
                target = d
            else:
                seg = work / f"flip{k}.mcap"
                seg.write_bytes(bytes(b))
                try:
                    got = list(read_file(seg, load_depth=True))
                except RecordingError:
                    got = []
                    hit = set(ref.indices[:n_first])  # a clean refusal of the whole file
                check_captures(got, ref, set(ref.indices[:n_first]), hit, "read_file")
                target = seg
            # the damage is reported, never laundered
            _cli(rec_main, ["verify", str(target)], (1,))
            out = work / f"flip{k}-rec.mcap"
            try:
                r = recover_file(seg, out, fsync=False)
            except RecordingError:
                return
            copied = list(read_file(out, load_depth=True))
            check_captures(copied, ref, set(), set(), "recovered")
            if r.saved != len(copied):
                raise WrongResultError(f"recover says saved {r.saved}, the copy holds "
                                       f"{len(copied)}")
        _run_case(res, f"flip at {off}" + (" (no footer)" if footerless else ""), case)
    return res


def chunk_flips(ref: Reference, work: Path, n: int, rng: np.random.Generator) -> ClassResult:
    offsets = []
    for k in range(n):
        s, n_ = ref.chunks[k % len(ref.chunks)]
        offsets.append(int(rng.integers(s, s + n_)))
    return _flips(ref, work, offsets, "byte flips in chunks (every other file without footer)",
                  in_session=False, footerless_every=2)


def metadata_flips(ref: Reference, work: Path, n: int, rng: np.random.Generator) -> ClassResult:
    first_chunk = ref.chunks[0][0]
    offsets = sorted(int(o) for o in rng.choice(np.arange(0, first_chunk), n, replace=False))
    return _flips(ref, work, offsets, "byte flips in metadata/header/attachments (half "
                  "without footer, a quarter in one-segment sessions)", in_session=True,
                  footerless_every=2)


def exhaustive_flips(ref: Reference, work: Path) -> list[ClassResult]:
    """Every byte of the preamble, and the first 64 and last 40 bytes of every chunk
    plus the 60 after it (its message indexes), each flipped once."""
    (work / "preamble").mkdir(parents=True, exist_ok=True)
    (work / "frames").mkdir(parents=True, exist_ok=True)
    frames = [s + i for s, n in ref.chunks for i in (*range(64), *range(n - 40, n + 60))]
    return [
        _flips(ref, work / "preamble", list(range(ref.chunks[0][0])),
               "every preamble byte flipped (exhaustive)", in_session=True,
               footerless_every=2),
        _flips(ref, work / "frames", frames, "chunk framing and message indexes flipped "
               "(exhaustive)", in_session=False, footerless_every=2),
    ]


def malformed_clouds(work: Path, n: int, rng: np.random.Generator) -> ClassResult:
    from trainer.cli import main as train_main
    from trainer.cloudio import read_cloud
    from trainer.errors import CloudFileError

    res = ClassResult("malformed clouds (nbv-train betti)")
    files = _malformed_cloud_files(work / "clouds", rng)
    for k, p in enumerate(files[:n] if n < len(files) else files):
        def case(p: Path = p, k: int = k) -> None:
            try:
                pts = read_cloud(p)
            except CloudFileError as exc:
                if str(p) not in str(exc):
                    raise WrongResultError(f"the message does not name the file: {exc}") from exc
            else:
                raise WrongResultError(f"read {len(pts)} points from a malformed file")
            if k % 5 == 0:  # the CLI on a sample (each call starts the Betti engine)
                out = _cli(train_main, ["betti", str(p)], (2,))
                if str(p) not in out:
                    raise WrongResultError(f"betti's message does not name the file: {out!r}")
        _run_case(res, p.name, case)
    return res


def _malformed_cloud_files(d: Path, rng: np.random.Generator) -> list[Path]:
    import open3d as o3d

    d.mkdir(parents=True, exist_ok=True)
    pts = rng.normal(0.0, 0.05, (200, 3)) + np.array([0.0, 0.0, 0.5])
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(pts)
    sources = []
    for name, ascii_, compressed in (("a.ply", True, False), ("b.ply", False, False),
                                     ("a.pcd", True, False), ("b.pcd", False, False),
                                     ("c.pcd", False, True)):
        p = d / f"src-{name}"
        o3d.io.write_point_cloud(p, pcd, write_ascii=ascii_, compressed=compressed)
        sources.append(p)
    out: list[Path] = []
    for src in sources:
        raw = src.read_bytes()
        marker = b"end_header\n" if src.suffix == ".ply" else b"\nDATA "
        body = raw.index(marker) + len(marker)
        for k, cut in enumerate(rng.integers(body + 1, len(raw) - 20, 7)):
            p = d / f"trunc{k}-{src.name[4:]}"
            p.write_bytes(raw[:int(cut)])
            out.append(p)
        p = d / f"header-{src.name[4:]}"
        p.write_bytes(raw[:body // 2])
        out.append(p)
    for src, old, new in ((sources[0], b"vertex 200", b"vertex 999"),
                          (sources[1], b"vertex 200", b"vertex 999"),
                          (sources[2], b"POINTS 200", b"POINTS 999"),
                          (sources[3], b"POINTS 200", b"POINTS 999"),
                          (sources[4], b"POINTS 200", b"POINTS 999"),
                          (sources[1], b"vertex 200", b"vertex 0"),
                          (sources[1], b"vertex 200", b"vertex -1"),
                          (sources[1], b"vertex 200", b"vertex x"),
                          (sources[1], b"property double x", b"property quad x"),
                          (sources[1], b"binary_little_endian", b"binary_sideways"),
                          (sources[0], b"property double z", b"property double w"),
                          (sources[2], b"FIELDS x y z", b"FIELDS x y"),
                          (sources[3], b"DATA binary", b"DATA zipped"),
                          (sources[2], b"SIZE 8 8 8", b"SIZE 8 8")):
        raw = src.read_bytes()
        if old in raw:
            p = d / f"hdr{len(out)}-{src.name[4:]}"
            p.write_bytes(raw.replace(old, new, 1))
            out.append(p)
    for name, arr in (("nan.npy", [[0.0, np.nan, 0.0]]), ("inf.npy", [[np.inf, 0, 0]]),
                      ("ninf.npy", [[0, -np.inf, 0]]), ("huge.npy", [[0, 0, 1e21]]),
                      ("big.npy", [[1e3, 0, 0]]), ("cols.npy", np.zeros((5, 4))),
                      ("flat.npy", np.zeros(6)), ("empty3.npy", np.zeros((0, 3))),
                      ("str.npy", np.array([["a", "b", "c"]]))):
        p = d / name
        np.save(p, np.asarray(arr))
        out.append(p)
    for name, data in (("zero.ply", b""), ("zero.pcd", b""), ("zero.npy", b""),
                       ("text.ply", b"hello\n"), ("text.pcd", b"hello\n"),
                       ("text.npy", b"hello\n"), ("ply-only.ply", b"ply\n")):
        p = d / name
        p.write_bytes(data)
        out.append(p)
    obj = d / "obj.npy"
    np.savez(obj.with_suffix(".npz"), a=np.zeros((3, 3)))
    obj.with_suffix(".npz").rename(obj)
    out.append(obj)
    return out


def bad_arguments(ref: Reference, work: Path, n: int) -> ClassResult:
    from recordings.cli import main as rec_main
    from trainer.cli import main as train_main

    res = ClassResult("bad CLI arguments (nbv-rec, nbv-train)")
    text = work / "args" / "segment-00000.mcap"
    text.parent.mkdir(parents=True, exist_ok=True)
    text.write_text("not an mcap file\n")
    empty = work / "args" / "empty"
    empty.mkdir(exist_ok=True)
    cloud = work / "args" / "c.npy"
    np.save(cloud, np.random.default_rng(0).normal(0, 0.05, (100, 3)))
    foreign = work / "args" / "app.sqlite"
    with contextlib.closing(sqlite3.connect(foreign)) as c:
        c.execute("CREATE TABLE users (id INTEGER)")
        c.commit()
    seg = str(ref.segment)
    sess = str(ref.session)
    missing = str(work / "args" / "missing")
    exists = work / "args" / "exists.mcap"
    exists.write_bytes(b"x")
    rec: list[tuple[list[str], tuple[int, ...]]] = [
        (["ls", missing], (2,)), (["ls", seg], (2,)), (["info", missing], (2,)),
        (["info", str(text)], (2,)), (["info", str(empty)], (2,)),
        (["info", "--bogus", sess], (2,)),
        (["verify", str(text)], (2,)), (["verify", str(empty)], (2,)), (["verify", missing], (2,)),
        (["recover", seg], (2,)), (["recover", seg, "-o", str(exists)], (1,)),
        (["recover", str(text), "-o", str(work / "args" / "r.mcap")], (2,)),
        (["recover", seg, "-o", seg], (1,)), (["recover", sess, "-o", "x.mcap"], (2,)),
        (["recover", seg, "-o", "y.mcap", "--compression", "brotli"], (2,)),
        (["export", sess, "--capture", "abc", "--format", "ply", "-o", "x.ply"], (2,)),
        (["export", sess, "--capture", "-1", "--format", "ply", "-o",
          str(work / "args" / "x.ply")], (2,)),
        (["export", sess, "--capture", "99", "--format", "ply", "-o",
          str(work / "args" / "x.ply")], (2,)),
        (["export", sess, "--capture", "4", "--format", "ply", "-o",
          str(work / "args" / "x.ply")], (2,)),
        (["export", sess, "--capture", "0", "--format", "xyz", "-o", "x.xyz"], (2,)),
        (["export", sess, "--capture", "0", "--format", "ply", "-o",
          str(work / "args" / "x.txt")], (2,)),
        (["export", sess, "--capture", "0", "--format", "ply"], (2,)),
        (["export", sess, "--capture", "0", "--format", "ply", "--frame", "world", "-o",
          "x.ply"], (2,)),
        (["export", str(text), "--capture", "0", "--format", "ply", "-o",
          str(work / "args" / "t.ply")], (2,)),
        (["plot", missing], (2,)), (["plot", str(empty), "-o", str(work / "args" / "p.png")],
                                    (2,)),
        (["synth", str(work / "args" / "s"), "--object", "bad/name"], (2,)),
        (["synth", str(work / "args" / "s"), "--captures", "-1"], (2,)),
        (["synth", str(work / "args" / "s"), "--points", "x"], (2,)),
        (["synth", str(work / "args" / "s"), "--per-segment", "0"], (2,)),
        (["synth", str(text), "--captures", "1"], (2,)),
        (["clean", missing], (2,)), (["clean", seg], (2,)), (["nonsense"], (2,)),
    ]
    train: list[tuple[list[str], tuple[int, ...]]] = [
        (["betti", str(cloud), "--voxel", "nan"], (2,)),
        (["betti", str(cloud), "--voxel", "inf"], (2,)),
        (["betti", str(cloud), "--voxel", "0"], (2,)),
        (["betti", str(cloud), "--voxel", "-1"], (2,)),
        (["betti", str(cloud), "--alpha", "nan"], (2,)),
        (["betti", str(cloud), "--alpha", "2"], (2,)),
        (["betti", str(cloud), "--radii", "nan"], (2,)),
        (["betti", str(cloud), "--radii", "a,b"], (2,)),
        (["betti", str(cloud), "--radii", "0.003,0.002"], (2,)),
        (["betti", str(cloud), "--radii", "-0.001"], (2,)),
        (["betti", missing + ".npy"], (2,)),
        (["predict", "--model", str(cloud), "--cloud", str(cloud), "--yaw", "inf",
          "--pitch", "2048"], (2,)),
        (["predict", "--model", str(cloud), "--cloud", str(cloud), "--yaw", "2048",
          "--pitch", "nan"], (2,)),
        (["predict", "--model", str(cloud), "--cloud", str(cloud), "--yaw", "2048",
          "--pitch", "2048"], (2,)),
        (["predict", "--model", missing, "--recording", sess, "--capture", "0"], (2,)),
        (["predict", "--model", str(cloud)], (2,)),
        (["train", "--db", str(foreign), "-o", str(work / "args" / "m.pt")], (2,)),
        (["train", "--db", missing, "-o", str(work / "args" / "m.pt")], (2,)),
        (["train", "--db", str(cloud), "-o", str(work / "args" / "m.pt"), "--lr", "nan"], (2,)),
        (["train", "--db", str(cloud), "-o", str(work / "args" / "m.pt"), "--dropout",
          "inf"], (2,)),
        (["train", "-o", str(work / "args" / "m.pt")], (2,)),
        (["train", "--db", str(cloud), "-o", str(work / "args" / "m.pt"), "--seed",
          str(2**64)], (2,)),
        (["train", "--db", str(cloud), "-o", str(work / "args" / "m.pt"), "--cycles",
          "100000000000000000000"], (2,)),
        (["train", "--db", str(cloud), "-o", str(work / "args" / "m.pt"), "--hidden",
          "a,b"], (2,)),
        (["train", "--db", str(cloud), "-o", str(work / "args" / "m.pt"), "--threads",
          "5000"], (2,)),
        (["predict", "--model", str(cloud), "--recording", sess, "--capture", "-1"], (2,)),
        (["predict", "--model", str(cloud), "--cloud", str(cloud), "--yaw", "0", "--pitch",
          "2048", "--top-k", "0"], (2,)),
        (["eval", "--model", str(cloud), "--seed", "-5"], (2,)),
        (["eval", "--model", missing], (2,)),
        (["views", "show", "--store", str(empty)], (2,)),
        (["views", "build", "--recordings", str(empty)], (2,)),
        (["views", "build", "--recordings", missing], (2,)),
        (["views", "build", "--recordings", str(ref.session.parent.parent), "--voxel-m",
          "nan"], (2,)),
    ]
    cases = [(rec_main, "nbv-rec", a, c) for a, c in rec] + [
        (train_main, "nbv-train", a, c) for a, c in train]
    for main, prog, args, codes in cases[:n] if n < len(cases) else cases:
        def case(main: Any = main, args: list[str] = args, codes: tuple[int, ...] = codes) -> None:
            _cli(main, args, codes)
        _run_case(res, f"{prog} {' '.join(args)}", case)
    return res


# --------------------------------------------------------------------------- driver
def run_matrix(quick: bool = False, seed: int = 19, work: Path | None = None,
               cases: int | None = None, exhaustive: bool = False) -> list[ClassResult]:
    """Every fault class; ``quick``: a handful of cases per class; ``cases``: this many
    per class (truncations and flips)."""
    n = cases if cases is not None else (6 if quick else 60)
    rng = np.random.default_rng(seed)
    own = work is None
    root = Path(tempfile.mkdtemp(prefix="fault-matrix-")) if work is None else Path(work)
    try:
        ref = make_reference(root / "ref")
        out = [
            truncation(ref, root, n, rng),
            chunk_flips(ref, root, n, rng),
            metadata_flips(ref, root, n, rng),
            malformed_clouds(root, n, rng),
            bad_arguments(ref, root, 12 if quick else 10**6),
        ]
        if exhaustive:
            out += exhaustive_flips(ref, root / "exhaustive")
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)
    return out


def table(results: Sequence[ClassResult]) -> str:
    cols = (Outcome.CLEAN, Outcome.TRACEBACK, Outcome.HUNG, Outcome.WRONG)
    lines = ["| fault class | cases | " + " | ".join(cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for r in results:
        lines.append(f"| {r.name} | {r.cases} | "
                     + " | ".join(str(r.counts[c]) for c in cols) + " |")
    total = {c: sum(r.counts[c] for r in results) for c in cols}
    lines.append(f"| **all** | {sum(r.cases for r in results)} | "
                 + " | ".join(str(total[c]) for c in cols) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="A few cases per class.")
    ap.add_argument("--seed", type=int, default=19)
    ap.add_argument("--cases", type=int, default=None,
                    help="Truncations/flips/clouds per class [60; --quick: 6].")
    ap.add_argument("--json", action="store_true", help="Print the table as JSON.")
    ap.add_argument("--exhaustive", action="store_true",
                    help="Also flip every preamble byte and every chunk's framing bytes.")
    a = ap.parse_args(argv)
    import logging

    logging.disable(logging.WARNING)  # the damage is reported per case below
    t0 = time.perf_counter()
    results = run_matrix(quick=a.quick, seed=a.seed, cases=a.cases, exhaustive=a.exhaustive)
    dt = time.perf_counter() - t0
    if a.json:
        print(json.dumps({"seconds": dt, "classes": [
            {"name": r.name, "cases": r.cases, **r.counts, "failures": r.failures}
            for r in results]}, indent=1))
    else:
        print(table(results))
        print(f"\n{sum(r.cases for r in results)} cases in {dt:.0f} s (seed {a.seed})")
        for r in results:
            for f in r.failures[:10]:
                print(f"  {r.name}: {f}")
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())

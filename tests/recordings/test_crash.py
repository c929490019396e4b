"""Crashes and write errors: SIGKILL mid-capture, disk full, permission denied, resume.

The SIGKILL tests fork a child that writes a session through a file object which, after
a chosen number of bytes has reached the OS, writes part of the next buffer and then
sends itself SIGKILL: a torn write at that exact byte (Python's unflushed buffer is lost,
as in a real kill). The parent then reads what is on disk.
"""

from __future__ import annotations

import dataclasses
import errno
import io
import os
import resource
import signal
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np
import pytest
from mcap.reader import make_reader

from recordings import segment
from recordings.errors import FormatError, WriterError
from recordings.layout import list_segments
from recordings.reader import open_session, read_file
from recordings.synthetic import demo_meta
from recordings.types import Capture, SessionMeta
from recordings.writer import SessionWriter
from tests.recordings.conftest import assert_same_capture, demo_captures

N = 7
PER_SEGMENT = 3
STARTED_NS = 1_700_000_000_000_000_000


class _BudgetRaw(io.RawIOBase):
    """Raw file that lets ``budget[0]`` more bytes through, then calls ``on_exhausted``."""

    def __init__(self, fd: int, budget: list[int], on_exhausted: Callable[[], None]) -> None:
        self._fd = fd
        self._budget = budget
        self._on_exhausted = on_exhausted

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._fd

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return os.lseek(self._fd, offset, whence)

    def write(self, b: bytes | bytearray | memoryview) -> int:  # type: ignore[override]
        data = bytes(b)
        if len(data) > self._budget[0]:
            os.write(self._fd, data[: self._budget[0]])
            self._budget[0] = 0
            self._on_exhausted()
        os.write(self._fd, data)
        self._budget[0] -= len(data)
        return len(data)

    def close(self) -> None:
        if not self.closed:
            os.close(self._fd)
        super().close()


def _budget_opener(budget: list[int], on_exhausted: Callable[[], None]
                   ) -> Callable[[Path], BinaryIO]:
    def opener(path: Path) -> BinaryIO:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        return io.BufferedWriter(_BudgetRaw(fd, budget, on_exhausted))  # type: ignore[type-var]

    return opener


def _meta() -> SessionMeta:
    return dataclasses.replace(demo_meta(planned_poses=N, seed=1), started_ns=STARTED_NS)


def _write(session_dir: Path, caps: list[Capture], **kw: object) -> None:
    with SessionWriter(session_dir, _meta(), captures_per_segment=PER_SEGMENT,
                       **kw) as w:  # type: ignore[arg-type]
        for c in caps:
            w.write_capture(c)


def _chunk_ends(session_dir: Path) -> list[int]:
    """End of each capture's chunk, counted in bytes written over the whole session."""
    ends: list[int] = []
    base = 0
    for seg in list_segments(session_dir):
        with seg.open("rb") as f:
            summary = make_reader(f).get_summary()
            assert summary is not None
            ends += sorted(base + c.chunk_start_offset + c.chunk_length
                           for c in summary.chunk_indexes)
        base += seg.stat().st_size
    return ends


def _fork(child: Callable[[], None]) -> int:
    """Run ``child`` in a forked process; return its wait status."""
    pid = os.fork()
    if pid == 0:  # child: never return into pytest
        code = 0
        try:
            child()
        except BaseException:
            traceback.print_exc()
            code = 3
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    return status


def _read_all(session_dir: Path) -> list[Capture]:
    try:
        return list(open_session(session_dir).captures(load_depth=True))
    except FormatError:  # killed before the first segment's metadata was on disk
        return [c for seg in list_segments(session_dir) for c in read_file(seg)]


def test_sigkill_mid_capture_at_many_points(tmp_path: Path) -> None:
    caps = demo_captures(N)
    ref = tmp_path / "ref" / "demo" / "s"
    _write(ref, caps, fsync=False)
    ends = _chunk_ends(ref)
    total = sum(p.stat().st_size for p in list_segments(ref))
    assert len(ends) == N
    rng = np.random.default_rng(7)
    points = sorted({3, 8, 30, 200, *rng.integers(0, total, 24).tolist(),
                     *(e + d for e in ends[:4] for d in (-1, 0))})
    for k, kill_at in enumerate(points):
        d = tmp_path / f"k{k}" / "demo" / "s"

        def child(d: Path = d, kill_at: int = kill_at) -> None:
            segment.open_exclusive = _budget_opener(  # type: ignore[assignment]
                [kill_at], lambda: os.kill(os.getpid(), signal.SIGKILL))
            _write(d, caps, fsync=True)

        status = _fork(child)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, kill_at
        expected = sum(1 for e in ends if e <= kill_at)
        got = _read_all(d)
        assert [c.index for c in got] == list(range(expected)), kill_at
        for a, b in zip(caps, got, strict=False):
            assert_same_capture(a, b)

        # the daemon resumes: skip what is complete, a new writer continues in a new segment
        done = {c.index for c in got}
        before = list_segments(d)
        _write(d, [c for c in caps if c.index not in done], fsync=False)
        assert list_segments(d)[: len(before)] == before
        r = open_session(d)
        assert [c.index for c in r.captures()] == list(range(N)), kill_at
        assert r.report.duplicates == []


def test_external_sigkill_while_writing(tmp_path: Path) -> None:
    """A child writing as fast as it can is killed from outside after >= 5 captures."""
    d = tmp_path / "demo" / "s"
    base = demo_captures(10)
    n_max = 5000  # far more than get written before the kill arrives

    def cap(i: int) -> Capture:
        return dataclasses.replace(base[i % len(base)], index=i)

    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(rfd)
            with SessionWriter(d, _meta(), captures_per_segment=PER_SEGMENT, fsync=False) as w:
                for i in range(n_max):
                    w.write_capture(cap(i))
                    os.write(wfd, b".")
        finally:
            os._exit(0)
    os.close(wfd)
    reported = b""
    while len(reported) < 5:
        chunk = os.read(rfd, 64)
        assert chunk, "child ended before writing 5 captures"
        reported += chunk
    os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status), "the child finished before it was killed"
    reported += os.read(rfd, 1 << 16)
    os.close(rfd)
    r = open_session(d)
    got = list(r.captures(load_depth=True))
    assert len(got) >= len(reported) >= 5
    assert [c.index for c in got] == list(range(len(got)))
    for c in got:
        assert_same_capture(cap(c.index), c)
    assert len(r.report.incomplete_captures) <= 1


def test_disk_full_in_child_keeps_earlier_captures(tmp_path: Path) -> None:
    """RLIMIT_FSIZE makes writes fail with EFBIG, as a full disk would (ENOSPC)."""
    d = tmp_path / "demo" / "s"
    caps = demo_captures(N)
    ref = tmp_path / "ref" / "demo" / "s"
    _write(ref, caps, fsync=False)
    ends = _chunk_ends(ref)
    limit = (ends[1] + ends[2]) // 2  # room for two captures of the first segment
    result = tmp_path / "result.txt"

    def child() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        written = 0
        try:
            with SessionWriter(d, _meta(), captures_per_segment=100, fsync=True) as w:
                for c in caps:
                    w.write_capture(c)
                    written += 1
        except WriterError as exc:
            resource.setrlimit(resource.RLIMIT_FSIZE,
                               (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
            result.write_text(f"{written}\n{exc}")

    status = _fork(child)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
    written_s, message = result.read_text().split("\n", 1)
    assert int(written_s) == 2
    assert "file too large" in message and "segment-00000.mcap" in message
    got = list(open_session(d).captures())
    assert [c.index for c in got] == [0, 1]


def test_enospc_stops_cleanly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "demo" / "s"
    caps = demo_captures(4)
    ref = tmp_path / "ref" / "demo" / "s"
    _write(ref, caps, fsync=False)
    ends = _chunk_ends(ref)
    budget = [(ends[1] + ends[2]) // 2]  # inside capture 2's chunk

    def full() -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(segment, "open_exclusive", _budget_opener(budget, full))
    w = SessionWriter(d, _meta(), captures_per_segment=100, fsync=False)
    w.write_capture(caps[0])
    w.write_capture(caps[1])
    with pytest.raises(WriterError, match="no space left on device"):
        w.write_capture(caps[2])
    with pytest.raises(WriterError, match="earlier error"):
        w.write_capture(caps[3])
    w.close()  # does not raise after the error
    assert [c.index for c in open_session(d).captures()] == [0, 1]


def test_permission_denied_and_bad_directory(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(WriterError, match="cannot create session directory"):
        SessionWriter(blocker / "demo" / "s", _meta())

    def denied(path: Path) -> BinaryIO:
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))

    monkeypatch.setattr(segment, "open_exclusive", denied)
    with pytest.raises(WriterError, match=r"cannot create .*segment-00000\.mcap: permission"):
        SessionWriter(tmp_path / "demo" / "s", _meta())


def test_never_overwrites_an_existing_segment(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "demo" / "s"
    _write(d, demo_captures(1), fsync=False)
    original = (d / "segment-00000.mcap").read_bytes()
    # even if the numbering were wrong, the exclusive open refuses to overwrite
    monkeypatch.setattr("recordings.writer.list_segments", lambda _p: [])
    with pytest.raises(WriterError, match="already exists; refusing to overwrite"):
        SessionWriter(d, _meta())
    assert (d / "segment-00000.mcap").read_bytes() == original

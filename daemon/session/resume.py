"""What a session already holds on disk, and whether it may be resumed.

Resume
    The session on disk is read with the tolerant reader (a segment whose writer died is
    read up to its last complete capture) and every such unfinished segment is rebuilt
    in place from its complete captures (:func:`repair_segments`, over
    :func:`recordings.recover.repair_in_place`; the original is kept as
    ``segment-NNNNN.mcap.torn``), so that the finished session passes ``nbv-rec verify``.
    A segment with other damage (a chunk that fails its CRC in a segment that was closed
    normally: the bytes changed after they were written) is left as it is, as
    recordings/FORMAT.md says: only a crash's torn end is repaired in place. Its damaged
    captures are not complete, so they are captured again, in a new segment; ``nbv-rec
    verify`` keeps reporting the damaged file, which only a person should replace.
    An index is *complete* once it is recorded, whether OK or FAILED. The loop
    (:mod:`daemon.session.loop`) visits, in increasing order, every index of
    ``0..planned-1`` that is not complete, at the pose ``schedule.pose(index)``. Because
    the schedule is a pure function of (seed, index), the result is the set of poses an
    uninterrupted run produces; nothing is lost (a capture torn by a crash is not complete
    and is captured again) and nothing is duplicated (a complete index is never visited
    again). Resuming with other settings (seed, schedule, planned count, rig limits; on
    the simulated rig the object's source, mounting or mesh) is refused
    (:class:`SessionMismatchError`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daemon.errors import DaemonError
from daemon.schedule import GENERATOR_NAME, PoseSpace
from recordings import recover
from recordings.reader import SegmentReport
from recordings.recover import other_damage, torn_end
from recordings.types import CaptureStatus, SessionMeta

log = logging.getLogger("daemon.session")  # one logger for the session modules



class SessionMismatchError(DaemonError):
    """The session on disk was made with other settings than the ones given now."""



@dataclass(frozen=True)
class ExistingSession:
    """What is already on disk for a session."""

    meta: SessionMeta | None
    done: frozenset[int]
    ok: int
    failed: int
    bucket_counts: tuple[int, ...]
    report: str = ""  # damage the reader found, for the log
    unfinished: tuple[Path, ...] = ()  # segments whose writer died (repaired on resume)

    @property
    def completed(self) -> int:
        return len(self.done)


def has_segments(session_dir: Path) -> bool:
    return any(Path(session_dir).glob("segment-*.mcap"))


def scan_session(session_dir: Path, space: PoseSpace) -> ExistingSession:
    """Read the session with the tolerant reader: indices complete, counts, coverage."""
    empty = tuple([0] * space.n_buckets)
    if not has_segments(session_dir):
        return ExistingSession(None, frozenset(), 0, 0, empty)
    from recordings.reader import open_session

    counts = [0] * space.n_buckets
    done: set[int] = set()
    ok = failed = 0
    session = open_session(session_dir)
    for cap in session.captures(load_depth=False):
        if cap.index in done:  # a duplicate (should not happen): the first copy counts
            continue
        done.add(cap.index)
        if cap.status is CaptureStatus.OK:
            ok += 1
            b = space.bucket_of(cap.yaw_ticks, cap.pitch_ticks)
            if b is not None:
                counts[b] += 1
        else:
            failed += 1
    report = session.report
    unfinished = tuple(seg.path for seg in report.segments if needs_repair(seg))
    notes = [f"{seg.path.name}: {d.kind.value}" for seg in report.segments for d in seg.damage]
    return ExistingSession(session.meta, frozenset(done), ok, failed, tuple(counts),
                           "; ".join(notes), unfinished)


def needs_repair(seg: SegmentReport) -> bool:
    """A segment whose writer died: no footer or torn at the end, nothing else wrong."""
    if other_damage(seg):
        lost = ",".join(i.label() for i in seg.incomplete)
        log.warning("event=damaged_segment path=%s damage=%r lost_indices=%s (not a crash's "
                    "torn end: the file is left as it is and `nbv-rec verify` keeps reporting "
                    "it; its damaged captures are captured again in a new segment; "
                    "`nbv-rec recover` writes a copy without them)", seg.path,
                    "; ".join(d.describe() for d in seg.damage), lost or "-")
        return False
    return torn_end(seg)


def repair_segments(paths: tuple[Path, ...], *, compression: str = "zstd") -> int:
    """Rebuild each unfinished segment in place from its complete captures
    (:func:`recordings.recover.repair_in_place`: the original is kept as
    ``segment-NNNNN.mcap.torn``) and log what was saved and lost. Returns the number of
    captures saved."""
    saved = 0
    for path, rep in zip(paths, recover.repair_segments(paths, compression=compression),
                         strict=True):
        res = rep.recovered
        saved += res.saved
        lost = ",".join("?" if i.index is None else str(i.index) for i in res.lost)
        log.warning("event=segment_repaired path=%s saved=%d lost=%d lost_indices=%s "
                    "original=%s", path, res.saved, res.lost_count, lost or "-",
                    rep.original.name)
    return saved


# ``extra`` keys of the object on the simulated rig that a resumed run must keep
_OBJECT_KEYS = (("object_source", "object source (catalogue or --mesh)"),
                ("object_mounting", "object mounting (--mounting)"),
                ("object_mesh_sha256", "object mesh (catalogue version or --mesh file)"))


def check_compatible(existing: SessionMeta, wanted: SessionMeta, session_dir: Path) -> None:
    """Refuse to resume a session recorded with other settings (names the difference):
    seed, schedule, planned count, rig geometry, and on the simulated rig the object's
    source, mounting and mesh."""
    pairs: list[tuple[str, Any, Any]] = [
        ("object", existing.object_name, wanted.object_name),
        ("seed", existing.seed, wanted.seed),
        ("schedule", existing.schedule, wanted.schedule),
        ("planned poses (--poses)", existing.planned_poses, wanted.planned_poses),
        ("schedule generator", existing.extra.get("schedule_generator", GENERATOR_NAME),
         wanted.extra.get("schedule_generator", GENERATOR_NAME)),
    ]
    for what, have, want in pairs:
        if have != want:
            raise SessionMismatchError(
                f"session {session_dir} was recorded with {what} = {have!r}, not {want!r}; "
                f"re-run with the original settings to resume it, or choose another "
                f"--out/--seed for a new session"
            )
    for key, what in _OBJECT_KEYS:
        have, want = existing.extra.get(key), wanted.extra.get(key)
        if have != want:
            raise SessionMismatchError(
                f"session {session_dir} was recorded with another {what}: "
                f"{have if have is not None else 'none recorded'!s} there, "
                f"{want if want is not None else 'none'!s} now; the object would not sit (or "
                f"not be) the same on the rig: re-run with the original --mounting/--mesh "
                f"settings to resume it, or choose another --out/--seed for a new session"
            )
    if existing.rig != wanted.rig:
        raise SessionMismatchError(
            f"session {session_dir} was recorded with another rig geometry (limits or axis "
            f"conventions differ from the current configuration): its poses would not be "
            f"comparable; use another --out/--seed for a new session"
        )

"""Files in a session directory that are not segments: what they are, and ``clean``.

The daemon's resume repair keeps the original of every segment it rebuilt as
``segment-NNNNN.mcap.torn`` (``.torn1``, ... when repaired again) and writes the copy as
``segment-NNNNN.mcap.recovering`` before renaming it over the segment. No reader looks
at these; they only take space (+77 % on one session). :func:`find_leftovers` lists
them (and any other file that is not a segment) with their sizes; :func:`clean_session`
removes a ``.torn`` original only after checking, capture by capture and byte for byte,
that the recovered segment holds every complete capture of it, and an interrupted
``.recovering`` copy only when no repair can still be writing it. Lock files and other
files are reported, never removed.
"""

from __future__ import annotations

import enum
import hashlib
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from recordings.errors import RecordingError
from recordings.layout import find_session_dirs, segment_number
from recordings.mcapio import SegmentScan

_TORN_RE = re.compile(r"^(segment-\d{5,}\.mcap)\.torn(\d*)$")
_RECOVERING_RE = re.compile(r"^(segment-\d{5,}\.mcap)\.recovering$")
RECOVERING_MIN_AGE_S = 600.0  # a younger .recovering file may be a repair in progress


class LeftoverKind(enum.Enum):
    TORN = "torn"  # the original of a segment the resume repair rebuilt
    RECOVERING = "recovering"  # the copy of an interrupted repair
    OTHER = "other"  # anything else that is not a segment (never removed)


_KIND_TEXT = {
    LeftoverKind.TORN: "original of a repaired segment",
    LeftoverKind.RECOVERING: "copy left by an interrupted repair",
    LeftoverKind.OTHER: "not a segment file",
}


@dataclass(frozen=True)
class Leftover:
    path: Path
    kind: LeftoverKind
    size_bytes: int
    segment: Path | None  # the segment it belongs to (torn/recovering)

    def describe(self) -> str:
        return f"{self.path.name} ({self.size_bytes} B): {_KIND_TEXT[self.kind]}"


def find_leftovers(session_dir: Path) -> list[Leftover]:
    """Every file of ``session_dir`` that is not a segment (lock files excepted)."""
    out: list[Leftover] = []
    d = Path(session_dir)
    if not d.is_dir():
        return out
    for p in sorted(d.iterdir()):
        if not p.is_file() or segment_number(p) is not None or p.name.endswith(".lock"):
            continue
        try:
            size = p.stat().st_size
        except OSError:
            continue
        if m := _TORN_RE.match(p.name):
            out.append(Leftover(p, LeftoverKind.TORN, size, d / m.group(1)))
        elif m := _RECOVERING_RE.match(p.name):
            out.append(Leftover(p, LeftoverKind.RECOVERING, size, d / m.group(1)))
        else:
            out.append(Leftover(p, LeftoverKind.OTHER, size, None))
    return out


def capture_digests(path: Path) -> dict[int, str]:
    """Index -> SHA-256 of (topic, log time, bytes) of every message of each complete,
    CRC-checked capture of one segment."""
    out: dict[int, str] = {}
    with SegmentScan(path, validate_crcs=True) as scan:
        for g in scan.groups():
            h = hashlib.sha256()
            for m in g.messages:
                h.update(f"{m.topic}|{m.message.log_time}|{len(m.message.data)}|".encode())
                h.update(bytes(m.message.data))
            out.setdefault(g.index, h.hexdigest())
    return out


def torn_is_covered(leftover: Leftover) -> str | None:
    """None if the recovered segment holds every complete capture of the ``.torn``
    original byte for byte; else why not."""
    seg = leftover.segment
    if seg is None or not seg.is_file():
        return f"its segment {seg.name if seg else '?'} is missing"
    try:
        torn = capture_digests(leftover.path)
        have = capture_digests(seg)
    except RecordingError as exc:
        return f"cannot be compared with {seg.name}: {exc}"
    missing = sorted(i for i in torn if i not in have)
    differ = sorted(i for i in torn if i in have and have[i] != torn[i])
    if missing or differ:
        parts = []
        if missing:
            parts.append(f"capture(s) {', '.join(map(str, missing[:10]))} not in {seg.name}")
        if differ:
            parts.append(f"capture(s) {', '.join(map(str, differ[:10]))} differ in {seg.name}")
        return "; ".join(parts)
    return None


@dataclass
class CleanResult:
    session_dir: Path
    removed: list[Leftover] = field(default_factory=list)
    kept: list[tuple[Leftover, str]] = field(default_factory=list)  # and why

    @property
    def freed_bytes(self) -> int:
        return sum(x.size_bytes for x in self.removed)

    @property
    def refused(self) -> list[tuple[Leftover, str]]:
        """Kept because a check failed (not merely because they are not ours)."""
        return [(x, why) for x, why in self.kept if x.kind is not LeftoverKind.OTHER]


def clean_session(session_dir: Path, *, dry_run: bool = False,
                  recovering_min_age_s: float = RECOVERING_MIN_AGE_S) -> CleanResult:
    """Remove the ``.torn`` and ``.recovering`` leftovers of one session that are safe
    to remove (see the module docstring); ``dry_run`` only says what would go."""
    res = CleanResult(Path(session_dir))
    now = time.time()
    for x in find_leftovers(session_dir):
        why: str | None
        if x.kind is LeftoverKind.TORN:
            why = torn_is_covered(x)
        elif x.kind is LeftoverKind.RECOVERING:
            age = now - x.path.stat().st_mtime
            why = (f"modified {age:.0f} s ago: a repair may still be writing it"
                   if age < recovering_min_age_s else None)
        else:
            why = "not a file this package writes"
        if why is not None:
            res.kept.append((x, why))
            continue
        if not dry_run:
            x.path.unlink()
        res.removed.append(x)
    return res


def clean(root: Path, *, dry_run: bool = False,
          recovering_min_age_s: float = RECOVERING_MIN_AGE_S) -> list[CleanResult]:
    """:func:`clean_session` for every session under ``root``."""
    return [clean_session(d, dry_run=dry_run, recovering_min_age_s=recovering_min_age_s)
            for d in find_session_dirs(Path(root))]

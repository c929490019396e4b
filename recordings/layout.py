"""Directory layout of recordings: ``<root>/<object_name>/<session_id>/segment-NNNNN.mcap``."""

from __future__ import annotations

import datetime as _dt
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from recordings.errors import InvalidNameError

SEGMENT_PREFIX = "segment-"
SEGMENT_SUFFIX = ".mcap"
SEGMENT_DIGITS = 5
_SEGMENT_RE = re.compile(r"^segment-(\d{5,})\.mcap$")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def segment_name(number: int) -> str:
    """File name of segment ``number`` (``segment-00000.mcap``)."""
    return f"{SEGMENT_PREFIX}{number:0{SEGMENT_DIGITS}d}{SEGMENT_SUFFIX}"


def segment_number(path: Path) -> int | None:
    """The number of a segment file name, or None if ``path`` is not named like one."""
    m = _SEGMENT_RE.match(path.name)
    return int(m.group(1)) if m else None


def list_segments(session_dir: Path) -> list[Path]:
    """Segment files of a session directory, in segment-number order."""
    if not session_dir.is_dir():
        return []
    found = [(n, p) for p in session_dir.iterdir() if (n := segment_number(p)) is not None]
    return [p for _, p in sorted(found)]


def is_valid_name(name: str) -> bool:
    """Object names and session ids are used as directory names: [A-Za-z0-9._-], no '/'."""
    return bool(_NAME_RE.match(name)) and name not in (".", "..")


def new_session_id(now: _dt.datetime | None = None, suffix: str | None = None) -> str:
    """A sortable, unique session id such as ``20260114T101500Z-3f9a``."""
    t = now or _dt.datetime.now(_dt.UTC)
    tail = suffix if suffix is not None else secrets.token_hex(2)
    return t.astimezone(_dt.UTC).strftime("%Y%m%dT%H%M%SZ") + f"-{tail}"


def session_dir(root: Path, object_name: str, session_id: str) -> Path:
    """Where a session lives: ``root/object_name/session_id``."""
    for label, value in (("object name", object_name), ("session id", session_id)):
        if not is_valid_name(value):
            raise InvalidNameError(
                f"{label} {value!r} is not usable as a directory name (use [A-Za-z0-9._-])"
            )
    return root / object_name / session_id


@dataclass(frozen=True)
class SessionRef:
    """A session found on disk (see :func:`recordings.reader.find_sessions`)."""

    object_name: str
    session_id: str
    session_dir: Path
    segments: tuple[Path, ...]


def find_session_dirs(root: Path) -> list[Path]:
    """Every directory under ``root`` (``root`` itself included) holding segment files."""
    root = Path(root)
    if not root.is_dir():
        return []
    dirs = {
        p.parent
        for p in root.rglob(f"{SEGMENT_PREFIX}*{SEGMENT_SUFFIX}")
        if segment_number(p) is not None and p.is_file()
    }
    return sorted(dirs)


def session_lock_path(session_dir: Path) -> Path:
    """``.../OBJECT/.SESSION.lock``: the lock of a session directory, next to it.

    Every writer of a session (the capture daemon, ``nbv-rec import``) takes an exclusive
    ``flock`` on this file first, so that two never write one session. It is derived from
    the resolved path, so two writers given other spellings of the same directory still
    meet on the same lock (FORMAT.md, "Durability, crashes and resume")."""
    resolved = Path(session_dir).resolve()
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", resolved.name)
    return resolved.parent / f".{name}.lock"


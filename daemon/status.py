"""The daemon's status file: progress, rate, ETA, last error and bucket coverage.

One JSON file per capture session in the runtime directory (``$RUNTIME_DIRECTORY``
under systemd, else ``$XDG_RUNTIME_DIR/nbv-capture``, else ``/tmp/nbv-capture-<uid>``),
replaced atomically (write a temporary file in the same directory, then ``rename``),
so a reader never sees a half-written file. ``nbv-capture status`` reads it.

File names: ``<object>@<key>.status.json`` per session, ``key`` a hash of the session
directory, so two sessions of one object (another schedule, seed or output root) never
write the same file. ``<object>.status.json`` (:func:`status_path`) is a symlink to the
session file of the object's current session: it is taken by a session that writes while
the link is missing, stale (its process is gone), finished, or already its own, so a
second live session of the object does not steal it from the first.
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from daemon.errors import DaemonError
from daemon.schedule import MAX_POSES, check_pose_count

STATUS_VERSION = 1


class DaemonState(enum.Enum):
    STARTING = "starting"
    CONNECTING = "connecting"
    RUNNING = "running"
    STOPPING = "stopping"
    DONE = "done"  # planned count reached, rig parked
    STOPPED = "stopped"  # stopped by a signal before the end (resumable)
    FAILED = "failed"  # gave up (too many consecutive failures, device error)


@dataclass(frozen=True)
class StatusSnapshot:
    """What the daemon reports about one capture session."""

    object_name: str
    session_dir: str
    pid: int
    state: DaemonState
    planned: int
    completed: int = 0  # indices recorded (OK or FAILED)
    ok: int = 0
    failed: int = 0
    consecutive_failures: int = 0
    next_index: int = 0
    seconds_per_pose: float = 0.0  # this run's mean wall time per pose
    eta_s: float | None = None
    last_error: str = ""
    last_error_ns: int = 0
    n_yaw: int = 20
    n_pitch: int = 10
    bucket_counts: tuple[int, ...] = field(default_factory=tuple)  # OK captures per bucket
    schedule: str = "uniform"
    seed: int = 0
    sim: bool = False
    started_ns: int = 0
    updated_ns: int = 0
    message: str = ""
    version: int = STATUS_VERSION

    def __post_init__(self) -> None:
        if self.planned > MAX_POSES:  # a session of this size is refused (issue 19.6)
            check_pose_count(self.planned)

    # --------------------------------------------------------------- JSON
    def to_json(self) -> str:
        data = asdict(self)
        data["state"] = self.state.value
        data["bucket_counts"] = list(self.bucket_counts)
        data["alive"] = pid_alive(self.pid)
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StatusSnapshot:
        known = set(cls.__dataclass_fields__)
        kwargs = {k: v for k, v in data.items() if k in known}
        kwargs["state"] = DaemonState(kwargs["state"])
        kwargs["bucket_counts"] = tuple(int(v) for v in kwargs.get("bucket_counts", ()))
        return cls(**kwargs)

    def with_(self, **changes: Any) -> StatusSnapshot:
        return replace(self, **changes)

    # --------------------------------------------------------------- figures
    @property
    def fraction(self) -> float:
        return self.completed / self.planned if self.planned > 0 else 1.0

    @property
    def buckets_covered(self) -> int:
        return sum(1 for c in self.bucket_counts if c > 0)

    def progress_line(self) -> str:
        """One line for ``STATUS=``: ``1234/5000 poses, 2.1 s/pose, ETA 2h10m``."""
        parts = [f"{self.completed}/{self.planned} poses"]
        if self.failed:
            parts.append(f"{self.failed} failed")
        if self.seconds_per_pose > 0:
            parts.append(f"{self.seconds_per_pose:.2f} s/pose")
        if self.eta_s is not None:
            parts.append(f"ETA {format_duration(self.eta_s)}")
        if self.state not in (DaemonState.RUNNING,):
            parts.append(self.state.value)
        return ", ".join(parts)


def format_duration(seconds: float) -> str:
    """``2h10m``, ``3m05s``, ``42s``."""
    s = max(0, round(seconds))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    if h:
        return f"{h}h{m:02d}m"
    if m:
        return f"{m}m{sec:02d}s"
    return f"{sec}s"


def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def runtime_dir(environ: dict[str, str] | None = None) -> Path:
    """Where status files live (see the module docstring)."""
    env = dict(os.environ) if environ is None else environ
    if env.get("NBV_CAPTURE_RUNTIME_DIR"):
        return Path(env["NBV_CAPTURE_RUNTIME_DIR"])
    if env.get("RUNTIME_DIRECTORY"):
        return Path(env["RUNTIME_DIRECTORY"].split(":")[0])
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "nbv-capture"
    return Path(tempfile.gettempdir()) / f"nbv-capture-{os.getuid()}"


SYSTEM_RUNTIME_DIR = Path("/run/nbv-capture")  # RuntimeDirectory= of the systemd unit


def status_dirs(environ: dict[str, str] | None = None) -> list[Path]:
    """Where ``nbv-capture status`` looks: this user's runtime directory, then the system
    service's (``/run/nbv-capture``)."""
    dirs = [runtime_dir(environ)]
    if SYSTEM_RUNTIME_DIR not in dirs:
        dirs.append(SYSTEM_RUNTIME_DIR)
    return dirs


STATUS_SUFFIX = ".status.json"
_TERMINAL = frozenset({"done", "stopped", "failed"})


def status_path(run_dir: Path, object_name: str) -> Path:
    """The object's status path: a symlink to its current session's file (module doc)."""
    return Path(run_dir) / f"{object_name}{STATUS_SUFFIX}"


def session_key(session_dir: str | Path) -> str:
    """12 hex digits identifying a session directory (its absolute, normalised path)."""
    norm = str(Path(session_dir).absolute())
    return hashlib.blake2b(norm.encode("utf-8", "surrogateescape"), digest_size=6).hexdigest()


def session_status_path(run_dir: Path, object_name: str, session_dir: str | Path) -> Path:
    """The status file of one session of ``object_name``."""
    return Path(run_dir) / f"{object_name}@{session_key(session_dir)}{STATUS_SUFFIX}"


def write_status(path: Path, snapshot: StatusSnapshot) -> Path:
    """Store the snapshot in its session's own file next to ``path`` and point ``path``
    (the object's :func:`status_path`) at it when the object has no other live session.

    ``path`` may also be a session file itself (:func:`session_status_path`), which is then
    written directly. Returns the file written.
    """
    path = Path(path)
    own = session_status_path(path.parent, snapshot.object_name, snapshot.session_dir)
    if path.name == f"{snapshot.object_name}{STATUS_SUFFIX}":
        _replace_file(own, snapshot)
        _claim_link(path, own, snapshot)
        return own
    _replace_file(path, snapshot)
    return path


def _claim_link(link: Path, own: Path, snapshot: StatusSnapshot) -> None:
    """Point the object's link at ``own`` unless another live, unfinished session has it."""
    if link.is_symlink():
        target = link.parent / link.readlink()
        if target.name == own.name:
            return
        holder: StatusSnapshot | None = None
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError, DaemonError):
            holder = read_status(target)
        if (holder is not None and holder.session_dir != snapshot.session_dir
                and pid_alive(holder.pid) and holder.state.value not in _TERMINAL):
            return  # a second live session of the object keeps to its own file
    elif link.exists():
        # A plain file (an older version's layout): keep its content as its session's file.
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError, DaemonError):
            old = read_status(link)
            keep = session_status_path(link.parent, old.object_name, old.session_dir)
            if keep != own and not keep.exists():
                link.replace(keep)
    tmp = link.with_name(f".{link.name}.{os.getpid()}.link")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    tmp.symlink_to(own.name)
    tmp.replace(link)


def _replace_file(path: Path, snapshot: StatusSnapshot) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(snapshot.to_json())
            fh.write("\n")
            os.fchmod(fh.fileno(), 0o644)  # readable by `nbv-capture status` of any user
        Path(tmp).replace(path)
    except BaseException:
        with contextlib.suppress(OSError):
            Path(tmp).unlink()
        raise


def read_status(path: Path) -> StatusSnapshot:
    """The snapshot in ``path``; OSError when unreadable, ValueError (naming the file) when
    it is not a valid status (malformed JSON, unknown state, an impossible plan)."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    try:
        return StatusSnapshot.from_dict(data)
    except DaemonError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def list_status(run_dir: Path, object_name: str | None = None) -> list[StatusSnapshot]:
    """Every session's status in ``run_dir`` (each once: the object links are skipped),
    optionally only those of ``object_name``; unreadable files are skipped."""
    out = []
    for p in sorted(Path(run_dir).glob(f"*{STATUS_SUFFIX}")):
        if p.is_symlink():
            continue
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError, DaemonError):
            snap = read_status(p)
            if object_name is None or snap.object_name == object_name:
                out.append(snap)
    return out


_SHADES = " .:-=+*#%@"


def coverage_grid(snapshot: StatusSnapshot) -> list[str]:
    """Rows (pitch bucket, top = max pitch) of characters per yaw bucket, darker = more."""
    counts = list(snapshot.bucket_counts)
    if len(counts) != snapshot.n_yaw * snapshot.n_pitch:
        return []
    peak = max(counts) if counts else 0
    rows = []
    for pj in reversed(range(snapshot.n_pitch)):
        row = []
        for yi in range(snapshot.n_yaw):
            c = counts[snapshot.n_pitch * yi + pj]
            if c == 0 or peak == 0:
                row.append(" " if c == 0 else _SHADES[1])
            else:
                row.append(_SHADES[max(1, min(len(_SHADES) - 1,
                                              round(c / peak * (len(_SHADES) - 1))))])
        rows.append(f"  pitch {pj:2d} |{''.join(row)}|")
    return rows


def format_status(snapshot: StatusSnapshot, now_ns: int | None = None) -> str:
    """Human-readable report for ``nbv-capture status``."""
    now_ns = time.time_ns() if now_ns is None else now_ns
    alive = pid_alive(snapshot.pid)
    state = snapshot.state.value
    if snapshot.state in (DaemonState.STARTING, DaemonState.CONNECTING, DaemonState.RUNNING,
                          DaemonState.STOPPING) and not alive:
        state += f" (process {snapshot.pid} is gone: killed or crashed; re-run to resume)"
    elif alive:
        state += f" (pid {snapshot.pid})"
    age_s = (now_ns - snapshot.updated_ns) / 1e9 if snapshot.updated_ns else None
    lines = [
        f"object:    {snapshot.object_name}   session: {snapshot.session_dir}",
        f"state:     {state}" + (f", updated {format_duration(age_s)} ago" if age_s is not None
                                 else ""),
        f"progress:  {snapshot.completed}/{snapshot.planned} poses ({100 * snapshot.fraction:.1f}%)"
        f", {snapshot.ok} ok, {snapshot.failed} failed, next index {snapshot.next_index}",
        f"rate:      {snapshot.seconds_per_pose:.2f} s/pose" if snapshot.seconds_per_pose > 0
        else "rate:      -",
        f"ETA:       {format_duration(snapshot.eta_s)}" if snapshot.eta_s is not None
        else "ETA:       -",
        f"schedule:  {snapshot.schedule}, seed {snapshot.seed}" + (", simulated rig"
                                                                  if snapshot.sim else ""),
        f"last error: {snapshot.last_error}" if snapshot.last_error else "last error: none",
    ]
    if snapshot.message:
        lines.append(f"message:   {snapshot.message}")
    n = snapshot.n_yaw * snapshot.n_pitch
    if snapshot.bucket_counts:
        counts = snapshot.bucket_counts
        lines.append(f"coverage:  {snapshot.buckets_covered}/{n} buckets "
                     f"({snapshot.n_yaw} yaw x {snapshot.n_pitch} pitch), "
                     f"min {min(counts)} max {max(counts)} captures per bucket")
        lines.extend(coverage_grid(snapshot))
        lines.append(f"            yaw 0 .. {snapshot.n_yaw - 1} ->")
    return "\n".join(lines)

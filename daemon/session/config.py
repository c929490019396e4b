"""The options of one capture session (``nbv-capture run``) and where it lives.

Session directory
    ``<out>/<object>/<schedule>-seed<seed>`` (e.g. ``captures/bunny/uniform-seed1774468189``,
    the seed resolved from the object name unless given): a pure function of the command
    line, so re-running the same command (or a restart by systemd) finds the session
    again.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from daemon.errors import ConfigError
from daemon.schedule import MAX_SEED, ScheduleKind, check_pose_count


class SessionConfigError(ConfigError, ValueError):
    """An option of the session is out of range (the message names the option and the
    value; the CLI exits 2). Also a ValueError, as these checks raised before."""



@dataclass(frozen=True)
class SessionConfig:
    """One capture session (the options of ``nbv-capture run``)."""

    object_name: str
    out_dir: Path
    poses: int = 5000
    seed: int = 0
    schedule: ScheduleKind = ScheduleKind.UNIFORM
    captures_per_segment: int = 500
    max_consecutive_failures: int = 10
    pipeline_writes: bool = True  # write capture k while the rig moves to k + 1
    trim_every: int = 100  # return freed heap memory to the OS every N captures (0: never)
    fsync: bool = True
    compression: str = "zstd"
    status_interval_s: float = 1.0
    progress: bool = False
    sim: bool = False
    attachments: Mapping[str, bytes] = field(default_factory=dict)
    extra: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.object_name or "/" in self.object_name or self.object_name.startswith("."):
            raise SessionConfigError(
                f"object name {self.object_name!r} is not a valid directory name")
        try:
            check_pose_count(self.poses, "--poses")
        except ConfigError as exc:
            raise SessionConfigError(str(exc)) from None
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) \
                or not 0 <= self.seed <= MAX_SEED:
            raise SessionConfigError(f"--seed must be within 0..2**64-1 (the schedule's "
                                     f"range), got {self.seed!r}")
        if self.captures_per_segment < 1:
            raise SessionConfigError(
                f"--captures-per-segment must be >= 1, got {self.captures_per_segment}"
            )
        if self.max_consecutive_failures < 1:
            raise SessionConfigError(
                f"max_consecutive_failures must be >= 1, got {self.max_consecutive_failures}"
            )

    @property
    def session_id(self) -> str:
        return session_id_for(self.seed, self.schedule)

    @property
    def session_dir(self) -> Path:
        return session_dir_for(self.out_dir, self.object_name, self.seed, self.schedule)


def session_id_for(seed: int, schedule: ScheduleKind) -> str:
    return f"{schedule.value}-seed{seed}"


def session_dir_for(out_dir: Path, object_name: str, seed: int, schedule: ScheduleKind) -> Path:
    """``<out>/<object>/<schedule>-seed<seed>``: deterministic from the command line."""
    return Path(out_dir) / object_name / session_id_for(seed, schedule)

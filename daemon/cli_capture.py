"""``nbv-capture`` subcommands: capture (``run``, ``status``).

A thin click layer over :func:`daemon.running.running_capture` (the locks, signals,
devices, ``--sim`` and the session loop of :mod:`daemon.session.loop`, built once for
every user) and :mod:`daemon.status`.

Exit codes of ``run``: 0 the planned count is reached, or stopped by SIGTERM/SIGINT
(resumable); 1 a run-time failure (too many consecutive failed poses, a device that
cannot be connected, a disk error), which a supervisor may retry; 2 a usage or
configuration error, or a device that is not there at all (the serial port does not
exist, no camera is found: restarting will not help); 75 another process holds the
session or the rig; 130 aborted by a repeated signal (the files are still readable).
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from daemon.cli_errors import ConfigClickError, exit_codes
from daemon.cli_object import (
    SEED_HELP,
    ObjectChoice,
    choose_object,
    object_source_options,
)
from daemon.running import DEFAULT_SIM_SPEED, session_geometry
from recordings.errors import RecordingError

if TYPE_CHECKING:
    from daemon.live import LiveAddress, LivePublisher
    from daemon.schedule import ScheduleKind
    from daemon.status import StatusSnapshot

__all__ = ["DEFAULT_SIM_SPEED", "register", "session_geometry"]

log = logging.getLogger("daemon.capture")

EXIT_LOCKED = 75
#: daemon.schedule.MAX_POSES (a test keeps them equal): the bound of --poses. Not imported
#: from there: that would load numpy into every ``nbv-capture`` start-up, ``--help`` too;
#: the session checks the count again with ``check_pose_count``.
MAX_POSES = 1_000_000


def register(group: click.Group) -> None:
    """Add this module's commands to ``group``."""
    group.add_command(run_cmd)
    group.add_command(status_cmd)


# ------------------------------------------------------------------ logging
_SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
                    logging.CRITICAL: 2}


class _JournalFormatter(logging.Formatter):
    """``<priority>logger: message`` (sd-daemon(3) prefixes; journald adds the time)."""

    def format(self, record: logging.LogRecord) -> str:
        prio = _SYSLOG_PRIORITY.get(record.levelno, 6)
        return f"<{prio}>{record.name}: {super().format(record)}"


def _stderr_is_journal() -> bool:
    """True when systemd connected stderr to the journal (``$JOURNAL_STREAM``)."""
    value = os.environ.get("JOURNAL_STREAM", "")
    if not value or ":" not in value:
        return False
    try:
        dev, ino = (int(v) for v in value.split(":", 1))
        st = os.fstat(sys.stderr.fileno())
    except (ValueError, OSError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


def _configure_journal_logging() -> None:
    if not _stderr_is_journal():
        return
    for handler in logging.getLogger().handlers:
        handler.setFormatter(_JournalFormatter("%(message)s"))


# ------------------------------------------------------------------ helpers
def _default_out() -> Path:
    state = os.environ.get("STATE_DIRECTORY")
    if state:
        return Path(state.split(":")[0])
    return Path("captures")


def parse_foxglove(ctx: click.Context, param: click.Parameter, value: str | None
                   ) -> LiveAddress | None:
    """Click callback of ``--foxglove [HOST:]PORT`` (a bad address: exit 2, named)."""
    if value is None or value == "":
        return None
    from daemon.live import parse_address

    try:
        return parse_address(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from exc


FOXGLOVE_HELP = ("Publish the captures live to Foxglove (clouds, joint states, TF, status; "
                 "the recording's topics and ROS 2 schemas) on a WebSocket server at "
                 "[HOST:]PORT, e.g. 8765 (localhost only) or 0.0.0.0:8765 (every interface: "
                 "anyone who can reach the port sees the data, unencrypted). Off by default; "
                 "a slow or failing viewer never slows or stops the capture. "
                 "See docs/live-view.md.")


def rig_config_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """The ``--config`` (motors) and ``--camera-config`` options of ``run`` and ``serve``."""
    f = click.option("--camera-config", type=click.Path(exists=True, dir_okay=False,
                     path_type=Path), default=None, envvar="NBV_CAPTURE_CAMERA_CONFIG",
                     show_envvar=True, help="Camera TOML (default: the shipped "
                     "firmware_config/camera/d415.toml).")(f)
    return click.option("--config", "motor_config", type=click.Path(
        exists=True, dir_okay=False, path_type=Path), default=None,
        envvar="NBV_CAPTURE_MOTOR_CONFIG", show_envvar=True,
        help="Motor rig TOML (default: the shipped firmware_config/motors/rig.toml).")(f)


def foxglove_option(envvar: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The ``--foxglove`` option of ``run`` and ``serve``."""
    return click.option("--foxglove", "foxglove", default=None, metavar="[HOST:]PORT",
                        callback=parse_foxglove, envvar=envvar, show_envvar=True,
                        help=FOXGLOVE_HELP)


def start_live_view(address: LiveAddress | None, name: str) -> LivePublisher | None:
    """The started live view server of ``--foxglove`` (None without the option); raises
    :class:`~daemon.live.LiveViewError` (exit 2) when it cannot listen."""
    if address is None:
        return None
    from daemon.live import LivePublisher

    live = LivePublisher(address, name=name).start()
    click.echo(f"live view: {live.url} (Foxglove: Open connection > Foxglove WebSocket)",
               err=True)
    return live


def check_finite(value: float | None, option: str) -> None:
    """Refuse NaN and infinity (click's FloatRange lets NaN through): exit 2."""
    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"{value!r} is not a finite number", param_hint=option)


# ------------------------------------------------------------------ run
@click.command("run")
@click.option("--object", "object_name", default=None, metavar="NAME",
              help="Object to capture (directory name; with --sim a catalogue object, see "
                   "`nbv-capture objects`, or the name of the --mesh).")
@object_source_options
@click.option("--poses", type=click.IntRange(min=1, max=MAX_POSES), default=5000,
              show_default=True, envvar="NBV_CAPTURE_POSES", show_envvar=True,
              help="Planned number of poses.")
@click.option("--seed", type=click.IntRange(min=0, max=2**31 - 1), default=None,
              envvar="NBV_CAPTURE_SEED", show_envvar=True,
              help="Seed of the pose schedule (and of the simulated rig and camera "
                   f"noise). {SEED_HELP}")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, envvar="NBV_CAPTURE_OUT", show_envvar=True,
              help="Recording root; the session goes to OUT/OBJECT/<schedule>-seed<S>. "
                   "Default: $STATE_DIRECTORY (systemd), else ./captures.")
@rig_config_options
@click.option("--sim", is_flag=True, help="Use the emulated rig: the motor emulator in its "
              "own process on a pty (driven by dynamixel-sdk) and a simulated D415. Never "
              "a silent fallback: without --sim the real hardware is required.")
@click.option("--sim-speed", type=click.FloatRange(min=0.01), default=None, metavar="X",
              help=f"Emulator time scale (--sim only; default {DEFAULT_SIM_SPEED:g}): motion "
                   "runs X times faster than real time.")
@click.option("--stratified", is_flag=True, help="Stratified schedule: every one of the "
              "20 x 10 yaw/pitch buckets gets a capture in each block of 200 poses.")
@click.option("--captures-per-segment", type=click.IntRange(min=1), default=500,
              show_default=True, help="Captures per MCAP segment file.")
@click.option("--max-consecutive-failures", type=click.IntRange(min=1), default=10,
              show_default=True, help="Park and exit non-zero after this many failed "
              "poses in a row.")
@click.option("--settle-s", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Wait after each move before grabbing (simulated seconds with --sim).")
@click.option("--port", default=None, help="Serial port (real rig; default from the config).")
@click.option("--serial", "camera_serial", default=None,
              help="RealSense serial number (real rig; default: the first camera).")
@click.option("--runtime-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where the status file goes (default: $RUNTIME_DIRECTORY, else "
                   "$XDG_RUNTIME_DIR/nbv-capture, else /tmp/nbv-capture-UID).")
@click.option("--lock-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Rig lock files (default: OUT/.locks). The session's own lock is always "
                   "OUT/OBJECT/.SESSION.lock, next to the session, whatever this says.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar on stderr (default: when stderr is a terminal).")
@click.option("--fsync/--no-fsync", default=True, show_default=True,
              help="fsync every capture (a power cut loses only the captures in flight, which a "
                   "resumed run takes again).")
@foxglove_option("NBV_CAPTURE_FOXGLOVE")
def run_cmd(  # noqa: PLR0917 - one parameter per click option
    object_name: str | None, mesh_path: Path | None, mesh_units: str | None, fit: bool,
    mounting: str | None, poses: int, seed: int | None, out_dir: Path | None,
    motor_config: Path | None, camera_config: Path | None, sim: bool, sim_speed: float | None,
    stratified: bool, captures_per_segment: int, max_consecutive_failures: int,
    settle_s: float, port: str | None, camera_serial: str | None, runtime_dir: Path | None,
    lock_dir: Path | None, progress: bool | None, fsync: bool, foxglove: LiveAddress | None,
) -> None:
    """Capture one object: connect, apply and verify the firmware settings, then for each
    pose of the schedule move, settle, grab, build the cloud and record it, until the
    planned count; then park, torque off, close the session.

    Re-running the same command resumes the session (also after a crash or kill): no
    capture is lost or duplicated. SIGTERM/SIGINT stop after the capture in flight; a
    second signal aborts the move in flight.

    With --sim the object is mounted at a random orientation derived from its name
    (--mounting) and every segment carries the mounted mesh as the attachment
    ground_truth_mesh.ply (recordings/FORMAT.md).

    \b
    Simulated:  nbv-capture run --sim --object bunny --poses 300
    Own mesh:   nbv-capture run --sim --mesh part.stl --mesh-units mm --poses 300
    Real rig:   nbv-capture -v run --object mug --poses 5000
    Live view:  nbv-capture run --sim --object bunny --poses 300 --foxglove 8765
    """
    from daemon.schedule import ScheduleKind

    choice = choose_object(object_name, mesh_path, mesh_units, fit, mounting, sim=sim)
    if sim_speed is not None and not sim:
        raise click.UsageError("--sim-speed needs --sim")
    check_finite(sim_speed, "--sim-speed")
    check_finite(settle_s, "--settle-s")
    if sim and (port is not None or camera_serial is not None):
        raise click.UsageError("--port and --serial are for the real rig, not --sim")
    _configure_journal_logging()
    out = out_dir if out_dir is not None else _default_out()
    speed = sim_speed if sim_speed is not None else DEFAULT_SIM_SPEED
    with exit_codes():
        result_code = _run(
            choice=choice, poses=poses, seed=seed, out=out,
            motor_config=motor_config, camera_config=camera_config, sim=sim, sim_speed=speed,
            schedule=ScheduleKind.STRATIFIED if stratified else ScheduleKind.UNIFORM,
            captures_per_segment=captures_per_segment,
            max_consecutive_failures=max_consecutive_failures, settle_s=settle_s, port=port,
            camera_serial=camera_serial, runtime_dir=runtime_dir, lock_dir=lock_dir,
            progress=sys.stderr.isatty() if progress is None else progress, fsync=fsync,
            foxglove=foxglove)
    sys.exit(result_code)


def _run(*, choice: ObjectChoice, poses: int, seed: int | None, out: Path,
         motor_config: Path | None,
         camera_config: Path | None, sim: bool, sim_speed: float, schedule: ScheduleKind,
         captures_per_segment: int, max_consecutive_failures: int, settle_s: float,
         port: str | None, camera_serial: str | None, runtime_dir: Path | None,
         lock_dir: Path | None, progress: bool, fsync: bool,
         foxglove: LiveAddress | None = None) -> int:
    from daemon.lock import LockHeldError
    from daemon.running import RigOptions, prepare_rig, running_capture, session_config
    from daemon.session.resume import SessionMismatchError
    from daemon.status import runtime_dir as default_runtime_dir

    prepared = prepare_rig(
        RigOptions(choice=choice, seed=seed, motor_config=motor_config,
                   camera_config=camera_config, sim=sim, sim_speed=sim_speed,
                   settle_s=settle_s, port=port, camera_serial=camera_serial),
        note=lambda text: click.echo(f"note: {text}", err=True))
    object_name = choice.name
    try:
        cfg = session_config(
            prepared, out, poses=poses, schedule=schedule,
            captures_per_segment=captures_per_segment,
            max_consecutive_failures=max_consecutive_failures, fsync=fsync, progress=progress)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        with running_capture(
                prepared, cfg, lock_dir=lock_dir if lock_dir is not None else out / ".locks",
                run_dir=runtime_dir if runtime_dir is not None else default_runtime_dir(),
                live_view=lambda: start_live_view(foxglove, f"nbv-capture {object_name}"),
        ) as capture:
            log.info("event=start object=%s session=%s poses=%d seed=%d seed_source=%s "
                     "schedule=%s rig=%s mounting=%s pid=%d", object_name, cfg.session_dir,
                     poses, prepared.seed, prepared.seed_source, schedule.value,
                     prepared.rig_label, choice.mounting if sim else "-", os.getpid())
            try:
                result = capture.session.run()
            except SessionMismatchError as exc:
                raise ConfigClickError(str(exc)) from exc
    except LockHeldError as exc:
        click.echo(f"Error: {exc}", err=True)
        return EXIT_LOCKED
    summary = (f"{result.state.value}: {result.completed}/{result.planned} poses in "
               f"{result.session_dir} ({result.ok} ok, {result.failed} failed, "
               f"{result.written} written by this run)")
    if result.reason:
        summary += f"; {result.reason}"
    click.echo(summary, err=True)
    return result.exit_code


# ------------------------------------------------------------------ status
@click.command("status")
@click.option("--object", "object_name", default=None, metavar="NAME",
              help="Only this object's sessions, each of them (the object's current session "
                   "first; default: every daemon that left a status file).")
@click.option("--json", "as_json", is_flag=True,
              help="Print JSON (for scripts): a list of status documents, one per session "
                   "(with --session: the one document).")
@click.option("--runtime-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where the daemons' status files are (default as for `run`).")
@click.option("--session", "session_dir", type=click.Path(exists=True, file_okay=False,
              path_type=Path), default=None,
              help="Report from a session directory on disk instead (no daemon needed).")
def status_cmd(object_name: str | None, as_json: bool, runtime_dir: Path | None,
               session_dir: Path | None) -> None:
    """Progress, rate, ETA, last error and bucket coverage of capture daemons.

    Every session has its own status file, so two sessions of one object (another seed,
    schedule or --out) are both listed.

    \b
    nbv-capture status                 every daemon (running or finished)
    nbv-capture status --object bunny  every session of bunny, its current one first
    nbv-capture status --object bunny --json
    nbv-capture status --session captures/bunny/uniform-seed1774468189
    """
    from daemon.status import format_status, list_status, status_dirs

    if session_dir is not None:
        snap = _snapshot_from_disk(session_dir)
        click.echo(json.dumps(json.loads(snap.to_json()), indent=2) if as_json
                   else format_status(snap))
        return
    dirs = [runtime_dir] if runtime_dir is not None else status_dirs()
    where = " or ".join(str(d) for d in dirs)
    if object_name is not None:
        snaps = _object_sessions(dirs, object_name)
        if not snaps:
            raise click.ClickException(
                f"no status for object {object_name!r} in {where} (no daemon has run for "
                "it since boot; use --session DIR to read a recording, or --runtime-dir)")
    else:
        snaps = _dedupe([snap for d in dirs for snap in list_status(d)])
        if not snaps and not as_json:
            click.echo(f"no capture daemon status files in {where}")
            return
    if as_json:
        click.echo(json.dumps([json.loads(s.to_json()) for s in snaps], indent=2))
        return
    click.echo("\n\n".join(format_status(s) for s in snaps))


def _dedupe(snaps: list[StatusSnapshot]) -> list[StatusSnapshot]:
    """Each session once (the first directory that has it wins)."""
    seen: set[str] = set()
    out = []
    for snap in snaps:
        if snap.session_dir not in seen:
            seen.add(snap.session_dir)
            out.append(snap)
    return out


def _object_sessions(dirs: list[Path], object_name: str) -> list[StatusSnapshot]:
    """Every session of ``object_name`` in ``dirs``: the one the object's link
    (``<object>.status.json``) points at first, then the others, latest update first.
    A link whose file cannot be read, with no other session to show, is an error naming
    the file (exit 1)."""
    from daemon.status import list_status, read_status, status_path

    snaps = _dedupe([snap for d in dirs for snap in list_status(d, object_name)])
    current: set[str] = set()
    broken: list[tuple[Path, Exception]] = []
    for d in dirs:
        link = status_path(d, object_name)
        if not (link.exists() or link.is_symlink()):
            continue
        try:
            current.add(read_status(link).session_dir)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            broken.append((link, exc))
    if not snaps and broken:
        bad, why = broken[0]
        raise click.ClickException(f"cannot read {bad}: {why}")
    return sorted(snaps, key=lambda s: (s.session_dir not in current, -s.updated_ns))


def _snapshot_from_disk(session_dir: Path) -> StatusSnapshot:
    """A status snapshot computed from a recording (state DONE/STOPPED, no rate)."""
    from daemon.schedule import PoseSpace
    from daemon.session.loop import first_missing
    from daemon.session.resume import scan_session
    from daemon.status import DaemonState, StatusSnapshot

    try:
        from recordings.reader import open_session

        meta = open_session(session_dir).meta
        space = PoseSpace.from_rig(meta.rig)
        existing = scan_session(session_dir, space)
    except RecordingError as exc:
        raise click.ClickException(str(exc)) from exc
    done = set(existing.done)
    state = DaemonState.DONE if len(done) >= meta.planned_poses else DaemonState.STOPPED
    return StatusSnapshot(
        object_name=meta.object_name, session_dir=str(session_dir), pid=0, state=state,
        planned=meta.planned_poses, completed=len(done), ok=existing.ok,
        failed=existing.failed, next_index=first_missing(done, meta.planned_poses),
        n_yaw=space.n_yaw, n_pitch=space.n_pitch, bucket_counts=existing.bucket_counts,
        schedule=meta.schedule, seed=meta.seed, sim=meta.extra.get("sim") == "true",
        started_ns=meta.started_ns, message=existing.report,
    )

"""``nbv-capture serve``: the rig server (recordings/PROTOCOL.md).

Exit codes as ``run``: 0 stopped by SIGTERM/SIGINT, 1 a run-time failure (the rig cannot
be connected), 2 a usage or configuration error, 75 another process holds the rig or the
socket, 130 aborted by a repeated signal.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from daemon.cli_capture import foxglove_option, rig_config_options
from daemon.cli_errors import exit_codes
from daemon.cli_object import SEED_HELP, choose_object, object_source_options
from daemon.running import DEFAULT_SIM_SPEED

if TYPE_CHECKING:
    from daemon.live import LiveAddress

log = logging.getLogger("daemon.serve")

EXIT_LOCKED = 75
_TCP_RE = re.compile(r"^tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>\d{1,5})$")


def default_socket() -> Path:
    """``$RUNTIME_DIRECTORY/rig.sock`` (systemd), else the status runtime dir's."""
    runtime = os.environ.get("RUNTIME_DIRECTORY")
    if runtime:
        return Path(runtime.split(":")[0]) / "rig.sock"
    from daemon.status import runtime_dir

    return runtime_dir() / "rig.sock"


def parse_listen(text: str) -> tuple[str, int]:
    m = _TCP_RE.match(text)
    if not m or not 0 < int(m["port"]) <= 65535:
        raise click.BadParameter(f"{text!r} is not tcp://HOST:PORT (port 1..65535)",
                                 param_hint="--listen")
    return m["host"].strip("[]"), int(m["port"])


def read_token(path: Path) -> bytes:
    try:
        token = path.read_bytes().strip()
        mode = path.stat().st_mode
    except OSError as exc:
        raise click.BadParameter(f"cannot read {path}: {exc.strerror}",
                                 param_hint="--token-file") from exc
    if len(token) < 16:
        raise click.BadParameter(f"{path} holds {len(token)} bytes; a token needs at least 16 "
                                 "(e.g. `openssl rand -hex 32 > FILE`)", param_hint="--token-file")
    if mode & 0o077:
        raise click.BadParameter(f"{path} is readable by others (mode {mode & 0o777:o}); "
                                 "chmod 600 it", param_hint="--token-file")
    return token


@click.command("serve")
@click.option("--object", "object_name", default=None, metavar="NAME",
              help="The object on the rig (with --sim a catalogue object or the --mesh name).")
@object_source_options
@click.option("--seed", type=click.IntRange(min=0, max=2**31 - 1), default=None,
              help=f"Seed of the simulated rig and camera noise. {SEED_HELP}")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, envvar="NBV_CAPTURE_OUT", show_envvar=True,
              help="Recording root; an episode goes to OUT/OBJECT/EPISODE_ID. Default: "
                   "$STATE_DIRECTORY (systemd), else ./captures.")
@click.option("--socket", "socket_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Unix socket to listen on (default: "
                                 "$RUNTIME_DIRECTORY/rig.sock, else the runtime dir's).")
@click.option("--socket-group", default=None, metavar="GROUP",
              help="Group owning the socket (mode 0660), e.g. the group of the explorer's user.")
@click.option("--listen", default=None, metavar="tcp://HOST:PORT",
              help="Listen on TCP instead of the Unix socket (needs --token-file). Anyone "
                   "who can reach the port and knows the token can move the rig: bind to "
                   "127.0.0.1 or a trusted network only; the traffic is not encrypted.")
@click.option("--token-file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="File holding the token a TCP client sends in 'hello' "
                                 "(>= 16 bytes, mode 600).")
@rig_config_options
@click.option("--sim", is_flag=True, help="The emulated rig (motor emulator on a pty, "
              "simulated D415); without it the real hardware is required.")
@click.option("--sim-speed", type=click.FloatRange(min=0.01), default=None, metavar="X",
              help=f"Emulator time scale (--sim only; default {DEFAULT_SIM_SPEED:g}).")
@click.option("--settle-s", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Wait after each move before grabbing.")
@click.option("--max-captures", type=click.IntRange(min=1, max=1_000_000), default=1000,
              show_default=True, help="Captures per episode (its planned_poses).")
@click.option("--captures-per-segment", type=click.IntRange(min=1), default=1,
              show_default=True, help="Captures per MCAP segment file; a segment is "
              "finished as soon as it is full, so with 1 a server killed between requests "
              "leaves only finished segments.")
@click.option("--idle-timeout-s", type=click.FloatRange(min=0), default=0.0,
              show_default=True, help="Drop a client silent this long (0: never).")
@click.option("--port", default=None, help="Serial port (real rig; default from the config).")
@click.option("--serial", "camera_serial", default=None,
              help="RealSense serial number (real rig; default: the first camera).")
@click.option("--lock-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Rig lock files (default: OUT/.locks); episode locks live next to them.")
@click.option("--fsync/--no-fsync", default=True, show_default=True,
              help="fsync every capture before it is acknowledged.")
@foxglove_option("NBV_SERVE_FOXGLOVE")
def serve_cmd(  # noqa: PLR0917 - one parameter per click option
    object_name: str | None, mesh_path: Path | None, mesh_units: str | None, fit: bool,
    mounting: str | None, seed: int | None, out_dir: Path | None, socket_path: Path | None,
    socket_group: str | None, listen: str | None, token_file: Path | None,
    motor_config: Path | None, camera_config: Path | None, sim: bool, sim_speed: float | None,
    settle_s: float, max_captures: int, captures_per_segment: int, idle_timeout_s: float,
    port: str | None, camera_serial: str | None, lock_dir: Path | None, fsync: bool,
    foxglove: LiveAddress | None,
) -> None:
    """Serve the rig to one client at a time: connect it as `run` does (firmware
    verified, sd_notify READY, watchdog), then answer JSON-lines requests (hello, status,
    open, move, capture, fetch, park, bye; recordings/PROTOCOL.md) on a Unix socket.
    Captures go to the episode's session OUT/OBJECT/EPISODE_ID exactly as `run` records
    them. SIGTERM finishes the request in flight, parks and switches torque off.

    \b
    Simulated:  nbv-capture serve --sim --object bunny --socket /tmp/rig.sock
    Real rig:   nbv-capture -v serve --object mug --socket-group nbv
    Live view:  nbv-capture serve --sim --object bunny --foxglove 8765
    """
    from daemon.cli_capture import _configure_journal_logging, _default_out, check_finite
    from daemon.cli_object import check_sim_only

    choice = choose_object(object_name, mesh_path, mesh_units, fit, mounting, sim=sim)
    if not sim:
        check_sim_only(mesh_path, mesh_units, fit, mounting)
    if sim_speed is not None and not sim:
        raise click.UsageError("--sim-speed needs --sim")
    if sim and (port is not None or camera_serial is not None):
        raise click.UsageError("--port and --serial are for the real rig, not --sim")
    check_finite(sim_speed, "--sim-speed")
    check_finite(settle_s, "--settle-s")
    check_finite(idle_timeout_s, "--idle-timeout-s")
    tcp: tuple[str, int] | None = None
    token: bytes | None = None
    if listen is not None:
        if socket_path is not None:
            raise click.UsageError("--listen and --socket exclude each other")
        tcp = parse_listen(listen)
        if token_file is None:
            raise click.UsageError("--listen needs --token-file (TCP without a token would "
                                   "let anyone on the network move the rig)")
        token = read_token(token_file)
    elif token_file is not None:
        raise click.UsageError("--token-file goes with --listen (the Unix socket is guarded "
                               "by its file mode and group)")
    _configure_journal_logging()
    out = out_dir if out_dir is not None else _default_out()
    with exit_codes():
        code = _serve(choice=choice, seed=seed, out=out, socket_path=socket_path,
                      socket_group=socket_group, tcp=tcp, token=token,
                      motor_config=motor_config, camera_config=camera_config, sim=sim,
                      sim_speed=sim_speed if sim_speed is not None else DEFAULT_SIM_SPEED,
                      settle_s=settle_s, max_captures=max_captures,
                      captures_per_segment=captures_per_segment,
                      idle_timeout_s=idle_timeout_s, port=port, camera_serial=camera_serial,
                      lock_dir=lock_dir, fsync=fsync, foxglove=foxglove)
    sys.exit(code)


def _serve(*, choice: object, seed: int | None, out: Path, socket_path: Path | None,
           socket_group: str | None, tcp: tuple[str, int] | None, token: bytes | None,
           motor_config: Path | None, camera_config: Path | None, sim: bool,
           sim_speed: float, settle_s: float, max_captures: int, captures_per_segment: int,
           idle_timeout_s: float, port: str | None, camera_serial: str | None,
           lock_dir: Path | None, fsync: bool, foxglove: LiveAddress | None = None) -> int:
    from daemon.cli_capture import start_live_view
    from daemon.cli_object import ObjectChoice
    from daemon.lock import LockHeldError
    from daemon.running import RigOptions, prepare_rig, running_rig
    from daemon.serve.server import RigServer, ServeConfig, ServeError
    from daemon.session.stop import AbortNow

    assert isinstance(choice, ObjectChoice)
    try:
        cfg = ServeConfig(
            out_dir=out, socket_path=None if tcp else (socket_path or default_socket()),
            tcp_host=tcp[0] if tcp else None, tcp_port=tcp[1] if tcp else 0, token=token,
            socket_group=socket_group, max_captures=max_captures,
            captures_per_segment=captures_per_segment, fsync=fsync,
            idle_timeout_s=idle_timeout_s)
    except ServeError as exc:
        raise click.UsageError(str(exc)) from exc
    prepared = prepare_rig(
        RigOptions(choice=choice, seed=seed, motor_config=motor_config,
                   camera_config=camera_config, sim=sim, sim_speed=sim_speed,
                   settle_s=settle_s, port=port, camera_serial=camera_serial),
        note=lambda text: click.echo(f"note: {text}", err=True))
    try:
        with running_rig(prepared, lock_dir=lock_dir if lock_dir is not None
                         else out / ".locks") as running, \
                contextlib.ExitStack() as stack:
            live = start_live_view(foxglove, f"nbv-capture serve {prepared.object_name}")
            if live is not None:
                stack.callback(live.close)
            server = RigServer(cfg, running, live=live)
            try:
                address = server.listen()
            except ServeError as exc:
                if "another server" in str(exc):
                    click.echo(f"Error: {exc}", err=True)
                    return EXIT_LOCKED
                raise
            click.echo(f"serving {address}", err=True)
            try:
                return server.run()
            except AbortNow as exc:  # a third signal: the files are closed on the way out
                click.echo(f"aborted by {exc}", err=True)
                return 130
    except LockHeldError as exc:
        click.echo(f"Error: {exc}", err=True)
        return EXIT_LOCKED

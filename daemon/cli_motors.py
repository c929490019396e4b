"""``nbv-capture`` subcommands: motors (``firmware show|diff|apply``, ``scan``, ``emulate``)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import click

from daemon.errors import DaemonError
from daemon.motors.config import DEFAULT_RIG_CONFIG, MotorRigConfig, load_rig_config

CONFIG_OPTION = click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=DEFAULT_RIG_CONFIG,
    show_default=True,
    help="Motor settings of the rig (TOML).",
)
PORT_OPTION = click.option(
    "--port", default=None, help="Serial port (default: the config's [bus] port)."
)
SIM_OPTION = click.option(
    "--sim",
    is_flag=True,
    help="Run against a freshly started emulator (factory-fresh motors) instead of hardware.",
)


def _load(config_path: Path) -> MotorRigConfig:
    try:
        return load_rig_config(config_path)
    except DaemonError as exc:
        raise click.ClickException(str(exc)) from None


@contextlib.contextmanager
def _emulator_port(cfg: MotorRigConfig, sim: bool, port: str | None) -> Iterator[str]:
    if not sim:
        yield port or cfg.port
        return
    from daemon.sim.dxl_emulator import EmulatorProcess

    with EmulatorProcess(cfg, time_scale=20.0) as emu:
        click.echo(f"emulated bus on {emu.port}", err=True)
        yield emu.port


def _table(rows: Sequence[Sequence[object]], header: Sequence[str]) -> str:
    cells = [list(map(str, header))] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()
             for row in cells]  # fmt: skip
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


@click.group("firmware")
def firmware() -> None:
    """Compare and write the motors' settings (firmware_config/motors/rig.toml).

    \b
    show   every configured item: configured vs actual value
    diff   only the differences (exit status 1 when there are any)
    apply  write the differing settings (EEPROM items with torque off), verify, torque off
    """


def _settings_command(config_path: Path, port: str | None, sim: bool, mode: str) -> None:
    from daemon.motors.driver import DynamixelBus

    cfg = _load(config_path)
    differences = 0
    try:
        with _emulator_port(cfg, sim, port) as port_name:
            bus = DynamixelBus(cfg, port=port_name)
            bus.connect()
            try:
                if mode == "apply":
                    bus.apply_settings(enable_torque=False)
                readings = bus.read_settings()
            finally:
                bus.close(park=False)
    except DaemonError as exc:
        raise click.ClickException(str(exc)) from None
    rows = []
    for r in readings:
        differences += not r.matches
        if mode == "diff" and r.matches:
            continue
        rows.append((r.role, r.motor_id, r.item, r.area, r.configured, r.actual,
                     "ok" if r.matches else "DIFF"))  # fmt: skip
    if rows:
        click.echo(_table(rows, ("role", "id", "item", "area", "configured", "actual", "")))
    if mode == "diff":
        click.echo(f"{differences} difference(s)" if differences else "no differences")
        if differences:
            sys.exit(1)
    elif mode == "apply":
        click.echo(f"applied and verified {len(readings)} setting(s) on {port_name}")


@firmware.command("show")
@CONFIG_OPTION
@PORT_OPTION
@SIM_OPTION
def firmware_show(config_path: Path, port: str | None, sim: bool) -> None:
    """Print configured and actual value of every configured item (writes nothing)."""
    _settings_command(config_path, port, sim, "show")


@firmware.command("diff")
@CONFIG_OPTION
@PORT_OPTION
@SIM_OPTION
def firmware_diff(config_path: Path, port: str | None, sim: bool) -> None:
    """Print the items whose motor value differs from the config; exit 1 if any."""
    _settings_command(config_path, port, sim, "diff")


@firmware.command("apply")
@CONFIG_OPTION
@PORT_OPTION
@SIM_OPTION
def firmware_apply(config_path: Path, port: str | None, sim: bool) -> None:
    """Write the config to the motors (EEPROM only where it differs), read back, verify."""
    _settings_command(config_path, port, sim, "apply")


@click.command("scan")
@click.option("--port", default=None, help="Serial port to scan (required without --sim).")
@click.option(
    "--baud",
    "baud_rates",
    type=int,
    multiple=True,
    help="Baud rate to try (repeatable; default: every X-series rate the SDK supports).",
)
@CONFIG_OPTION
@SIM_OPTION
def scan(port: str | None, baud_rates: tuple[int, ...], config_path: Path, sim: bool) -> None:
    """List the motor IDs, models and firmware versions found at each baud rate."""
    from tqdm import tqdm

    from daemon.motors.scan import SCAN_BAUD_RATES, scan_bus

    if port is None and not sim:
        raise click.UsageError("give --port PORT (e.g. /dev/ttyUSB0), or --sim")
    cfg = _load(config_path)
    rates = baud_rates or SCAN_BAUD_RATES
    try:
        with (
            _emulator_port(cfg, sim, port) as port_name,
            tqdm(total=len(rates), desc=f"scan {port_name}", unit="baud", file=sys.stderr,
                 leave=False) as bar,
        ):  # fmt: skip

            def progress(baud: int) -> None:
                bar.set_postfix_str(f"{baud} baud")
                bar.update()

            found = scan_bus(port_name, rates, latency_timer_ms=cfg.latency_timer_ms,
                             on_baud_rate=progress)  # fmt: skip
    except DaemonError as exc:
        raise click.ClickException(str(exc)) from None
    if not found:
        click.echo(f"no motors answered on {port_name} at {', '.join(map(str, rates))} baud")
        return
    rows = [(m.baud_rate, m.motor_id, m.model or "unknown", m.model_number, m.firmware_version)
            for m in found]  # fmt: skip
    click.echo(_table(rows, ("baud", "id", "model", "model number", "firmware")))


@click.command("emulate")
@CONFIG_OPTION
@click.option("--time-scale", type=click.FloatRange(min=0.001), default=1.0, show_default=True,
              help="Simulated seconds per real second (moves run this much faster).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of encoder noise.")
@click.option("--link", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also create this symlink to the pty (e.g. /tmp/ttyDXL).")  # fmt: skip
def emulate(config_path: Path, time_scale: float, seed: int, link: Path | None) -> None:
    """Serve the config's motors (factory-fresh) on a pseudo-terminal until Ctrl-C.

    Prints the pty path on stdout; point the tools at it, e.g.
    `nbv-capture firmware apply --port /dev/pts/N`.
    """
    from daemon.sim.dxl_emulator import run_standalone, spec_from_config

    cfg = _load(config_path)
    spec = spec_from_config(cfg, time_scale=time_scale, seed=seed)

    def announce(port: str) -> None:
        click.echo(port)
        sys.stdout.flush()
        motors = ", ".join(f"{m.role} ID {m.motor_id} ({m.model})" for m in cfg.motors)
        click.echo(
            f"emulating {motors} at {cfg.baud_rate} baud on {port}"
            f"{f' (link {link})' if link else ''}, time scale {time_scale}; Ctrl-C stops",
            err=True,
        )

    try:
        run_standalone(spec, link=link, announce=announce)
    except (DaemonError, OSError) as exc:
        raise click.ClickException(str(exc)) from None


def register(group: click.Group) -> None:
    """Add this module's commands to ``group``."""
    group.add_command(firmware)
    group.add_command(scan)
    group.add_command(emulate)

"""``nbv-capture firmware show|diff|apply``, ``scan`` and ``emulate``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from daemon.cli import main
from daemon.motors.config import DEFAULT_RIG_CONFIG, load_rig_config
from daemon.motors.driver import DynamixelBus
from daemon.sim.dxl_emulator import EmulatorProcess


@pytest.fixture
def emu() -> Iterator[EmulatorProcess]:
    with EmulatorProcess(time_scale=100.0) as e:
        yield e


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    assert not isinstance(result.exception, Exception) or isinstance(
        result.exception, SystemExit
    ), result.exception
    return result.exit_code, result.output


def test_diff_then_apply_then_no_diff(emu: EmulatorProcess) -> None:
    code, out = run("firmware", "diff", "--port", emu.port)
    assert code == 1
    assert "Min Position Limit" in out and "1024" in out and "DIFF" in out
    assert "8 difference(s)" in out
    assert emu.read_item(1, "Min Position Limit") == 0  # diff writes nothing

    code, out = run("firmware", "apply", "--port", emu.port)
    assert code == 0, out
    assert "applied and verified 20 setting(s)" in out
    assert emu.read_item(1, "Min Position Limit") == 1024
    assert emu.read_item(2, "Torque Enable") == 0  # the tool leaves torque off

    code, out = run("firmware", "diff", "--port", emu.port)
    assert (code, out.strip()) == (0, "no differences")
    code, out = run("firmware", "show", "--port", emu.port)
    assert code == 0 and out.count(" ok") == 20


def test_show_with_sim_starts_its_own_emulator() -> None:
    code, out = run("firmware", "show", "--sim")
    assert code == 0
    assert "Profile Velocity" in out and "DIFF" in out


def test_user_errors_have_messages_not_tracebacks(tmp_path: Path) -> None:
    bad = tmp_path / "rig.toml"
    bad.write_text(
        DEFAULT_RIG_CONFIG.read_text(encoding="utf-8").replace(
            "max_position_limit = 3072", "max_position_limit = 9999"
        ),
        encoding="utf-8",
    )
    code, out = run("firmware", "show", "--config", str(bad))
    assert code == 1
    assert "Error:" in out and "9999" in out and "0..4095" in out and "Traceback" not in out
    code, out = run("firmware", "diff", "--port", "/dev/nonexistent-dxl")
    assert code == 1 and "serial port /dev/nonexistent-dxl does not exist" in out
    code, out = run("scan")
    assert code == 2 and "--port" in out


def test_scan_lists_ids_models_and_firmware(emu: EmulatorProcess) -> None:
    code, out = run("scan", "--port", emu.port, "--baud", "57600")
    assert code == 0, out
    lines = [line.split() for line in out.splitlines() if line.startswith("57600")]
    assert lines == [["57600", "1", "XL430-W250", "1060", "46"],
                     ["57600", "2", "XL430-W250", "1060", "46"]]  # fmt: skip


def test_emulate_serves_until_sigterm(tmp_path: Path) -> None:
    link = tmp_path / "ttyDXL"
    cli = [sys.executable, "-c", "from daemon.cli import main; main()"]
    proc = subprocess.Popen(
        [*cli, "emulate", "--time-scale", "100", "--link", str(link)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), port
        assert os.path.realpath(link) == port
        cfg = load_rig_config()
        with DynamixelBus(cfg, port=str(link)) as bus:
            bus.apply_settings()
            assert bus.move(1000, 2000).reached_tolerance
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    assert proc.returncode == 0
    assert not link.exists()

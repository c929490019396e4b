"""DynamixelBus (real dynamixel-sdk) against the emulator process on a pty."""

from __future__ import annotations

import logging
import os
import random
import signal
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import serial

from daemon.errors import MotorError
from daemon.motors.base import MotorBus
from daemon.motors.config import MotorRigConfig, load_rig_config
from daemon.motors.driver import DynamixelBus
from daemon.motors.errors import (
    BusClosedError,
    GoalOutOfLimitsError,
    MotorCommError,
    MotorNotFoundError,
    MoveAbortedError,
    SerialPortNotFoundError,
    WrongModelError,
)
from daemon.sim.dxl_emulator import EmulatorProcess
from daemon.sim.dxl_faults import Fault
from daemon.sim.dxl_motor import VirtualMotorSpec

TIME_SCALE = 100.0


@pytest.fixture(scope="module")
def config() -> MotorRigConfig:
    return load_rig_config().replace(move_timeout_s=2.0)


@pytest.fixture(scope="module")
def emulator(config: MotorRigConfig) -> Iterator[EmulatorProcess]:
    with EmulatorProcess(config, time_scale=TIME_SCALE) as emu:
        yield emu


@pytest.fixture
def emu(emulator: EmulatorProcess) -> EmulatorProcess:
    emulator.reset()
    return emulator


@pytest.fixture
def bus(config: MotorRigConfig, emu: EmulatorProcess) -> Iterator[DynamixelBus]:
    with DynamixelBus(config, port=emu.port) as b:
        b.apply_settings()
        yield b


def test_implements_the_motor_bus_protocol(config: MotorRigConfig) -> None:
    bus: MotorBus = DynamixelBus(config, port="/dev/null")
    assert not DynamixelBus(config).connected
    assert bus is not None


def test_connect_pings_both_motors(config: MotorRigConfig, emu: EmulatorProcess) -> None:
    bus = DynamixelBus(config, port=emu.port)
    bus.connect()
    try:
        assert bus.connected
        assert bus.firmware_versions == {2: 46, 1: 46}
        pings = emu.stats()["instructions"]["ping"]
        assert 2 <= pings <= 2 + bus.counters.retries  # a retry only on a (rare) lost reply
    finally:
        bus.close(park=False)
    assert not bus.connected


def test_missing_motor_is_named_with_id_and_port(config: MotorRigConfig) -> None:
    with EmulatorProcess(motors=[VirtualMotorSpec(2)], time_scale=TIME_SCALE) as emu:
        bus = DynamixelBus(config, port=emu.port)
        with pytest.raises(MotorNotFoundError) as info:
            bus.connect()
        assert info.value.motor_id == 1
        message = str(info.value)
        assert "pitch motor (ID 1" in message and emu.port in message and "57600" in message
        assert not bus.connected


def test_wrong_model_is_named(config: MotorRigConfig) -> None:
    motors = [VirtualMotorSpec(2, model="XM430-W350"), VirtualMotorSpec(1)]
    with EmulatorProcess(motors=motors, time_scale=TIME_SCALE) as emu:
        with pytest.raises(WrongModelError) as info:
            DynamixelBus(config, port=emu.port).connect()
        assert (info.value.expected_model_number, info.value.found_model_number) == (1060, 1020)
        assert "XM430-W350" in str(info.value) and "XL430-W250" in str(info.value)


def test_motor_at_another_baud_rate_is_not_found(config: MotorRigConfig) -> None:
    motors = [VirtualMotorSpec(2, baud_rate=1_000_000), VirtualMotorSpec(1)]
    with (
        EmulatorProcess(motors=motors, time_scale=TIME_SCALE) as emu,
        pytest.raises(MotorNotFoundError, match=r"yaw motor \(ID 2.*scan"),
    ):
        DynamixelBus(config, port=emu.port).connect()


def test_port_that_does_not_exist(config: MotorRigConfig) -> None:
    with pytest.raises(SerialPortNotFoundError,
                       match="serial port /dev/nonexistent-dxl does not exist") as err:
        DynamixelBus(config, port="/dev/nonexistent-dxl").connect()
    assert isinstance(err.value, MotorCommError)
    assert err.value.port == "/dev/nonexistent-dxl"


def test_port_is_closed_when_setting_it_up_fails(
    config: MotorRigConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    opened: list[serial.Serial] = []

    def failing_reset(self: serial.Serial) -> None:
        opened.append(self)
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(serial.Serial, "reset_input_buffer", failing_reset)
    master, slave = os.openpty()
    try:
        with pytest.raises(MotorCommError, match="cannot open serial port"):
            DynamixelBus(config, port=os.ttyname(slave)).connect()
    finally:
        os.close(master)
        os.close(slave)
    assert len(opened) == 1
    assert not opened[0].is_open


def test_apply_then_verify(config: MotorRigConfig, emu: EmulatorProcess) -> None:
    with DynamixelBus(config, port=emu.port) as bus:
        before = bus.verify_settings()
        # factory-fresh motors: pitch limits, profile and return delay differ
        assert {(d.role, d.item) for d in before} >= {
            ("pitch", "Min Position Limit"), ("pitch", "Max Position Limit"),
            ("yaw", "Profile Velocity"), ("yaw", "Profile Acceleration"),
        }  # fmt: skip
        bus.apply_settings()
        assert bus.verify_settings() == []
        readings = bus.read_settings()
        assert all(r.matches for r in readings)
        assert len(readings) == len(config.yaw.settings) + len(config.pitch.settings)
        assert emu.read_item(1, "Min Position Limit") == 1024
        assert emu.read_item(2, "Torque Enable") == 1
    assert emu.read_item(2, "Torque Enable") == 0


def test_eeprom_is_only_written_when_it_differs(
    config: MotorRigConfig, emu: EmulatorProcess
) -> None:
    with DynamixelBus(config, port=emu.port) as bus:
        bus.apply_settings()
        writes, retries = emu.stats()["instructions"]["write"], bus.counters.retries
        bus.apply_settings()
        again = emu.stats()["instructions"]["write"] - writes
        ram = sum(1 for m in config.motors for s in m.settings if s.area.value == "ram")
        expected = ram + 2  # RAM items + torque on per motor: no EEPROM write, no torque off
        assert expected <= again <= expected + bus.counters.retries - retries
        bus.close(park=False)


def test_torque_stays_on_when_no_eeprom_item_differs(
    bus: DynamixelBus, emu: EmulatorProcess
) -> None:
    bus.move(1000, 2000)
    bus.apply_settings()  # e.g. after a reconnect: nothing to write to EEPROM
    assert emu.read_item(2, "Torque Enable") == 1
    assert emu.positions() == {2: 1000, 1: 2000}
    bus.torque_off()
    emu.write_item(1, "Homing Offset", 0)
    emu.write_item(1, "Shutdown", 20)  # an EEPROM item that differs
    bus.apply_settings()
    assert emu.read_item(1, "Shutdown") == 52 and emu.read_item(1, "Torque Enable") == 1


def test_diff_reports_a_changed_eeprom_item(bus: DynamixelBus, emu: EmulatorProcess) -> None:
    bus.torque_off()
    emu.write_item(1, "Max Position Limit", 3000)
    diffs = bus.verify_settings()
    assert [(d.role, d.item, d.configured, d.actual) for d in diffs] == [
        ("pitch", "Max Position Limit", 3072, 3000)
    ]
    assert "configured 3072, motor has 3000" in str(diffs[0])


def test_moves_across_the_range(bus: DynamixelBus, emu: EmulatorProcess) -> None:
    rng = random.Random(7)
    goals = [(0, 1024), (4095, 3072), (2048, 2048)] + [
        (rng.randint(0, 4095), rng.randint(1024, 3072)) for _ in range(4)
    ]
    tol = bus.config.move_tolerance_ticks
    for yaw, pitch in goals:
        result = bus.move(yaw, pitch)
        assert result.reached_tolerance
        assert (result.goal_yaw_ticks, result.goal_pitch_ticks) == (yaw, pitch)
        assert abs(result.yaw_ticks - yaw) <= tol and abs(result.pitch_ticks - pitch) <= tol
        assert emu.positions() == {2: yaw, 1: pitch}
        y, p = bus.read_positions()
        assert abs(y - yaw) <= 2 and abs(p - pitch) <= 2


def test_move_duration_follows_the_profile(bus: DynamixelBus) -> None:
    bus.move(0, 2048)
    result = bus.move(4095, 2048)
    # trapezoid at Profile Velocity/Acceleration 25: 4095/390.8 + 390.8/6103.5 = 10.54 s
    simulated = result.duration_s * TIME_SCALE
    assert 10.54 - 0.5 <= simulated <= 10.54 + 0.5 + 0.05 * TIME_SCALE


def test_goals_outside_the_limits_are_refused_before_sending(
    bus: DynamixelBus, emu: EmulatorProcess
) -> None:
    sync_writes = emu.stats()["instructions"].get("sync_write", 0)
    with pytest.raises(GoalOutOfLimitsError) as info:
        bus.move(2048, 1000)
    assert (info.value.axis, info.value.value, info.value.low, info.value.high) == (
        "pitch", 1000, 1024, 3072,
    )  # fmt: skip
    assert "pitch goal 1000 ticks is outside the configured limits 1024..3072" in str(info.value)
    with pytest.raises(GoalOutOfLimitsError, match="yaw goal 4096"):
        bus.move(4096, 2048)
    with pytest.raises(TypeError):
        bus.move(1.5, 2048)  # type: ignore[arg-type]
    assert emu.stats()["instructions"].get("sync_write", 0) == sync_writes
    result = bus.move(np.int64(1234), np.int32(2345))  # type: ignore[arg-type]
    assert (result.goal_yaw_ticks, result.goal_pitch_ticks) == (1234, 2345)
    assert type(result.goal_yaw_ticks) is int


def test_close_parks_then_switches_torque_off(
    config: MotorRigConfig, emu: EmulatorProcess
) -> None:
    bus = DynamixelBus(config, port=emu.port)
    bus.connect()
    bus.apply_settings()
    bus.move(100, 1100)
    bus.close()
    assert emu.positions() == {2: config.park.yaw_ticks, 1: config.park.pitch_ticks}
    assert emu.read_item(2, "Torque Enable") == 0 and emu.read_item(1, "Torque Enable") == 0
    bus.close()  # idempotent
    with pytest.raises(BusClosedError):
        bus.move(2048, 2048)


def test_context_manager_parks_and_releases_on_error(
    config: MotorRigConfig, emu: EmulatorProcess
) -> None:
    with pytest.raises(RuntimeError, match="boom"), DynamixelBus(config, port=emu.port) as bus:
        bus.apply_settings()
        bus.move(3000, 3000)
        raise RuntimeError("boom")
    assert emu.positions() == {2: 2048, 1: 2048}
    assert emu.read_item(2, "Torque Enable") == 0


@pytest.fixture
def slow_emu(emu: EmulatorProcess) -> Iterator[EmulatorProcess]:
    """Moves take about a second (time scale 5)."""
    emu.set_time_scale(5.0)
    yield emu
    emu.set_time_scale(TIME_SCALE)


def send_sigterm_soon(delay_s: float) -> threading.Timer:
    timer = threading.Timer(delay_s, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    return timer


def test_sigterm_handler_aborts_the_move_and_close_parks(
    config: MotorRigConfig, slow_emu: EmulatorProcess
) -> None:
    bus = DynamixelBus(config.replace(move_timeout_s=5.0), port=slow_emu.port)
    bus.connect()
    bus.apply_settings()
    old = signal.signal(signal.SIGTERM, lambda signum, frame: bus.abort())
    try:
        send_sigterm_soon(0.2)
        t0 = time.monotonic()
        with pytest.raises(MoveAbortedError, match="aborted"):
            bus.move(0, 2048)
        assert time.monotonic() - t0 < 1.0
    finally:
        signal.signal(signal.SIGTERM, old)
    assert 0 < slow_emu.positions()[2] < 2048  # stopped part-way
    slow_emu.set_time_scale(TIME_SCALE)
    bus.close()
    assert slow_emu.positions() == {2: 2048, 1: 2048}
    assert slow_emu.read_item(2, "Torque Enable") == 0


def test_close_works_after_a_handler_raised_inside_a_transaction(
    config: MotorRigConfig, slow_emu: EmulatorProcess
) -> None:
    bus = DynamixelBus(config.replace(move_timeout_s=5.0, move_poll_interval_s=0.0),
                       port=slow_emu.port)  # fmt: skip
    bus.connect()
    bus.apply_settings()

    def handler(signum: int, frame: object) -> None:
        raise SystemExit(143)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        send_sigterm_soon(0.2)
        with pytest.raises(SystemExit):
            bus.move(0, 2048)  # polls back-to-back: the signal lands inside an SDK call
    finally:
        signal.signal(signal.SIGTERM, old)
    slow_emu.set_time_scale(TIME_SCALE)
    bus.close()
    assert slow_emu.positions() == {2: 2048, 1: 2048}
    assert slow_emu.read_item(2, "Torque Enable") == 0
    assert slow_emu.read_item(1, "Torque Enable") == 0


def test_reboot_whose_status_is_lost_still_recovers(
    bus: DynamixelBus, emu: EmulatorProcess
) -> None:
    emu.write_item(2, "Profile Velocity", 5)  # RAM: back to the configured 25 after a reboot
    emu.inject(2, Fault.NO_REPLY, count=1)  # the REBOOT's status packet
    bus.reboot("yaw")
    assert emu.stats()["instructions"]["reboot"] == 1
    assert emu.read_item(2, "Profile Velocity") == 25
    assert bus.move(500, 2048).reached_tolerance


def test_close_survives_a_dead_bus(
    config: MotorRigConfig, caplog: pytest.LogCaptureFixture
) -> None:
    emu = EmulatorProcess(config, time_scale=TIME_SCALE)
    fast = config.replace(comm_retries=0)
    bus = DynamixelBus(fast, port=emu.port)
    bus.connect()
    bus.apply_settings()
    emu.close()  # the motors vanish (power cut)
    with caplog.at_level(logging.ERROR):
        bus.close()
    assert not bus.connected
    assert "park before torque off failed" in caplog.text
    assert "torque off failed" in caplog.text


def test_errors_share_one_root(config: MotorRigConfig) -> None:
    with pytest.raises(MotorError):
        DynamixelBus(config, port="/dev/nonexistent-dxl").connect()

"""Every injected emulator fault, and the driver's recovery or its clear failure."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Any

import pytest

from daemon.motors.config import MotorRigConfig, load_rig_config
from daemon.motors.driver import DynamixelBus
from daemon.motors.errors import (
    MotorCommError,
    MotorHardwareError,
    MoveTimeoutError,
)
from daemon.motors.hardware_status import HardwareFault
from daemon.sim.dxl_emulator import EmulatorProcess
from daemon.sim.dxl_faults import Fault

TIME_SCALE = 100.0
YAW, PITCH = 2, 1


@pytest.fixture(scope="module")
def config() -> MotorRigConfig:
    # 25 ms latency margin: a reply timeout of ~55 ms, robust on a loaded 2-core machine.
    return load_rig_config().replace(move_timeout_s=1.0, latency_timer_ms=25.0)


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
    b = DynamixelBus(config, port=emu.port)
    b.connect()
    b.apply_settings()
    yield b
    emu.clear_faults()
    b.close()


@pytest.mark.parametrize(
    ("fault", "count", "kwargs"),
    [
        (Fault.NO_REPLY, 2, {}),
        (Fault.CORRUPT_CRC, 2, {}),
        (Fault.DROP_BYTES, 2, {"drop_bytes": 2}),
        (Fault.DELAY_REPLY, 1, {"delay_s": 0.08}),  # longer than the ~55 ms reply timeout
    ],
)
def test_comm_faults_within_the_budget_are_retried(
    bus: DynamixelBus,
    emu: EmulatorProcess,
    fault: Fault,
    count: int,
    kwargs: dict[str, Any],
) -> None:
    before = bus.counters.retries
    emu.inject(PITCH, fault, count=count, **kwargs)
    result = bus.move(1000, 2500)
    assert result.reached_tolerance
    assert emu.applied_faults()[PITCH][fault.value] == count
    assert bus.counters.retries - before >= count
    assert emu.positions() == {YAW: 1000, PITCH: 2500}


def test_short_delay_is_just_latency(bus: DynamixelBus, emu: EmulatorProcess) -> None:
    before = bus.counters.retries
    emu.inject(YAW, Fault.DELAY_REPLY, count=3, delay_s=0.005)
    assert bus.read_positions() is not None
    bus.read_positions()
    bus.read_positions()
    assert bus.counters.retries == before


def test_comm_fault_beyond_the_budget_raises(
    bus: DynamixelBus, emu: EmulatorProcess, config: MotorRigConfig
) -> None:
    emu.inject(YAW, Fault.NO_REPLY, count=config.comm_retries + 1)
    with pytest.raises(MotorCommError) as info:
        bus.read_positions()
    message = str(info.value)
    assert "yaw motor (ID 2" in message and emu.port in message
    assert f"after {config.comm_retries + 1} attempt(s)" in message
    assert "no status packet" in message.lower()
    assert bus.read_positions() is not None  # the bus is usable again


def test_reply_later_than_all_retries_fails_cleanly_and_the_bus_recovers(
    bus: DynamixelBus, emu: EmulatorProcess
) -> None:
    emu.inject(PITCH, Fault.DELAY_REPLY, count=1, delay_s=0.4)
    with pytest.raises(MotorCommError, match="after 4 attempt"):
        bus.read_positions()
    # The late replies still arrive while other reads run: none may pass as their data.
    for _ in range(20):
        assert bus.read_item("pitch", "Hardware Error Status") == 0
        assert bus.read_item("yaw", "ID") == YAW
    y, p = bus.read_positions()
    assert abs(y - emu.positions()[YAW]) <= 2 and abs(p - emu.positions()[PITCH]) <= 2


def test_corrupt_replies_beyond_the_budget_raise(
    bus: DynamixelBus, emu: EmulatorProcess, config: MotorRigConfig
) -> None:
    emu.inject(PITCH, Fault.CORRUPT_CRC, count=config.comm_retries + 1)
    with pytest.raises(MotorCommError, match="Incorrect status packet"):
        bus.read_item("pitch", "Present Temperature")


@pytest.mark.parametrize(
    ("fault", "bit"),
    [
        (Fault.OVERLOAD, HardwareFault.OVERLOAD),
        (Fault.OVERHEATING, HardwareFault.OVERHEATING),
        (Fault.ELECTRICAL_SHOCK, HardwareFault.ELECTRICAL_SHOCK),
        (Fault.INPUT_VOLTAGE, HardwareFault.INPUT_VOLTAGE),
        (Fault.MOTOR_ENCODER, HardwareFault.MOTOR_ENCODER),
    ],
)
def test_hardware_error_once_is_recovered_by_reboot_and_retry(
    bus: DynamixelBus,
    emu: EmulatorProcess,
    caplog: pytest.LogCaptureFixture,
    fault: Fault,
    bit: HardwareFault,
) -> None:
    emu.inject(YAW, fault, count=1, fraction=0.3)
    with caplog.at_level(logging.ERROR, logger="daemon.motors.driver"):
        result = bus.move(3500, 2048)
    assert result.reached_tolerance
    assert emu.positions()[YAW] == 3500
    assert emu.stats()["instructions"]["reboot"] == 1
    assert emu.read_item(YAW, "Hardware Error Status") == 0
    assert bus.verify_settings() == []  # RAM settings were re-applied after the reboot
    assert f"hardware error 0x{int(bit):02x}" in caplog.text
    assert "rebooting, re-applying settings and retrying the move once" in caplog.text


def test_hardware_error_twice_fails_with_decoded_faults(
    bus: DynamixelBus, emu: EmulatorProcess
) -> None:
    emu.inject(PITCH, Fault.OVERLOAD, count=2)
    with pytest.raises(MotorHardwareError) as info:
        bus.move(2048, 3000)
    err = info.value
    assert (err.motor_id, err.role, err.status) == (PITCH, "pitch", 0x20)
    assert err.faults == (HardwareFault.OVERLOAD,)
    assert "overload" in str(err) and "again after a reboot and one retry" in str(err)
    assert emu.stats()["instructions"]["reboot"] == 1  # one reboot, then fail


def test_hardware_error_already_latched_at_connect_is_rebooted(
    config: MotorRigConfig, emu: EmulatorProcess, caplog: pytest.LogCaptureFixture
) -> None:
    emu.inject(YAW, Fault.OVERHEATING, immediate=True)
    bus = DynamixelBus(config, port=emu.port)
    with caplog.at_level(logging.WARNING, logger="daemon.motors.driver"):
        bus.connect()
    try:
        assert "hardware error 0x04 at connect" in caplog.text
        assert emu.read_item(YAW, "Hardware Error Status") == 0
        bus.apply_settings()
        assert bus.move(1000, 2000).reached_tolerance
    finally:
        bus.close()


def test_hardware_error_that_survives_reboots_fails_connect(
    config: MotorRigConfig, emu: EmulatorProcess
) -> None:
    emu.inject(PITCH, Fault.MOTOR_ENCODER, immediate=True, persistent=True)
    bus = DynamixelBus(config, port=emu.port)
    with pytest.raises(MotorHardwareError) as info:
        bus.connect()
    assert info.value.faults == (HardwareFault.MOTOR_ENCODER,)
    assert info.value.role == "pitch" and "persists after a reboot" in str(info.value)
    assert emu.stats()["instructions"]["reboot"] == 1 + config.comm_retries
    assert not bus.connected


def test_stall_times_out_with_the_read_back_pose(
    bus: DynamixelBus, emu: EmulatorProcess
) -> None:
    emu.inject(YAW, Fault.STALL, fraction=0.5)
    start = emu.positions()[YAW]
    with pytest.raises(MoveTimeoutError) as info:
        bus.move(4000, 2048)
    result = info.value.result
    assert not result.reached_tolerance
    assert abs(result.yaw_ticks - (start + (4000 - start) // 2)) <= 3
    assert result.duration_s >= bus.config.move_timeout_s
    assert "did not settle within 20 ticks" in str(info.value)


def test_stall_with_return_policy_gives_a_result(
    config: MotorRigConfig, emu: EmulatorProcess
) -> None:
    cfg = config.replace(move_timeout_policy="return", move_timeout_s=0.4)
    with DynamixelBus(cfg, port=emu.port) as bus:
        bus.apply_settings()
        emu.inject(PITCH, Fault.STALL, fraction=0.25)
        result = bus.move(2048, 3000)
        assert not result.reached_tolerance
        assert abs(result.pitch_ticks - (2048 + (3000 - 2048) // 4)) <= 3
        assert bus.move(2048, 3000).reached_tolerance  # the next move is clean

"""The emulator process, driven by raw dynamixel-sdk calls over its pseudo-terminal."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator
from multiprocessing.connection import Connection
from typing import Any

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)

from daemon.motors.control_table import load_control_table
from daemon.motors.hardware_status import ALERT_BIT, StatusError
from daemon.motors.port import WaitingPortHandler
from daemon.sim import dxl_emulator
from daemon.sim.dxl_emulator import EmulatorError, EmulatorProcess
from daemon.sim.dxl_faults import Fault
from daemon.sim.dxl_motor import VirtualMotorSpec

T = load_control_table("XL430-W250")
A = {name: T.item(name).address for name in (
    "Model Number", "Firmware Version", "Baud Rate", "Homing Offset", "Moving Threshold",
    "Max Position Limit", "Min Position Limit", "Torque Enable", "Hardware Error Status",
    "Profile Velocity", "Goal Position", "Present Position", "Moving", "Present Temperature",
    "Status Return Level", "Indirect Address 1", "Indirect Data 1", "Operating Mode",
)}  # fmt: skip


@pytest.fixture(scope="module")
def emulator() -> Iterator[EmulatorProcess]:
    motors = [VirtualMotorSpec(2, position_ticks=1000), VirtualMotorSpec(1, position_ticks=3000)]
    with EmulatorProcess(motors=motors, time_scale=200.0) as emu:
        yield emu


@pytest.fixture
def emu(emulator: EmulatorProcess) -> EmulatorProcess:
    emulator.reset()
    return emulator


@pytest.fixture
def sdk(emu: EmulatorProcess) -> Iterator[tuple[WaitingPortHandler, PacketHandler]]:
    port = WaitingPortHandler(emu.port, latency_timer_ms=25)
    assert port.setBaudRate(57600)
    yield port, PacketHandler(2.0)
    port.closePort()


def test_ping_reports_model_and_firmware(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    model, comm, error = ph.ping(port, 2)
    assert (model, comm, error) == (1060, COMM_SUCCESS, 0)
    _, comm, _ = ph.ping(port, 9)
    assert comm == COMM_RX_TIMEOUT
    fw, comm, _ = ph.read1ByteTxRx(port, 1, A["Firmware Version"])
    assert (fw, comm) == (46, COMM_SUCCESS)


def test_broadcast_ping_lists_both_motors(emu: EmulatorProcess) -> None:
    port = WaitingPortHandler(emu.port, latency_timer_ms=10)
    assert port.setBaudRate(1_000_000)
    ph = PacketHandler(2.0)
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT  # nobody listens at 1 Mbps
    assert port.setBaudRate(57600)
    found, comm = ph.broadcastPing(port)
    port.closePort()
    assert comm == COMM_SUCCESS
    assert found == {1: [1060, 46], 2: [1060, 46]}


def test_status_errors(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    # out-of-range value -> data range error; nothing written
    comm, error = ph.write4ByteTxRx(port, 2, A["Max Position Limit"], 5000)
    assert (comm, error) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    assert ph.read4ByteTxRx(port, 2, A["Max Position Limit"])[0] == 4095
    # value not in the allowed set
    comm, error = ph.write1ByteTxRx(port, 2, A["Operating Mode"], 2)
    assert error == StatusError.DATA_RANGE
    # read-only item, undefined address, partial item -> access / data length errors
    assert ph.write2ByteTxRx(port, 2, A["Model Number"], 1)[1] == StatusError.ACCESS
    assert ph.write1ByteTxRx(port, 2, 14, 1)[1] == StatusError.ACCESS
    assert ph.read1ByteTxRx(port, 2, 14)[2] == StatusError.ACCESS
    assert ph.write2ByteTxRx(port, 2, A["Goal Position"], 100)[1] == StatusError.DATA_LENGTH
    # EEPROM with torque on -> access error
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    comm, error = ph.write4ByteTxRx(port, 2, A["Min Position Limit"], 10)
    assert error == StatusError.ACCESS
    # goal outside the position limits -> data limit error
    assert ph.write4ByteTxRx(port, 2, A["Goal Position"], 4096)[1] == StatusError.DATA_LIMIT
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 0) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, A["Max Position Limit"], 3000) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, A["Goal Position"], 3001)[1] == StatusError.DATA_LIMIT
    # unknown instruction -> instruction error
    tx = [0] * 10
    tx[4], tx[5], tx[6], tx[7] = 2, 3, 0, 0x7E
    _, comm, error = ph.txRxPacket(port, tx)
    assert (comm, error) == (COMM_SUCCESS, StatusError.INSTRUCTION)


def test_replies_are_byte_stuffed(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    # Homing Offset -3 = FD FF FF FF, Moving Threshold 253 = FD: the block holds FF FF FD.
    assert ph.write4ByteTxRx(port, 1, A["Homing Offset"], (1 << 32) - 3) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, A["Moving Threshold"], 253) == (COMM_SUCCESS, 0)
    data, comm, error = ph.readTxRx(port, 1, A["Homing Offset"], 8)
    assert (comm, error) == (COMM_SUCCESS, 0)
    assert bytes(data) == bytes.fromhex("FDFFFFFF FD000000".replace(" ", ""))


def test_sync_write_moves_both_and_sync_read_sees_it(
    emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]
) -> None:
    port, ph = sdk
    # a slow profile (1 unit = 0.229 rpm: the 1000-tick move lasts about 0.3 s at the
    # emulator's 200x), so that the read after the write sees the motion even on a
    # loaded machine (at 100 units it lasted about 3 ms)
    for motor_id in (1, 2):
        assert ph.write4ByteTxRx(port, motor_id, A["Profile Velocity"], 1) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, motor_id, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    writer = GroupSyncWrite(port, ph, A["Goal Position"], 4)
    writer.addParam(2, list((2000).to_bytes(4, "little")))
    writer.addParam(1, list((2500).to_bytes(4, "little")))
    assert writer.txPacket() == COMM_SUCCESS
    reader = GroupSyncRead(port, ph, A["Moving"], 14)
    reader.addParam(2)
    reader.addParam(1)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert reader.getData(2, A["Moving"], 1) == 1
    deadline = time.monotonic() + 3.0
    while reader.getData(2, A["Moving"], 1) or reader.getData(1, A["Moving"], 1):
        assert time.monotonic() < deadline
        time.sleep(0.01)
        assert reader.txRxPacket() == COMM_SUCCESS
    assert abs(reader.getData(2, A["Present Position"], 4) - 2000) <= 2
    assert abs(reader.getData(1, A["Present Position"], 4) - 2500) <= 2
    assert emu.positions() == {2: 2000, 1: 2500}
    for motor_id in (1, 2):  # the module's emulator is shared: the usual profile back
        assert ph.write4ByteTxRx(port, motor_id, A["Profile Velocity"], 100) == (COMM_SUCCESS, 0)


def test_bulk_read(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    bulk = GroupBulkRead(port, ph)
    assert bulk.addParam(2, A["Present Position"], 4)
    assert bulk.addParam(1, A["Present Temperature"], 1)
    assert bulk.txRxPacket() == COMM_SUCCESS
    assert abs(bulk.getData(2, A["Present Position"], 4) - 1000) <= 2
    assert 20 <= bulk.getData(1, A["Present Temperature"], 1) <= 40


def test_indirect_address_maps_an_item(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    base = A["Indirect Address 1"]
    for i in range(4):
        assert ph.write2ByteTxRx(port, 2, base + 2 * i, A["Present Position"] + i)[1] == 0
    value, comm, _ = ph.read4ByteTxRx(port, 2, A["Indirect Data 1"])
    assert comm == COMM_SUCCESS and abs(value - 1000) <= 2


def test_reboot_keeps_eeprom_and_resets_ram(
    emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]
) -> None:
    port, ph = sdk
    assert ph.write4ByteTxRx(port, 2, A["Max Position Limit"], 3500) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, A["Profile Velocity"], 77) == (COMM_SUCCESS, 0)
    assert ph.reboot(port, 2) == (COMM_SUCCESS, 0)
    assert ph.ping(port, 2)[1] != COMM_SUCCESS  # still booting
    time.sleep(0.08)
    assert ph.read4ByteTxRx(port, 2, A["Max Position Limit"])[:2] == (3500, COMM_SUCCESS)
    assert ph.read4ByteTxRx(port, 2, A["Profile Velocity"])[:2] == (0, COMM_SUCCESS)


def test_factory_reset(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    assert ph.write4ByteTxRx(port, 1, A["Min Position Limit"], 100) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    assert ph.factoryReset(port, 1, 0x02)[1] == StatusError.ACCESS  # torque on
    assert ph.write1ByteTxRx(port, 1, A["Torque Enable"], 0) == (COMM_SUCCESS, 0)
    assert ph.factoryReset(port, 1, 0x02) == (COMM_SUCCESS, 0)
    time.sleep(0.08)
    assert ph.read4ByteTxRx(port, 1, A["Min Position Limit"])[:2] == (0, COMM_SUCCESS)
    assert ph.ping(port, 1)[1] == COMM_SUCCESS  # ID and baud kept with option 0x02


def test_status_return_level(sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 2, A["Status Return Level"], 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 0)[0] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 2, A["Torque Enable"])[1] == COMM_SUCCESS


def test_injected_faults_on_the_wire(
    emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]
) -> None:
    port, ph = sdk
    emu.inject(2, Fault.NO_REPLY, count=2)
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    emu.inject(2, Fault.CORRUPT_CRC)
    assert ph.ping(port, 2)[1] != COMM_SUCCESS
    emu.inject(2, Fault.DROP_BYTES, drop_bytes=4)
    assert ph.ping(port, 2)[1] != COMM_SUCCESS
    emu.inject(2, Fault.DELAY_REPLY, delay_s=0.01)
    t0 = time.monotonic()
    assert ph.ping(port, 2)[1] == COMM_SUCCESS
    assert time.monotonic() - t0 >= 0.01
    assert emu.pending_faults() == {2: [], 1: []}
    assert emu.applied_faults()[2] == {
        "no_reply": 2, "corrupt_crc": 1, "drop_bytes": 1, "delay_reply": 1,
    }  # fmt: skip


def test_hardware_fault_sets_alert_and_torque_off_until_reboot(
    emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]
) -> None:
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 1, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    emu.inject(1, Fault.OVERHEATING, immediate=True)
    status, comm, error = ph.read1ByteTxRx(port, 1, A["Hardware Error Status"])
    assert comm == COMM_SUCCESS and error & ALERT_BIT and status == 0x04
    assert ph.read1ByteTxRx(port, 1, A["Torque Enable"])[0] == 0
    assert ph.read1ByteTxRx(port, 1, A["Present Temperature"])[0] > 72
    ph.write1ByteTxRx(port, 1, A["Torque Enable"], 1)
    assert ph.read1ByteTxRx(port, 1, A["Torque Enable"])[0] == 0  # refuses until reboot
    assert ph.reboot(port, 1)[0] == COMM_SUCCESS
    time.sleep(0.08)
    status, comm, error = ph.read1ByteTxRx(port, 1, A["Hardware Error Status"])
    assert (status, comm, error) == (0, COMM_SUCCESS, 0)


def test_stall_never_reaches_the_goal(
    emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]
) -> None:
    port, ph = sdk
    emu.inject(2, Fault.STALL, fraction=0.5)
    assert ph.write4ByteTxRx(port, 2, A["Profile Velocity"], 200) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, A["Goal Position"], 2000) == (COMM_SUCCESS, 0)
    time.sleep(0.1)  # 20 s simulated: far longer than the move
    assert emu.positions()[2] == 1500


def test_control_errors_are_reported(emu: EmulatorProcess) -> None:
    with pytest.raises(EmulatorError, match="no emulated motor with ID 9"):
        emu.read_item(9, "ID")
    with pytest.raises(ValueError, match="count"):
        emu.inject(2, Fault.NO_REPLY, count=0)
    assert emu.read_item(2, "ID") == 2  # still serving


def test_time_based_profile_and_homing_offset(
    emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]
) -> None:
    port, ph = sdk
    drive_mode = T.item("Drive Mode").address
    assert ph.write1ByteTxRx(port, 2, drive_mode, 4) == (COMM_SUCCESS, 0)  # time-based
    assert ph.write4ByteTxRx(port, 2, A["Homing Offset"], 100) == (COMM_SUCCESS, 0)
    present, comm, _ = ph.read4ByteTxRx(port, 2, A["Present Position"])
    assert comm == COMM_SUCCESS and abs(present - 1100) <= 2  # physical 1000 + offset
    assert ph.write4ByteTxRx(port, 2, A["Profile Velocity"], 4000) == (COMM_SUCCESS, 0)  # ms
    assert ph.write4ByteTxRx(port, 2, T.item("Profile Acceleration").address, 1000)[1] == 0
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    t0 = time.monotonic()
    assert ph.write4ByteTxRx(port, 2, A["Goal Position"], 3100) == (COMM_SUCCESS, 0)
    while ph.read1ByteTxRx(port, 2, A["Moving"])[0]:
        time.sleep(0.002)
    simulated_s = (time.monotonic() - t0) * emu.time_scale
    assert 4.0 <= simulated_s <= 4.0 + 0.05 * emu.time_scale  # 4000 ms total move time
    assert emu.positions()[2] == 3100
    moving_status, _, _ = ph.read1ByteTxRx(port, 2, A["Moving"] + 1)
    assert moving_status & 0x01  # in position
    assert moving_status >> 4 == 3  # trapezoidal profile


def test_child_has_its_own_session_and_ignores_sigint(emu: EmulatorProcess) -> None:
    # Ctrl-C goes to the terminal's foreground process group; the daemon must stop the
    # emulator itself, after its own clean shutdown.
    assert emu.pid is not None
    assert os.getsid(emu.pid) != os.getsid(0)
    os.kill(emu.pid, signal.SIGINT)
    time.sleep(0.2)
    assert emu.read_item(2, "ID") == 2  # still serving


def test_child_is_killed_when_start_up_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    started: list[subprocess.Popen[bytes]] = []
    real_popen = subprocess.Popen

    def popen(*args: Any, **kwargs: Any) -> subprocess.Popen[bytes]:
        proc = real_popen(*args, **kwargs)
        started.append(proc)
        return proc

    def send(self: Connection, obj: object) -> None:
        raise RuntimeError("cannot send the spec")

    monkeypatch.setattr(dxl_emulator.subprocess, "Popen", popen)
    monkeypatch.setattr(Connection, "send", send)
    with pytest.raises(RuntimeError, match="cannot send the spec"):
        EmulatorProcess(motors=[VirtualMotorSpec(1)])
    assert len(started) == 1
    assert started[0].poll() is not None  # not left running


# ------------------------------------------------------------------ CLEAR, broadcast reset (19.12)
def _clear_packet(motor_id: int, params: bytes) -> list[int]:
    tx = [0] * (10 + len(params))
    tx[4], tx[5], tx[6], tx[7] = motor_id, 3 + len(params), 0, 0x10
    tx[8:8 + len(params)] = list(params)
    return tx


def _wait_stopped(ph: PacketHandler, port: WaitingPortHandler, motor_id: int) -> None:
    deadline = time.monotonic() + 5.0
    while ph.read1ByteTxRx(port, motor_id, A["Moving"])[0]:
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_clear_resets_multi_turn_position_within_one_turn(
        emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 2, A["Operating Mode"], 4) == (COMM_SUCCESS, 0)  # multi-turn
    assert ph.write1ByteTxRx(port, 2, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 2, A["Goal Position"], 10_000) == (COMM_SUCCESS, 0)
    _wait_stopped(ph, port, 2)
    assert abs(emu.positions()[2] - 10_000) <= 1
    # the SDK's own CLEAR (P1 0x01 + the fixed 44 58 4C 22)
    assert ph.clearMultiTurn(port, 2) == (COMM_SUCCESS, 0)
    assert emu.positions()[2] == 10_000 % 4096  # 1808: the revolutions are dropped
    goal, comm, _ = ph.read4ByteTxRx(port, 2, A["Goal Position"])
    assert (goal, comm) == (10_000 % 4096, COMM_SUCCESS)  # shifted too: it stays at rest
    time.sleep(0.05)
    assert emu.positions()[2] == 1808
    assert emu.stats()["instructions"]["clear"] == 1


def test_clear_while_moving_is_result_fail_and_changes_nothing(
        emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    emu.set_time_scale(1.0)  # a move that lasts while we send CLEAR
    try:
        assert ph.write1ByteTxRx(port, 1, A["Operating Mode"], 4) == (COMM_SUCCESS, 0)
        assert ph.write4ByteTxRx(port, 1, A["Profile Velocity"], 50) == (COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 1, A["Torque Enable"], 1) == (COMM_SUCCESS, 0)
        assert ph.write4ByteTxRx(port, 1, A["Goal Position"], 9000) == (COMM_SUCCESS, 0)
        time.sleep(0.1)
        before = emu.positions()[1]
        comm, error = ph.clearMultiTurn(port, 1)
        assert (comm, error) == (COMM_SUCCESS, StatusError.RESULT_FAIL)
        assert ph.read4ByteTxRx(port, 1, A["Goal Position"])[0] == 9000
        assert emu.positions()[1] >= before  # still on its way, revolutions kept
    finally:
        emu.set_time_scale(200.0)


def test_clear_with_reserved_or_malformed_parameters_is_refused(
        sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    key = bytes([0x44, 0x58, 0x4C, 0x22])
    cases = [
        (bytes([0x02]) + key, StatusError.DATA_RANGE),  # reserved P1
        (bytes([0x01, 0x44, 0x58, 0x4C, 0x23]), StatusError.DATA_RANGE),  # wrong fixed bytes
        (bytes([0x01]), StatusError.DATA_LENGTH),
    ]
    for params, expected in cases:
        _, comm, error = ph.txRxPacket(port, _clear_packet(2, params))
        assert (comm, error) == (COMM_SUCCESS, expected), params.hex()
    assert ph.clearMultiTurn(port, 2) == (COMM_SUCCESS, 0)  # position mode, stopped: fine


def test_broadcast_factory_reset_all_is_refused_but_other_options_run(
        emu: EmulatorProcess, sdk: tuple[WaitingPortHandler, PacketHandler]) -> None:
    port, ph = sdk
    for motor_id in (1, 2):
        assert ph.write4ByteTxRx(port, motor_id, A["Max Position Limit"], 3333)[1] == 0
    assert ph.factoryReset(port, 0xFE, 0xFF)[0] == COMM_SUCCESS  # broadcast: no status
    time.sleep(0.08)
    for motor_id in (1, 2):  # nothing happened: both keep their IDs and settings
        assert ph.ping(port, motor_id)[1] == COMM_SUCCESS
        assert ph.read4ByteTxRx(port, motor_id, A["Max Position Limit"])[0] == 3333
    assert emu.stats()["refused_broadcast_resets"] == 2
    # "all but ID and baud rate" by broadcast is executed by every motor
    assert ph.factoryReset(port, 0xFE, 0x02)[0] == COMM_SUCCESS
    time.sleep(0.08)
    for motor_id in (1, 2):
        assert ph.read4ByteTxRx(port, motor_id, A["Max Position Limit"])[:2] == (4095,
                                                                                   COMM_SUCCESS)
    # addressed to one motor, 0xFF still resets everything (the ID to 1)
    assert ph.factoryReset(port, 2, 0xFF) == (COMM_SUCCESS, 0)
    time.sleep(0.08)
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT


def test_firmware_before_42_knows_neither_clear_nor_the_reset_guard() -> None:
    motors = [VirtualMotorSpec(2, firmware_version=41), VirtualMotorSpec(1, firmware_version=41)]
    with EmulatorProcess(motors=motors, time_scale=200.0) as old:
        port = WaitingPortHandler(old.port, latency_timer_ms=25)
        assert port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        try:
            assert ph.clearMultiTurn(port, 2) == (COMM_SUCCESS, StatusError.INSTRUCTION)
            assert ph.factoryReset(port, 0xFE, 0xFF)[0] == COMM_SUCCESS
            time.sleep(0.08)
            assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT  # both are ID 1 now
            assert old.stats()["refused_broadcast_resets"] == 0
        finally:
            port.closePort()


@pytest.mark.parametrize("scale", [float("nan"), float("inf"), 0.0, -1.0, 1e9])
def test_time_scale_must_be_a_finite_positive_factor(scale: float) -> None:
    from daemon.errors import ConfigError
    from daemon.motors.config import load_rig_config
    from daemon.sim.rig import SimRig
    from recordings.rig import RigGeometry

    with pytest.raises(ValueError, match="time_scale"):
        dxl_emulator.EmulatorSpec((VirtualMotorSpec(1),), time_scale=scale)
    with pytest.raises(ConfigError, match=r"--sim-speed = .* is outside"):
        SimRig(load_rig_config(), None, RigGeometry(), "bunny", sim_speed=scale)  # type: ignore[arg-type]


def test_child_ends_quietly_when_its_owner_is_gone() -> None:
    """A SIGKILLed daemon leaves its emulator child: no traceback, a clean exit."""
    import socket
    import sys

    parent, child = socket.socketpair()
    proc = subprocess.Popen(
        [sys.executable, "-m", "daemon.sim.dxl_emulator", "--control-fd", str(child.fileno())],
        pass_fds=(child.fileno(),), stderr=subprocess.PIPE, text=True)
    child.close()
    conn = Connection(parent.detach())
    conn.send(dxl_emulator.EmulatorSpec((VirtualMotorSpec(1),)))
    conn.close()  # the owner dies before the emulator reports ready
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "Traceback" not in err, err

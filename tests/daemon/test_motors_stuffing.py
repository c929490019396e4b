"""Issue 19.13: Protocol 2.0 byte stuffing in both directions, driver against emulator.

dynamixel-sdk 4.1.0 sends unstuffed packets and de-stuffs replies wrongly; the driver's
:class:`StuffingPacketHandler` must be right for any value. Each test shows the SDK fault
next to the driver's behaviour, so a fixed SDK release would be noticed.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from dynamixel_sdk import (
    COMM_SUCCESS,
    PacketHandler,
    Protocol2PacketHandler,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.motors.bus_io import BusIO
from daemon.motors.control_table import load_control_table
from daemon.motors.packet import StuffingPacketHandler, stuff, unstuff
from daemon.motors.port import WaitingPortHandler
from daemon.sim import dxl_packets
from daemon.sim.dxl_emulator import EmulatorProcess
from daemon.sim.dxl_motor import VirtualMotorSpec

XL = load_control_table("XL430-W250")
HOMING = XL.item("Homing Offset")  # address 20, 4 bytes, signed, +-1044479
THRESHOLD = XL.item("Moving Threshold")  # address 24, 4 bytes
#: A Homing Offset whose bytes are FF FF FD FF: its WRITE must be stuffed.
HEADER_LIKE = -131073
assert HOMING.encode(HEADER_LIKE) == bytes.fromhex("fffffdff")

FF_FD = st.lists(st.sampled_from([0x00, 0x01, 0xFD, 0xFF]), max_size=24)


class RecordingPort(WaitingPortHandler):
    """WaitingPortHandler that keeps every packet written (the bytes on the wire)."""

    def __init__(self, port_name: str) -> None:
        super().__init__(port_name, latency_timer_ms=25)
        self.sent: list[bytes] = []

    def writePort(self, packet: Any) -> int:
        self.sent.append(bytes(packet))
        return int(super().writePort(packet))


@pytest.fixture(scope="module")
def emulator() -> Iterator[EmulatorProcess]:
    motors = [VirtualMotorSpec(2), VirtualMotorSpec(1), VirtualMotorSpec(3, model="XM430-W350")]
    with EmulatorProcess(motors=motors, time_scale=50.0, noise_ticks=0) as emu:
        yield emu


@pytest.fixture
def emu(emulator: EmulatorProcess) -> EmulatorProcess:
    emulator.reset()
    return emulator


@pytest.fixture
def port(emu: EmulatorProcess) -> Iterator[RecordingPort]:
    p = RecordingPort(emu.port)
    assert p.setBaudRate(57600)
    yield p
    p.closePort()


def body_of(packet: bytes) -> bytes:
    """Instruction/status byte onwards, without the CRC."""
    return packet[7:-2]


# ------------------------------------------------------------------ the algorithm
@settings(max_examples=300, deadline=None)
@given(FF_FD)
def test_stuffing_round_trips_and_agrees_with_the_emulator(data: list[int]) -> None:
    body = [0x03, *data]
    stuffed = stuff(body)
    assert unstuff(stuffed) == body
    assert bytes(stuffed) == dxl_packets.stuff(bytes(body))  # two implementations agree
    assert dxl_packets.is_stuffed(bytes(stuffed))
    # after stuffing, every FF FF FD is followed by FD: no header inside the packet
    raw = bytes(stuffed)
    i = raw.find(b"\xff\xff\xfd")
    while i >= 0:
        assert raw[i + 3 : i + 4] == b"\xfd"
        i = raw.find(b"\xff\xff\xfd", i + 4)


@settings(max_examples=300, deadline=None)
@given(FF_FD)
def test_received_packets_are_destuffed_for_any_data(data: list[int]) -> None:
    packet = list(dxl_packets.build_status(1, 0, bytes(data)))  # stuffed, CRC over it
    decoded = StuffingPacketHandler.decode(packet)
    length = decoded[5] | decoded[6] << 8
    assert length == len(data) + 4
    assert bytes(decoded[9 : 9 + len(data)]) == bytes(data)


def test_the_sdk_faults_that_the_handler_fixes() -> None:
    sdk = Protocol2PacketHandler()
    # 1. txPacket's stuffing is thrown away: the SDK's packet is the unstuffed one
    tx = [0] * 16
    tx[4], tx[5], tx[6], tx[7] = 2, 9, 0, 0x03
    tx[8:14] = [HOMING.address, 0, *HOMING.encode(HEADER_LIKE)]
    before = list(tx)
    sdk.addStuffing(tx)
    assert tx == before  # the caller's packet is unchanged: LENGTH 9, no stuffing byte
    wire = StuffingPacketHandler().encode(tx)
    assert wire[5] | wire[6] << 8 == 10  # one stuffing byte more
    assert bytes(wire[7:-2]) == bytes([0x03, 20, 0, 0xFF, 0xFF, 0xFD, 0xFD, 0xFF])
    crc = Protocol2PacketHandler().updateCRC(0, wire, len(wire) - 2)
    assert wire[-2:] == [crc & 0xFF, crc >> 8]  # CRC over the stuffed packet
    # 2. removeStuffing drops a genuine FD after an earlier stuffing byte
    data = bytes.fromhex("fffffd0101fd00fffdfd01")
    packet = list(dxl_packets.build_status(1, 0, data))
    bad = sdk.removeStuffing(list(packet))
    assert bytes(bad[9 : 9 + len(data)]) != data
    good = StuffingPacketHandler.decode(packet)
    assert bytes(good[9 : 9 + len(data)]) == data


# ------------------------------------------------------------------ driver -> emulator
def test_a_write_whose_value_looks_like_a_header_goes_out_stuffed(
        emu: EmulatorProcess, port: RecordingPort) -> None:
    io = BusIO(port, retries=0, backoff_s=0.0)
    io.write(2, HOMING, HEADER_LIKE)
    wire = port.sent[-1]
    assert body_of(wire) == bytes([0x03, 20, 0, 0xFF, 0xFF, 0xFD, 0xFD, 0xFF])
    assert wire[5] | wire[6] << 8 == len(body_of(wire)) + 2
    assert emu.read_item(2, "Homing Offset") == HEADER_LIKE
    assert io.read(2, HOMING) == HEADER_LIKE
    assert emu.stats()["unstuffed_rx_packets"] == 0
    # the raw SDK sends the same WRITE unstuffed (the emulator counts the violation)
    sdk = PacketHandler(2.0)
    assert sdk.write4ByteTxRx(port, 1, HOMING.address, HEADER_LIKE & 0xFFFFFFFF) == (
        COMM_SUCCESS, 0)
    assert body_of(port.sent[-1]) == bytes([0x03, 20, 0, 0xFF, 0xFF, 0xFD, 0xFF])
    assert emu.stats()["unstuffed_rx_packets"] == 1


def test_sync_write_of_header_like_values_reaches_both_motors(
        emu: EmulatorProcess, port: RecordingPort) -> None:
    io = BusIO(port, retries=0, backoff_s=0.0)
    io.sync_write(HOMING, {2: HEADER_LIKE, 1: HEADER_LIKE - 256})
    assert dxl_packets.is_stuffed(body_of(port.sent[-1]))
    # (no status packet: a READ on the same line is served after the SYNC WRITE)
    assert io.read(2, HOMING) == HEADER_LIKE and io.read(1, HOMING) == HEADER_LIKE - 256
    assert emu.read_item(2, "Homing Offset") == HEADER_LIKE
    assert emu.stats()["unstuffed_rx_packets"] == 0


def test_data_holding_ff_ff_fd_fd_arrives_intact_only_when_stuffed(
        emu: EmulatorProcess, port: RecordingPort) -> None:
    """XM430 Goal PWM -1 (FF FF) then Goal Current -515 (FD FD): FF FF FD FD in the body."""
    xm = load_control_table("XM430-W350")
    pwm, current = xm.item("Goal PWM"), xm.item("Goal Current")
    block = list(pwm.encode(-1) + current.encode(-515))
    assert bytes(block) == bytes.fromhex("fffffdfd")
    ours = StuffingPacketHandler()
    assert ours.writeTxRx(port, 3, pwm.address, 4, block) == (COMM_SUCCESS, 0)
    assert (emu.read_item(3, "Goal PWM"), emu.read_item(3, "Goal Current")) == (-1, -515)
    emu.write_item(3, "Goal Current", 0)
    # unstuffed, the receiver removes a 0xFD it takes for stuffing: the block is cut short
    comm, error = PacketHandler(2.0).writeTxRx(port, 3, pwm.address, 4, block)
    assert comm == COMM_SUCCESS and error != 0  # data length error
    assert emu.read_item(3, "Goal Current") == 0


# ------------------------------------------------------------------ emulator -> driver
@pytest.fixture
def header_like_block(emu: EmulatorProcess) -> bytes:
    """Homing Offset FF FF FD FF and Moving Threshold FD FD 00 00 on both XL430s, set
    behind the protocol's back: the 8 bytes at 20 hold FF FF FD and a later FF FD FD."""
    for motor_id in (1, 2):
        emu.write_item(motor_id, "Homing Offset", HEADER_LIKE)
        emu.write_item(motor_id, "Moving Threshold", 0xFDFD)
    return HOMING.encode(HEADER_LIKE) + THRESHOLD.encode(0xFDFD)


def test_replies_holding_header_like_data_are_read_back_exactly(
        port: RecordingPort, header_like_block: bytes) -> None:
    io = BusIO(port, retries=0, backoff_s=0.0)
    assert io.read_block(2, HOMING.address, 8) == header_like_block
    assert io.sync_read(HOMING.address, 8, [2, 1]) == {2: header_like_block,
                                                       1: header_like_block}
    # the raw SDK's de-stuffing loses a byte of the same reply
    data, comm, error = PacketHandler(2.0).readTxRx(port, 2, HOMING.address, 8)
    assert (comm, error) == (COMM_SUCCESS, 0)
    assert bytes(data) != header_like_block


class LoopbackPort:
    """Just enough of a PortHandler to feed rxPacket a byte string."""

    def __init__(self, data: bytes) -> None:
        self.data = bytearray(data)
        self.is_using = True
        self.packet_timeout = 100.0

    def readPort(self, length: int) -> list[int]:
        out, self.data = self.data[:length], self.data[length:]
        return list(out)

    def isPacketTimeout(self) -> bool:
        return not self.data


def test_the_fast_read_path_is_destuffed_too() -> None:
    """A FAST SYNC READ reply comes from the broadcast ID as one packet; the SDK skips
    de-stuffing on that path, the handler does not."""
    params = bytes.fromhex("0001" "fffffdff" "aabb" "0002" "fdfd0000" "ccdd")
    packet = dxl_packets.build_status(dxl_packets.BROADCAST_ID, 0, params)
    rx, comm = StuffingPacketHandler().rxPacket(LoopbackPort(packet), True)
    assert comm == COMM_SUCCESS
    assert bytes(rx[9:-2]) == params
    sdk_rx, sdk_comm = Protocol2PacketHandler().rxPacket(LoopbackPort(packet), True)
    assert sdk_comm == COMM_SUCCESS and bytes(sdk_rx[9:-2]) != params  # stuffing left in
    # a normal reply never comes from the broadcast ID
    _, comm = StuffingPacketHandler().rxPacket(LoopbackPort(packet), False)
    assert comm != COMM_SUCCESS


def test_bus_io_clear_maps_result_fail_to_a_typed_error(
        emu: EmulatorProcess, port: RecordingPort) -> None:
    from daemon.motors.errors import MotorCommandError
    from daemon.motors.hardware_status import StatusError

    io = BusIO(port, retries=0, backoff_s=0.0)
    io.clear_multi_turn(2)  # stopped: done
    emu.set_time_scale(1.0)
    try:
        io.write(2, XL.item("Profile Velocity"), 30)
        io.write(2, XL.item("Torque Enable"), 1)
        io.write(2, XL.item("Goal Position"), 4000)
        with pytest.raises(MotorCommandError, match=r"refused CLEAR multi-turn: result fail") \
                as info:
            io.clear_multi_turn(2)
        assert info.value.error_code == StatusError.RESULT_FAIL and info.value.motor_id == 2
    finally:
        emu.set_time_scale(50.0)

"""Emulator-side packets, checked against dynamixel-sdk's own packet code."""

from __future__ import annotations

from typing import Any

from dynamixel_sdk import COMM_SUCCESS, Protocol2PacketHandler

from daemon.sim.dxl_packets import (
    CorruptInstruction,
    Framer,
    Instruction,
    build_packet,
    build_status,
    crc16,
    stuff,
    unstuff,
)

SDK = Protocol2PacketHandler()


class BytesPort:
    """Just enough of a PortHandler for the SDK's rxPacket/txPacket."""

    def __init__(self, data: bytes = b"") -> None:
        self.data = bytearray(data)
        self.written = b""
        self.is_using = False

    def readPort(self, length: int) -> bytes:
        out, self.data = bytes(self.data[:length]), self.data[length:]
        return out

    def writePort(self, packet: Any) -> int:
        self.written = bytes(packet)
        return len(packet)

    def clearPort(self) -> None:
        pass

    def isPacketTimeout(self) -> bool:
        return True


def test_crc_of_the_manual_ping_example() -> None:
    # e-Manual Protocol 2.0 example: PING ID 1 = FF FF FD 00 01 03 00 01 19 4E
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19
    assert build_packet(1, b"\x01") == bytes.fromhex("FFFFFD000103000119 4E".replace(" ", ""))


def test_stuffing_round_trip() -> None:
    payload = bytes.fromhex("55 00 FF FF FD 01 FF FF FD FD".replace(" ", ""))
    stuffed = stuff(payload)
    assert stuffed == bytes.fromhex("55 00 FF FF FD FD 01 FF FF FD FD FD".replace(" ", ""))
    assert unstuff(stuffed) == payload


def test_sdk_receives_a_stuffed_status_packet() -> None:
    params = bytes([0xFD, 0xFF, 0xFF, 0xFD, 0x00])  # contains FF FF FD: must be stuffed
    packet = build_status(7, 0x00, params)
    assert len(packet) == 11 + len(params) + 1  # one stuffing byte
    rx, result = SDK.rxPacket(BytesPort(packet), False)
    assert result == COMM_SUCCESS
    assert rx[4] == 7 and rx[8] == 0
    assert bytes(rx[9 : 9 + len(params)]) == params


def test_framer_reads_what_the_sdk_sends_even_split_and_with_garbage() -> None:
    port = BytesPort()
    # A WRITE whose data holds FF FF FD: the SDK sends it unstuffed (length field too).
    tx = [0] * 16
    tx[4], tx[5], tx[6], tx[7] = 3, 9, 0, 0x03
    tx[8:14] = [0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00]
    assert SDK.txPacket(port, tx) == COMM_SUCCESS
    sent = port.written
    framer = Framer()
    frames = framer.feed(b"\x00\x17" + sent[:5], now=0.0)
    assert frames == []
    frames = framer.feed(sent[5:], now=0.001)
    assert frames == [Instruction(3, 0x03, bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00]))]


def test_framer_flags_bad_crc_and_drops_stale_partial_packets() -> None:
    framer = Framer(frame_timeout_s=0.05)
    good = build_packet(1, b"\x01")
    bad = good[:-1] + bytes([good[-1] ^ 1])
    assert framer.feed(bad, now=0.0) == [CorruptInstruction(1, 0x01)]
    framer.feed(good[:6], now=1.0)  # then the sender gives up
    assert framer.feed(good, now=2.0) == [Instruction(1, 0x01, b"")]
    assert framer.discarded_bytes >= 6

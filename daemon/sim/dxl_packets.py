"""Protocol 2.0 packets on the emulator side: framing, byte stuffing, status packets.

The CRC is dynamixel-sdk's own routine (``Protocol2PacketHandler.updateCRC``).

Incoming packets follow the Protocol 2.0 order of reception: search the header (FF FF
FD 00; a stuffed FF FF FD FD inside a packet is not a header), read LENGTH more bytes,
check the CRC over the bytes as received (stuffing included), then remove the stuffing
(FF FF FD FD -> FF FF FD). A packet whose body holds FF FF FD not followed by the stuffing
byte was sent unstuffed (dynamixel-sdk 4.1.0's ``txPacket`` discards its own stuffing):
it is counted in :attr:`Framer.unstuffed_packets` and processed as received, so such a
client loses a 0xFD wherever its data holds FF FF FD FD, as it would with a real motor.

Outgoing status packets are stuffed, with the length field and CRC over the stuffed
bytes (:func:`build_packet`).
"""

from __future__ import annotations

from dataclasses import dataclass

from dynamixel_sdk import Protocol2PacketHandler

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_PACKET_LENGTH = 1024

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93

_SDK = Protocol2PacketHandler()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16 (IBM/ANSI, poly 0x8005) of ``data``, computed by dynamixel-sdk."""
    return int(_SDK.updateCRC(0, data, len(data)))


def stuff(payload: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD in ``payload`` (instruction/status and params)."""
    out = bytearray()
    for b in payload:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def is_stuffed(payload: bytes) -> bool:
    """True when every FF FF FD in ``payload`` (as received) is followed by the stuffing
    byte, i.e. the sender stuffed it as the protocol requires."""
    i = payload.find(b"\xff\xff\xfd")
    while i >= 0:
        if i + 3 >= len(payload) or payload[i + 3] != 0xFD:
            return False
        i = payload.find(b"\xff\xff\xfd", i + 4)
    return True


def unstuff(payload: bytes) -> bytes:
    """Remove the 0xFD inserted after FF FF FD."""
    out = bytearray()
    i = 0
    while i < len(payload):
        b = payload[i]
        out.append(b)
        header_like = b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF
        if header_like and i + 1 < len(payload) and payload[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def build_packet(motor_id: int, body: bytes) -> bytes:
    """Header, ID, length, stuffed ``body`` (instruction + params) and CRC."""
    stuffed = stuff(body)
    length = len(stuffed) + 2
    head = HEADER + bytes([motor_id, length & 0xFF, length >> 8])
    packet = head + stuffed
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def build_status(motor_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) with ``error`` byte and ``params``."""
    return build_packet(motor_id, bytes([INST_STATUS, error & 0xFF]) + params)


@dataclass(frozen=True)
class Instruction:
    """A received instruction packet (payload un-stuffed)."""

    motor_id: int
    instruction: int
    params: bytes


@dataclass(frozen=True)
class CorruptInstruction:
    """A framed packet whose CRC did not match."""

    motor_id: int
    instruction: int


Frame = Instruction | CorruptInstruction


class Framer:
    """Cuts a byte stream into packets by header and length field.

    A partial packet older than ``frame_timeout_s`` (no byte for that long) is discarded,
    as a device drops an incomplete packet.
    """

    def __init__(self, frame_timeout_s: float = 0.1) -> None:
        self.frame_timeout_s = frame_timeout_s
        self._buf = bytearray()
        self._last_rx = 0.0
        self.discarded_bytes = 0
        self.unstuffed_packets = 0  # packets whose sender did not byte-stuff (see module doc)

    def feed(self, data: bytes, now: float) -> list[Frame]:
        if self._buf and now - self._last_rx > self.frame_timeout_s:
            self.discarded_bytes += len(self._buf)
            self._buf.clear()
        self._last_rx = now
        self._buf.extend(data)
        frames: list[Frame] = []
        buf = self._buf
        while True:
            idx = buf.find(HEADER)
            if idx < 0:
                keep = 3  # a header may be split across reads
                if len(buf) > keep:
                    self.discarded_bytes += len(buf) - keep
                    del buf[: len(buf) - keep]
                break
            if idx:
                self.discarded_bytes += idx
                del buf[:idx]
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > MAX_PACKET_LENGTH:
                self.discarded_bytes += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                break
            packet = bytes(buf[:total])
            del buf[:total]
            crc = packet[-2] | (packet[-1] << 8)
            if crc16(packet[:-2]) != crc:
                frames.append(CorruptInstruction(packet[4], packet[7]))
                continue
            if not is_stuffed(packet[7:-2]):
                self.unstuffed_packets += 1
            body = unstuff(packet[7:-2])
            frames.append(Instruction(packet[4], body[0], body[1:]))
        return frames

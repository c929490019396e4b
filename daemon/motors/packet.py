"""Protocol 2.0 byte stuffing done right, around dynamixel-sdk's packet handler.

dynamixel-sdk 4.1.0 gets byte stuffing wrong in both directions:

* ``txPacket`` calls ``addStuffing`` and discards its result (the function builds a new
  list when the length changes), so an instruction whose body contains FF FF FD goes out
  unstuffed, with the unstuffed LENGTH and a CRC over the unstuffed bytes. A motor
  reading FF FF FD inside the packet takes it for a new header and drops the instruction.
* ``removeStuffing`` compacts the packet in place but compares against bytes it has
  already overwritten, so after one removed stuffing byte it can drop a genuine 0xFD
  that follows FF FD (about 1 in 1000 status packets with random FF/FD-rich data); and
  the fast sync/bulk read path skips de-stuffing altogether.

:class:`StuffingPacketHandler` keeps the SDK's framing, timeouts and port bookkeeping
(and every instruction builder, group read/write and ``txRxPacket``), and replaces the two
places where stuffing happens, following the Protocol 2.0 processing order:

* transmit: stuff the instruction and parameters (0xFD after every FF FF FD), set LENGTH to
  the stuffed length, compute the CRC over the stuffed packet;
* receive: frame by the (stuffed) LENGTH and check the CRC over the stuffed bytes as the SDK
  does, then remove the stuffing bytes (FF FF FD FD -> FF FF FD) and correct LENGTH, for
  normal and fast reads alike.

The caller's instruction list is left unstuffed (the SDK reads its ID, instruction and
READ length back after sending), only its header bytes are filled in, as the SDK does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dynamixel_sdk import (
    BROADCAST_ID,
    COMM_PORT_BUSY,
    COMM_RX_CORRUPT,
    COMM_SUCCESS,
    COMM_TX_ERROR,
    COMM_TX_FAIL,
    MAX_ID,
    Protocol2PacketHandler,
)

HEADER = (0xFF, 0xFF, 0xFD, 0x00)
STUFFING = 0xFD
MAX_PACKET_LENGTH = 1024  # bytes on the wire (the SDK's TXPACKET_MAX_LEN / RXPACKET_MAX_LEN)
#: Offsets in a packet: ID, LENGTH (2 bytes), first byte of the stuffed region.
PKT_ID, PKT_LENGTH_L, PKT_LENGTH_H, PKT_INSTRUCTION = 4, 5, 6, 7


def stuff(body: Sequence[int]) -> list[int]:
    """``body`` (instruction or status byte onwards, without CRC) with 0xFD inserted after
    every FF FF FD. The pattern is looked for in the output so far, which holds the
    original bytes plus the inserted ones (an inserted FD ends a pattern, never starts
    one)."""
    out: list[int] = []
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF:
            out.append(STUFFING)
    return out


def unstuff(body: Sequence[int]) -> list[int]:
    """Inverse of :func:`stuff`: drop the 0xFD that follows each FF FF FD."""
    out: list[int] = []
    i = 0
    n = len(body)
    while i < n:
        b = body[i]
        out.append(b)
        i += 1
        if (b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF
                and i < n and body[i] == STUFFING):
            i += 1  # the stuffing byte
    return out


def _length(packet: Sequence[int]) -> int:
    return int(packet[PKT_LENGTH_L]) | int(packet[PKT_LENGTH_H]) << 8


class StuffingPacketHandler(Protocol2PacketHandler):
    """dynamixel-sdk's Protocol 2.0 handler with spec-conforming byte stuffing."""

    def encode(self, txpacket: Sequence[int]) -> list[int]:
        """The bytes on the wire for an SDK instruction list (header, ID, unstuffed
        LENGTH and body as the SDK's builders fill them in): stuffed, with LENGTH and CRC
        over the stuffed packet."""
        length = _length(txpacket)  # instruction + parameters + CRC, unstuffed
        body = stuff([int(b) for b in txpacket[PKT_INSTRUCTION : PKT_INSTRUCTION + length - 2]])
        stuffed_length = len(body) + 2
        packet = [*HEADER, int(txpacket[PKT_ID]), stuffed_length & 0xFF, stuffed_length >> 8,
                  *body]
        crc = self.updateCRC(0, packet, len(packet))
        packet += [crc & 0xFF, crc >> 8]
        return packet

    def txPacket(self, port: Any, txpacket: list[int]) -> int:  # noqa: N802 (SDK name)
        if port.is_using:
            return COMM_PORT_BUSY
        port.is_using = True
        packet = self.encode(txpacket)
        if len(packet) > MAX_PACKET_LENGTH:
            port.is_using = False
            return COMM_TX_ERROR
        txpacket[0:4] = list(HEADER)
        port.clearPort()
        written = port.writePort(packet)
        if written != len(packet):
            port.is_using = False
            return COMM_TX_FAIL
        return COMM_SUCCESS

    def rxPacket(self, port: Any, fast_option: bool) -> tuple[list[int], int]:  # noqa: N802
        # The SDK's framing and CRC check over the stuffed bytes, without its de-stuffing
        # (its fast path skips it; its normal path has the in-place compaction fault).
        rxpacket, result = super().rxPacket(port, True)
        if result != COMM_SUCCESS:
            return rxpacket, result
        limit = BROADCAST_ID if fast_option else MAX_ID
        if rxpacket[PKT_ID] > limit:
            return rxpacket, COMM_RX_CORRUPT
        return self.decode(rxpacket), COMM_SUCCESS

    @staticmethod
    def decode(rxpacket: Sequence[int]) -> list[int]:
        """A received packet (CRC already checked) with its stuffing removed and LENGTH
        corrected; the CRC bytes are kept at the end."""
        length = _length(rxpacket)
        end = PKT_INSTRUCTION + length - 2
        body = unstuff([int(b) for b in rxpacket[PKT_INSTRUCTION:end]])
        new_length = len(body) + 2
        head = [int(b) for b in rxpacket[:PKT_INSTRUCTION]]
        head[PKT_LENGTH_L], head[PKT_LENGTH_H] = new_length & 0xFF, new_length >> 8
        return head + body + [int(b) for b in rxpacket[end : end + 2]]

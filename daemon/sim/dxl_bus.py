"""Instruction handling of an emulated Protocol 2.0 bus with several motors.

:meth:`VirtualBus.handle` takes one framed instruction and returns the status packets
the motors put on the wire, in order, each with the delay before it leaves (return delay
time, injected delays). Only motors whose Baud Rate matches the line's baud rate and that
are not rebooting take part. Injected communication faults are applied here.

Firmware-dependent behaviour (Protocol 2.0 e-Manual, X-series firmware v42 and later):

* CLEAR (0x10): P1 = 0x01 with the fixed bytes 44 58 4C 22 resets Present Position to
  its value within one turn (0..4095), only while the motor is stopped (else Result Fail,
  0x01). Other P1 values are reserved. Firmware before v42 does not know the instruction.
  Where the manual is silent the emulator answers a wrong parameter count with a Data
  Length error and a reserved P1 or wrong fixed bytes with a Data Range error.
* FACTORY RESET (0x06) with the Broadcast ID and option 0xFF (reset all, including the
  ID) is not executed (it would give every motor ID 1); older firmware executes it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from daemon.motors.hardware_status import StatusError
from daemon.sim.dxl_faults import Fault
from daemon.sim.dxl_motor import VirtualMotor
from daemon.sim.dxl_packets import (
    BROADCAST_ID,
    INST_ACTION,
    INST_BULK_READ,
    INST_BULK_WRITE,
    INST_CLEAR,
    INST_FACTORY_RESET,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_REG_WRITE,
    INST_SYNC_READ,
    INST_SYNC_WRITE,
    INST_WRITE,
    CorruptInstruction,
    Frame,
    Instruction,
    build_status,
)


@dataclass(frozen=True)
class Outgoing:
    """A status packet and the real seconds to wait before it is sent."""

    data: bytes
    delay_s: float = 0.0


@dataclass
class BusStats:
    """Counters of one emulated bus (returned by the emulator's ``stats`` command)."""

    packets: int = 0
    corrupt_packets: int = 0
    replies: int = 0
    ignored_baud_mismatch: int = 0
    refused_broadcast_resets: int = 0
    instructions: dict[str, int] = field(default_factory=dict)


_NAMES = {
    INST_PING: "ping", INST_READ: "read", INST_WRITE: "write", INST_REG_WRITE: "reg_write",
    INST_ACTION: "action", INST_FACTORY_RESET: "factory_reset", INST_REBOOT: "reboot",
    INST_SYNC_READ: "sync_read", INST_SYNC_WRITE: "sync_write", INST_BULK_READ: "bulk_read",
    INST_BULK_WRITE: "bulk_write", INST_CLEAR: "clear",
}  # fmt: skip

#: First X-series firmware with CLEAR and the broadcast FACTORY RESET 0xFF refusal.
FIRMWARE_CLEAR = 42
CLEAR_MULTI_TURN = 0x01
CLEAR_KEY = bytes([0x44, 0x58, 0x4C, 0x22])  # "DXL\"", fixed by the protocol

# Status Return Level needed for a reply: PING always, reads from 1, everything at 2.
_READS = {INST_READ, INST_SYNC_READ, INST_BULK_READ}


class VirtualBus:
    """The motors on one emulated serial line."""

    def __init__(
        self,
        motors: Sequence[VirtualMotor],
        *,
        boot_time_s: float = 0.05,
        real_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.motors = list(motors)
        self.boot_time_s = boot_time_s
        self.real_clock = real_clock
        self.stats = BusStats()

    def by_id(self, motor_id: int) -> list[VirtualMotor]:
        return [m for m in self.motors if m.motor_id == motor_id]

    def _listening(self, line_baud: int) -> list[VirtualMotor]:
        now = self.real_clock()
        out = []
        for m in self.motors:
            if m.offline_until > now:
                continue
            if m.baud_rate != line_baud:
                self.stats.ignored_baud_mismatch += 1
                continue
            out.append(m)
        return out

    def _reply(
        self,
        motor: VirtualMotor,
        inst: int,
        code: int,
        params: bytes = b"",
        level: int | None = None,
    ) -> list[Outgoing]:
        level = motor.status_return_level if level is None else level
        if inst != INST_PING and (level == 0 or (level == 1 and inst not in _READS)):
            return []
        packet = build_status(motor.motor_id, motor.error_byte(code), params)
        delay = motor.return_delay_s
        spec = motor.faults.take_reply_fault()
        if spec is not None:
            if spec.fault is Fault.NO_REPLY:
                return []
            if spec.fault is Fault.CORRUPT_CRC:
                packet = packet[:-1] + bytes([packet[-1] ^ 0x5A])
            elif spec.fault is Fault.DROP_BYTES:
                cut = min(spec.drop_bytes, len(packet) - 5)
                mid = len(packet) // 2
                packet = packet[:mid] + packet[mid + cut :]
            elif spec.fault is Fault.DELAY_REPLY:
                delay += spec.delay_s
        self.stats.replies += 1
        return [Outgoing(packet, delay)]

    def handle(self, frame: Frame, line_baud: int) -> list[Outgoing]:
        """Execute one instruction; the status packets to send, in order."""
        self.stats.packets += 1
        motors = self._listening(line_baud)
        if isinstance(frame, CorruptInstruction):
            self.stats.corrupt_packets += 1
            if frame.motor_id == BROADCAST_ID:
                return []
            out: list[Outgoing] = []
            for m in motors:
                if m.motor_id == frame.motor_id:
                    out += self._reply(m, frame.instruction, StatusError.CRC)
            return out
        name = _NAMES.get(frame.instruction, f"0x{frame.instruction:02x}")
        self.stats.instructions[name] = self.stats.instructions.get(name, 0) + 1
        if frame.instruction in (INST_SYNC_READ, INST_SYNC_WRITE, INST_BULK_READ, INST_BULK_WRITE):
            if frame.motor_id != BROADCAST_ID:
                return []
            return self._group(frame, motors)
        if frame.motor_id == BROADCAST_ID:
            targets = sorted(motors, key=lambda m: m.motor_id)
            replies: list[Outgoing] = []
            for m in targets:
                r = self._single(m, frame, broadcast=True)
                if frame.instruction == INST_PING:
                    replies += r
            return replies
        out = []
        for m in motors:
            if m.motor_id == frame.motor_id:
                out += self._single(m, frame)
        return out

    def _single(self, m: VirtualMotor, frame: Instruction, *,
                broadcast: bool = False) -> list[Outgoing]:
        inst, p = frame.instruction, frame.params
        if inst == INST_PING:
            model = m.table.model_number
            fw = m.peek("Firmware Version")
            return self._reply(m, inst, 0, bytes([model & 0xFF, model >> 8, fw]))
        if inst == INST_READ:
            if len(p) != 4:
                return self._reply(m, inst, StatusError.INSTRUCTION)
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            code, data = m.read(address, length)
            return self._reply(m, inst, code, data)
        if inst in (INST_WRITE, INST_REG_WRITE):
            if len(p) < 3:
                return self._reply(m, inst, StatusError.INSTRUCTION)
            address = p[0] | p[1] << 8
            writer = m.write if inst == INST_WRITE else m.reg_write
            level = m.status_return_level  # the level before this write decides its reply
            return self._reply(m, inst, writer(address, p[2:]), level=level)
        if inst == INST_ACTION:
            return self._reply(m, inst, m.action())
        if inst == INST_REBOOT:
            out = self._reply(m, inst, 0)
            m.reboot(self.real_clock(), self.boot_time_s)
            return out
        if inst == INST_CLEAR:
            if m.firmware_version < FIRMWARE_CLEAR:
                return self._reply(m, inst, StatusError.INSTRUCTION)
            if len(p) != 1 + len(CLEAR_KEY):
                return self._reply(m, inst, StatusError.DATA_LENGTH)
            if p[0] != CLEAR_MULTI_TURN or p[1:] != CLEAR_KEY:
                return self._reply(m, inst, StatusError.DATA_RANGE)
            return self._reply(m, inst, m.clear_multi_turn())
        if inst == INST_FACTORY_RESET:
            option = p[0] if p else 0xFF
            if option not in (0x01, 0x02, 0xFF):
                return self._reply(m, inst, StatusError.DATA_RANGE)
            if broadcast and option == 0xFF and m.firmware_version >= FIRMWARE_CLEAR:
                self.stats.refused_broadcast_resets += 1
                return []  # not executed; a broadcast gets no status packet anyway
            if m.torque_on:
                return self._reply(m, inst, StatusError.ACCESS)
            out = self._reply(m, inst, 0)
            m.factory_reset(option, self.real_clock(), self.boot_time_s)
            return out
        return self._reply(m, inst, StatusError.INSTRUCTION)

    def _group(self, frame: Instruction, motors: Iterable[VirtualMotor]) -> list[Outgoing]:
        inst, p = frame.instruction, frame.params
        present = {m.motor_id: m for m in motors}
        out: list[Outgoing] = []
        if inst in (INST_SYNC_READ, INST_SYNC_WRITE):
            if len(p) < 4:
                return []
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            rest = p[4:]
            if inst == INST_SYNC_READ:
                for motor_id in rest:
                    m = present.get(motor_id)
                    if m is not None:
                        code, data = m.read(address, length)
                        out += self._reply(m, inst, code, data)
                return out
            step = 1 + length
            for i in range(0, len(rest) - step + 1, step):
                m = present.get(rest[i])
                if m is not None:
                    m.write(address, rest[i + 1 : i + step])  # no status packet
            return out
        if inst == INST_BULK_READ:
            for i in range(0, len(p) - 4, 5):
                m = present.get(p[i])
                if m is not None:
                    address, length = p[i + 1] | p[i + 2] << 8, p[i + 3] | p[i + 4] << 8
                    code, data = m.read(address, length)
                    out += self._reply(m, inst, code, data)
            return out
        # BULK WRITE: [id, address(2), length(2), data(length)]...
        i = 0
        while i + 5 <= len(p):
            address, length = p[i + 1] | p[i + 2] << 8, p[i + 3] | p[i + 4] << 8
            m = present.get(p[i])
            if m is not None:
                m.write(address, p[i + 5 : i + 5 + length])
            i += 5 + length
        return out

"""dynamixel-sdk's PortHandler with a blocking wait for reply bytes.

The stock PortHandler opens the port non-blocking and the SDK's receive loops call
``readPort`` in a tight loop until the packet timeout: 100 % of a core per transaction.
This subclass waits in ``select`` (until bytes arrive or the packet timeout ends) before
reading, and makes the timeout margin configurable (the SDK hard-codes a 16 ms latency
timer). Everything else (packet handling, timeout bookkeeping) stays the SDK's.
"""

from __future__ import annotations

import select
from typing import Any

from dynamixel_sdk import PortHandler


class WaitingPortHandler(PortHandler):
    """PortHandler that sleeps in select() instead of spinning while waiting for a reply."""

    def __init__(self, port_name: str, *, latency_timer_ms: float = 16.0) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = float(latency_timer_ms)

    # The SDK computes packet timeouts in milliseconds.
    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + self.latency_timer_ms * 2.0 + 2.0
        )

    def _remaining_s(self) -> float:
        if self.packet_timeout <= 0:
            return 0.0
        elapsed_ms: float = self.getCurrentTime() - self.packet_start_time
        return max(0.0, (self.packet_timeout - elapsed_ms) / 1000.0)

    def readPort(self, length: int) -> Any:  # noqa: N802 (SDK name)
        ser = self.ser
        if ser is None:
            return b""
        if ser.in_waiting == 0:
            remaining = self._remaining_s()
            if remaining > 0:
                try:
                    select.select([ser.fileno()], [], [], remaining)
                except (OSError, ValueError):
                    pass
        return ser.read(length)

    def release(self) -> None:
        """Forget a transaction interrupted half-way (e.g. by a signal)."""
        self.is_using = False
        self.packet_timeout = 0.0

"""Motor bus figures: SYNC READ round trip of both motors and command rate.

Runs the real dynamixel-sdk driver stack against the emulator process on a pty (or, with
``--port``, against real motors). Prints:

* round-trip latency (median, p99) of one SYNC READ of Present Position from both motors,
  and of the 20-byte block a move polls (Goal Position .. Present Position);
* command rate: move control-loop cycles per second (SYNC WRITE of both goals + one poll);
* client CPU time per transaction, with the driver's select()-waiting PortHandler and with
  the SDK's stock (busy-polling) PortHandler.

A pty moves bytes instantly, so emulator figures are software overhead only; the wire time
at the configured baud rate is printed for comparison.

    .venv/bin/python bench/motors_bench.py [--quick] [--port /dev/ttyUSB0]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass

from dynamixel_sdk import PortHandler

from daemon.motors.bus_io import BusIO
from daemon.motors.config import MotorRigConfig, load_rig_config
from daemon.motors.driver import POLL_FIRST_ITEM, POLL_LAST_ITEM, DynamixelBus
from daemon.motors.port import WaitingPortHandler
from daemon.sim.dxl_emulator import EmulatorProcess


@dataclass(frozen=True)
class Timing:
    median_ms: float
    p99_ms: float
    cpu_ms_per_op: float
    rate_hz: float

    @property
    def cpu_percent(self) -> float:
        """Client CPU time as a share of the wall time of the run."""
        return self.cpu_ms_per_op * self.rate_hz / 10.0


def measure(op: Callable[[], object], n: int) -> Timing:
    samples: list[float] = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for _ in range(n):
        t0 = time.perf_counter()
        op()
        samples.append(time.perf_counter() - t0)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    samples.sort()
    p99 = samples[min(len(samples) - 1, round(0.99 * (len(samples) - 1)))]
    return Timing(statistics.median(samples) * 1e3, p99 * 1e3, cpu / n * 1e3, n / wall)


def wire_ms(cfg: MotorRigConfig, tx_bytes: int, rx_bytes: int) -> float:
    return (tx_bytes + rx_bytes) * 10 / cfg.baud_rate * 1e3


class StockPort(PortHandler):
    """The SDK's PortHandler (busy-polling readPort) with the driver's timeout margin."""

    def __init__(self, port_name: str, latency_timer_ms: float) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.latency_timer_ms * 2 + 2

    def release(self) -> None:
        self.is_using = False


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small run (a few seconds)")
    parser.add_argument("--port", default=None, help="real bus instead of the emulator")
    parser.add_argument("-n", type=int, default=None, help="transactions per figure")
    args = parser.parse_args(argv)
    n = args.n or (200 if args.quick else 2000)
    cfg = load_rig_config()
    ids = [m.motor_id for m in cfg.motors]
    table = cfg.yaw.table
    present = table.item("Present Position")
    goal = table.item("Goal Position")
    start, length = table.span(POLL_FIRST_ITEM, POLL_LAST_ITEM)

    with ExitStack() as stack:
        if args.port is None:
            emu = stack.enter_context(EmulatorProcess(cfg, time_scale=1.0))
            port_name, where = emu.port, f"emulator on {emu.port}"
        else:
            port_name, where = args.port, args.port
        bus = DynamixelBus(cfg, port=port_name)
        bus.connect()
        bus.apply_settings()
        home = bus.move(2048, 2048)
        bus.close(park=False)
        print(f"motors_bench: {where}, {cfg.baud_rate} baud, n={n} per figure")

        port = WaitingPortHandler(port_name, latency_timer_ms=cfg.latency_timer_ms)
        port.setBaudRate(cfg.baud_rate)
        io = BusIO(port, retries=cfg.comm_retries, backoff_s=cfg.retry_backoff_s)
        for i in ids:
            io.write(i, table.item("Torque Enable"), 1)

        pos = measure(lambda: io.sync_read(present.address, present.size, ids), n)
        poll = measure(lambda: io.sync_read(start, length, ids), n)
        goals = {ids[0]: home.yaw_ticks, ids[1]: home.pitch_ticks}

        def cycle() -> None:
            io.sync_write(goal, goals)
            io.sync_read(start, length, ids)

        loop = measure(cycle, n)
        single = measure(lambda: io.read(ids[0], present), n)
        for i in ids:
            io.write(i, table.item("Torque Enable"), 0)
        retries = io.counters.retries
        port.closePort()

        stock_port = StockPort(port_name, cfg.latency_timer_ms)
        stock_port.setBaudRate(cfg.baud_rate)
        stock_io = BusIO(stock_port, retries=cfg.comm_retries,
                         backoff_s=cfg.retry_backoff_s)  # fmt: skip
        stock = measure(lambda: stock_io.sync_read(present.address, present.size, ids), n // 2)
        stock_port.closePort()

    sync_tx = 14 + len(ids)  # SYNC READ instruction packet
    print(f"  SYNC READ Present Position x2   median {pos.median_ms:6.3f} ms  "
          f"p99 {pos.p99_ms:6.3f} ms  ({pos.rate_hz:7.1f} /s; wire time at "
          f"{cfg.baud_rate} baud {wire_ms(cfg, sync_tx, 2 * (11 + present.size)):.2f} ms)")
    print(f"  SYNC READ poll block ({length} B) x2 median {poll.median_ms:6.3f} ms  "
          f"p99 {poll.p99_ms:6.3f} ms  ({poll.rate_hz:7.1f} /s; wire "
          f"{wire_ms(cfg, sync_tx, 2 * (11 + length)):.2f} ms)")
    print(f"  READ Present Position x1        median {single.median_ms:6.3f} ms  "
          f"p99 {single.p99_ms:6.3f} ms  ({single.rate_hz:7.1f} /s)")
    print(f"  command rate (SYNC WRITE goals + poll): {loop.rate_hz:7.1f} cycles/s  "
          f"(median {loop.median_ms:.3f} ms, p99 {loop.p99_ms:.3f} ms)")
    print(f"  client CPU while doing SYNC READs: select() port {pos.cpu_percent:.0f} % "
          f"({pos.cpu_ms_per_op:.3f} ms/op); SDK busy-poll port {stock.cpu_percent:.0f} % "
          f"({stock.cpu_ms_per_op:.3f} ms/op)")
    print(f"  retries during the run: {retries}")


if __name__ == "__main__":
    main()

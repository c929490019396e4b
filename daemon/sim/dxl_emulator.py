"""A Dynamixel Protocol 2.0 bus emulator on a pseudo-terminal, in its own process.

The real dynamixel-sdk client (the driver) opens the pty's slave path like a USB serial
adapter. The emulator process blocks in ``select`` on the pty master and its control
channel (no polling), frames instruction packets by their length field, lets the
virtual motors answer, and writes their status packets back. A motor answers only when
the line's baud rate (read from the pty's termios) matches its Baud Rate item.

    with EmulatorProcess(load_rig_config(), time_scale=50) as emu:
        bus = DynamixelBus(cfg, port=emu.port)
        emu.inject(2, Fault.NO_REPLY, count=2)
        emu.positions()  # {2: 2048, 1: 2048}

Simulated time runs ``time_scale`` times faster than real time (moves, temperature);
protocol timing (return delay, injected delays, reboot time) stays real.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import logging
import math
import os
import random
import selectors
import socket
import subprocess
import sys
import termios
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import Any

from daemon.errors import DaemonError
from daemon.motors.config import MotorRigConfig, load_rig_config
from daemon.sim.dxl_bus import VirtualBus
from daemon.sim.dxl_faults import Fault, FaultSpec
from daemon.sim.dxl_motor import VirtualMotor, VirtualMotorSpec
from daemon.sim.dxl_packets import Framer

log = logging.getLogger(__name__)

_LINE_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
               1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000)  # fmt: skip
_BAUD_BY_SPEED = {
    getattr(termios, f"B{bps}"): bps for bps in _LINE_RATES if hasattr(termios, f"B{bps}")
}


class EmulatorError(DaemonError):
    """The emulator process failed to start, died, or refused a control command."""


@dataclass(frozen=True)
class EmulatorSpec:
    """Everything the emulator process needs (picklable)."""

    motors: tuple[VirtualMotorSpec, ...]
    time_scale: float = 1.0
    seed: int = 0
    noise_ticks: int = 2
    boot_time_s: float = 0.05
    frame_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        _check_time_scale(self.time_scale)


#: Simulated time may run at most this many times faster than real time (faster, a move
#: ends between two polls of the driver and the protocol timing stops being meaningful).
MAX_TIME_SCALE = 10_000.0


def _check_time_scale(scale: float) -> None:
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not (
            math.isfinite(scale) and 0 < scale <= MAX_TIME_SCALE):
        raise ValueError(f"time_scale (--sim-speed) = {scale!r} is outside "
                         f"(0, {MAX_TIME_SCALE:g}]: a finite speed-up factor is needed")


def spec_from_config(
    config: MotorRigConfig, *, time_scale: float = 1.0, seed: int = 0, noise_ticks: int = 2
) -> EmulatorSpec:
    """Factory-fresh motors with the config's IDs, models and baud rate."""
    motors = tuple(
        VirtualMotorSpec(motor_id=m.motor_id, model=m.model, baud_rate=config.baud_rate)
        for m in config.motors
    )
    return EmulatorSpec(motors, time_scale=time_scale, seed=seed, noise_ticks=noise_ticks)


class SimClock:
    """Simulated seconds: real monotonic time times a (changeable) scale."""

    def __init__(self, time_scale: float) -> None:
        self._scale = time_scale
        self._real0 = time.monotonic()
        self._sim0 = 0.0

    @property
    def time_scale(self) -> float:
        return self._scale

    def set_scale(self, scale: float) -> None:
        _check_time_scale(scale)
        now = time.monotonic()
        self._sim0 = self._sim0 + (now - self._real0) * self._scale
        self._real0 = now
        self._scale = scale

    def __call__(self) -> float:
        return self._sim0 + (time.monotonic() - self._real0) * self._scale


class DxlEmulator:
    """The emulated bus on a pty, served in the calling process (see :meth:`serve`)."""

    def __init__(self, spec: EmulatorSpec) -> None:
        self.spec = spec
        self.clock = SimClock(spec.time_scale)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        flags = fcntl.fcntl(self._master, fcntl.F_GETFL)
        fcntl.fcntl(self._master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        self.port = os.ttyname(self._slave)
        self.framer = Framer(spec.frame_timeout_s)
        self.dropped_tx_bytes = 0
        self._build_bus()

    def _build_bus(self) -> None:
        rng = random.Random(self.spec.seed)
        noise = self.spec.noise_ticks
        motors = [
            VirtualMotor(s, self.clock, rng=random.Random(rng.getrandbits(32)), noise_ticks=noise)
            for s in self.spec.motors
        ]
        self.bus = VirtualBus(motors, boot_time_s=self.spec.boot_time_s)

    def line_baud(self) -> int:
        speed = termios.tcgetattr(self._slave)[4]
        return _BAUD_BY_SPEED.get(speed, -1)

    def _send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                # Nobody reads the port: the bytes are lost, as on a real bus.
                self.dropped_tx_bytes += len(view)
                return
            view = view[n:]

    def _on_input(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError as exc:  # EIO: no slave open (we keep one, so rare)
            if exc.errno == errno.EIO:
                time.sleep(0.01)
                return
            raise
        frames = self.framer.feed(data, time.monotonic())
        if not frames:
            return
        baud = self.line_baud()
        for frame in frames:
            for out in self.bus.handle(frame, baud):
                if out.delay_s > 0:
                    time.sleep(out.delay_s)
                self._send(out.data)

    # ---- control commands ------------------------------------------------------------
    def _motor(self, motor_id: int) -> VirtualMotor:
        found = self.bus.by_id(motor_id)
        if not found:
            raise KeyError(f"no emulated motor with ID {motor_id}")
        return found[0]

    def command(self, name: str, kwargs: dict[str, Any]) -> Any:
        """Run one control command (also used in-process by the standalone CLI)."""
        if name == "inject":
            spec = FaultSpec(Fault(kwargs.pop("fault")), **kwargs.pop("params"))
            self._motor(int(kwargs.pop("motor_id"))).inject(spec)
            return None
        if name == "clear_faults":
            motor_id = kwargs.get("motor_id")
            for m in self.bus.motors:
                if motor_id is None or m.motor_id == motor_id:
                    m.clear_faults()
            return None
        if name == "pending_faults":
            return {
                m.motor_id: [(s.fault.value, s.count) for s in m.faults.pending()]
                for m in self.bus.motors
            }
        if name == "applied_faults":
            return {
                m.motor_id: {f.value: n for f, n in m.faults.applied.items()}
                for m in self.bus.motors
            }
        if name == "positions":
            return {m.motor_id: m.true_position() for m in self.bus.motors}
        if name == "read_item":
            return self._motor(int(kwargs["motor_id"])).peek(str(kwargs["item"]))
        if name == "write_item":
            self._motor(int(kwargs["motor_id"])).poke(str(kwargs["item"]), int(kwargs["value"]))
            return None
        if name == "set_time_scale":
            self.clock.set_scale(float(kwargs["time_scale"]))
            return None
        if name == "reset":
            self._build_bus()
            self.framer = Framer(self.spec.frame_timeout_s)
            return None
        if name == "stats":
            return dataclasses.asdict(self.bus.stats) | {
                "discarded_rx_bytes": self.framer.discarded_bytes,
                "unstuffed_rx_packets": self.framer.unstuffed_packets,
                "dropped_tx_bytes": self.dropped_tx_bytes,
                "line_baud": self.line_baud(),
            }
        if name == "ping":
            return "pong"
        raise KeyError(f"unknown emulator command {name!r}")

    def serve(self, control: Connection | None = None, stop: threading.Event | None = None) -> None:
        """Serve until ``stop`` is set, a "stop" command arrives or ``control`` closes."""
        sel = selectors.DefaultSelector()
        sel.register(self._master, selectors.EVENT_READ, "pty")
        if control is not None:
            sel.register(control.fileno(), selectors.EVENT_READ, "control")
        try:
            while stop is None or not stop.is_set():
                events = sel.select(timeout=None if stop is None else 0.2)
                for key, _ in events:
                    if key.data == "pty":
                        self._on_input()
                    elif control is not None and not self._on_control(control):
                        return
        finally:
            sel.close()

    def _on_control(self, control: Connection) -> bool:
        try:
            name, kwargs = control.recv()
        except (EOFError, OSError):
            return False  # the parent is gone
        if name == "stop":
            _reply(control, ("ok", None))
            return False
        try:
            answer: tuple[str, Any] = ("ok", self.command(name, dict(kwargs)))
        except Exception as exc:  # report to the caller, keep serving
            answer = ("err", f"{type(exc).__name__}: {exc}")
        return _reply(control, answer)

    def close(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def _reply(control: Connection, message: tuple[str, Any]) -> bool:
    """Send to the owner; False when it is gone (killed: the emulator then just ends)."""
    try:
        control.send(message)
    except (OSError, EOFError):  # BrokenPipeError, ConnectionResetError, ...
        return False
    return True


def _child_main(control_fd: int) -> None:
    """Entry point of the emulator process: the spec arrives on the control channel.

    Ctrl-C in the terminal must not kill the emulator under the daemon: the owning
    :class:`EmulatorProcess` stops it (a "stop" call, else SIGTERM). When the owner dies
    (SIGKILL), the control channel closes and the emulator ends quietly.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(control_fd)
    try:
        spec = conn.recv()
    except (OSError, EOFError):
        return  # the owner is gone before it sent the spec
    try:
        emulator = DxlEmulator(spec)
    except Exception as exc:
        _reply(conn, ("err", f"{type(exc).__name__}: {exc}"))
        return
    if not _reply(conn, ("ready", emulator.port)):
        emulator.close()
        return
    try:
        emulator.serve(conn)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.close()


class EmulatorProcess:
    """The emulator in a child process (started by the constructor); ``.port`` is the pty.

    ``config`` (default: the shipped rig.toml) gives factory-fresh motors with its IDs,
    models and baud rate; ``motors`` replaces them (e.g. a wrong model, a missing ID).
    """

    def __init__(
        self,
        config: MotorRigConfig | None = None,
        *,
        motors: Sequence[VirtualMotorSpec] | None = None,
        time_scale: float = 1.0,
        seed: int = 0,
        noise_ticks: int = 2,
        start_timeout_s: float = 20.0,
    ) -> None:
        if motors is None:
            spec = spec_from_config(config or load_rig_config(), time_scale=time_scale,
                                    seed=seed, noise_ticks=noise_ticks)  # fmt: skip
        else:
            spec = EmulatorSpec(tuple(motors), time_scale=time_scale, seed=seed,
                                noise_ticks=noise_ticks)  # fmt: skip
        self.spec = spec
        self._time_scale = time_scale
        self._lock = threading.Lock()
        self._closed = True
        parent_sock, child_sock = socket.socketpair()
        child_fd = child_sock.fileno()
        # A fresh interpreter (not multiprocessing): no re-import of the caller's __main__.
        # Its own session: a terminal's Ctrl-C (SIGINT to the foreground process group)
        # reaches only the parent, which then closes the emulator itself.
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "daemon.sim.dxl_emulator", "--control-fd", str(child_fd)],
            pass_fds=(child_fd,),
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        child_sock.close()
        self._conn = Connection(parent_sock.detach())
        self._closed = False
        try:
            self._conn.send(spec)
            if not self._conn.poll(start_timeout_s):
                raise EmulatorError(f"emulator process did not start within {start_timeout_s} s")
            kind, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            self._kill()
            raise EmulatorError(f"emulator process failed to start ({exc})") from None
        except BaseException:  # EmulatorError, a pickling error, KeyboardInterrupt...
            self._kill()
            raise
        if kind != "ready":
            self._kill()
            raise EmulatorError(f"emulator process failed to start: {payload}")
        self.port: str = payload

    @property
    def time_scale(self) -> float:
        return self._time_scale

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def _call(self, name: str, timeout_s: float = 10.0, **kwargs: Any) -> Any:
        with self._lock:
            if self._closed:
                raise EmulatorError("emulator is closed")
            try:
                self._conn.send((name, kwargs))
                if not self._conn.poll(timeout_s):
                    raise EmulatorError(f"emulator did not answer {name!r} in {timeout_s} s")
                kind, payload = self._conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                raise EmulatorError(f"emulator process is gone ({exc})") from None
        if kind == "err":
            raise EmulatorError(f"emulator refused {name!r}: {payload}")
        return payload

    # ---- control API -----------------------------------------------------------------
    def inject(
        self,
        motor_id: int,
        fault: Fault,
        count: int = 1,
        *,
        delay_s: float = 0.2,
        drop_bytes: int = 3,
        fraction: float = 0.5,
        immediate: bool = False,
        persistent: bool = False,
    ) -> None:
        """Inject ``fault`` into motor ``motor_id`` (see :mod:`daemon.sim.dxl_faults`)."""
        spec = FaultSpec(fault, count=count, delay_s=delay_s, drop_bytes=drop_bytes,
                         fraction=fraction, immediate=immediate,
                         persistent=persistent)  # fmt: skip
        params = dataclasses.asdict(spec)
        del params["fault"]
        self._call("inject", motor_id=motor_id, fault=fault.value, params=params)

    def clear_faults(self, motor_id: int | None = None) -> None:
        self._call("clear_faults", motor_id=motor_id)

    def pending_faults(self) -> dict[int, list[tuple[str, int]]]:
        """Faults not yet consumed: motor ID -> [(fault, remaining count)]."""
        result: dict[int, list[tuple[str, int]]] = self._call("pending_faults")
        return result

    def applied_faults(self) -> dict[int, dict[str, int]]:
        """How often each fault has acted: motor ID -> {fault: count}."""
        result: dict[int, dict[str, int]] = self._call("applied_faults")
        return result

    def positions(self) -> dict[int, int]:
        """True (noise-free) Present Position of every motor by ID."""
        result: dict[int, int] = self._call("positions")
        return result

    def read_item(self, motor_id: int, item: str) -> int:
        return int(self._call("read_item", motor_id=motor_id, item=item))

    def write_item(self, motor_id: int, item: str, value: int) -> None:
        """Set an item behind the protocol's back (test set-up)."""
        self._call("write_item", motor_id=motor_id, item=item, value=value)

    def set_time_scale(self, time_scale: float) -> None:
        self._call("set_time_scale", time_scale=time_scale)
        self._time_scale = time_scale

    def reset(self) -> None:
        """Power-cycle to the initial state: factory-fresh motors, no faults."""
        self._call("reset")

    def stats(self) -> dict[str, Any]:
        result: dict[str, Any] = self._call("stats")
        return result

    # ---- lifecycle -------------------------------------------------------------------
    def _wait(self, timeout_s: float) -> bool:
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return False
        return True

    def _kill(self) -> None:
        self._closed = True
        if self._proc.poll() is None:
            self._proc.terminate()
            if not self._wait(5.0):
                self._proc.kill()
                self._wait(5.0)
        self._conn.close()

    def close(self) -> None:
        """Stop the emulator process (idempotent)."""
        if self._closed:
            return
        with contextlib.suppress(EmulatorError):
            self._call("stop", timeout_s=2.0)
        with self._lock:
            self._closed = True
            if not self._wait(5.0):
                self._proc.terminate()
                if not self._wait(5.0):
                    self._proc.kill()
                    self._wait(5.0)
            self._conn.close()

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - safety net
        if not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):
                self._kill()


def run_standalone(spec: EmulatorSpec, *, link: Path | None = None,
                   announce: Any = print) -> None:  # fmt: skip
    """Serve in this process until SIGINT/SIGTERM (for ``nbv-capture emulate``)."""
    import signal

    emulator = DxlEmulator(spec)
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if link is not None:
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
            link.symlink_to(emulator.port)
        announce(emulator.port)
        emulator.serve(stop=stop)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if link is not None:
            with contextlib.suppress(OSError):
                link.unlink()
        emulator.close()


def _main(argv: Sequence[str]) -> None:
    if len(argv) == 2 and argv[0] == "--control-fd":
        _child_main(int(argv[1]))
        return
    raise SystemExit("usage: python -m daemon.sim.dxl_emulator --control-fd FD "
                     "(internal; use `nbv-capture emulate`)")


if __name__ == "__main__":
    _main(sys.argv[1:])

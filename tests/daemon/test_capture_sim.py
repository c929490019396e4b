"""The capture loop on the emulated rig, in-process: the real driver (dynamixel-sdk) on
the emulator's pty and the simulated D415. Signals mid-move and mid-write, injected
motor and camera faults.

Subprocess tests of the command line (full session + ``nbv-rec verify``, SIGKILL and
restart, second instance, sd_notify) are in test_capture_cli.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import TracebackType

import pytest

from daemon.cli_object import ObjectChoice
from daemon.lock import LockHeldError
from daemon.motors.base import MoveResult
from daemon.motors.config import MotorRigConfig, load_rig_config
from daemon.running import (
    RigOptions,
    prepare_rig,
    running_capture,
    session_config,
    session_geometry,
    session_lock_for,
)
from daemon.schedule import PoseSchedule
from daemon.session.config import SessionConfig
from daemon.session.loop import CaptureSession
from daemon.session.result import EXIT_ABORTED, EXIT_FAILED, EXIT_OK
from daemon.session.writer import CaptureWriter, default_writer_factory
from daemon.sim.dxl_faults import Fault
from daemon.sim.rig import SimRig
from daemon.status import DaemonState
from recordings.reader import open_session
from recordings.types import Capture, SessionMeta
from recordings.verify import verify

SMALL_WIDTH, SMALL_HEIGHT = 320, 180


def write_small_camera_toml(path: Path) -> Path:
    """320x180 depth, short camera timeouts (fast and still the real code paths), as a
    camera TOML file."""
    path.write_text(
        f"[stream]\nwidth = {SMALL_WIDTH}\nheight = {SMALL_HEIGHT}\nfps = 30\n"
        "[capture]\nwarmup_frames = 0\nsettle_frames = 0\nframe_timeout_ms = 50\n"
        "frame_retries = 1\nreconnect_budget = 1\nreconnect_wait_s = 0.1\n"
    )
    return path


def motor_config(**changes: object) -> MotorRigConfig:
    return load_rig_config().replace(**changes)


class HookBus:
    """Delegates to the sim bus; calls ``hooks[n]`` when move number ``n`` starts."""

    def __init__(self, inner: object, hooks: dict[int, Callable[[], None]]) -> None:
        self.inner = inner
        self.hooks = hooks
        self.moves = 0

    def __getattr__(self, name: str) -> object:
        return getattr(self.inner, name)

    def move(self, yaw_ticks: int, pitch_ticks: int) -> MoveResult:
        n = self.moves
        self.moves += 1
        hook = self.hooks.get(n)
        if hook is not None:
            hook()
        result: MoveResult = self.inner.move(yaw_ticks, pitch_ticks)  # type: ignore[attr-defined]
        return result

    def close(self, *, park: bool = True) -> None:
        self.inner.close(park=park)  # type: ignore[attr-defined]

    def __enter__(self) -> HookBus:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@contextlib.contextmanager
def build(tmp_path: Path, *, poses: int, sim_speed: float = 100.0,
          motors: MotorRigConfig | None = None, hooks: dict[int, Callable[[], None]] | None = None,
          max_fail: int = 5,
          writer_factory: Callable[[Path, SessionMeta, SessionConfig], CaptureWriter] =
          default_writer_factory) -> Iterator[tuple[SimRig, CaptureSession]]:
    """A session on the emulated rig wired as the daemon wires it
    (:func:`daemon.running.running_capture`: the session lock, the SIGTERM/SIGINT
    handlers, the rig), the bus wrapped in a :class:`HookBus`."""
    cam = tmp_path / "cam.toml"
    if not cam.exists():
        write_small_camera_toml(cam)
    prepared = prepare_rig(RigOptions(choice=ObjectChoice("bunny", None, None, False, "random"),
                                      seed=5, camera_config=cam, sim=True, sim_speed=sim_speed))
    if motors is not None:
        prepared = dataclasses.replace(prepared, motor_cfg=motors,
                                       geometry=session_geometry(motors, prepared.camera_cfg))
    cfg = session_config(prepared, tmp_path / "out", poses=poses,
                         max_consecutive_failures=max_fail, status_interval_s=0.0, fsync=False)
    with running_capture(prepared, cfg, lock_dir=tmp_path / "locks", run_dir=tmp_path / "run",
                         writer_factory=writer_factory) as capture:
        rig = capture.running.rig
        rig.bus = HookBus(rig.bus, hooks or {})  # type: ignore[assignment]
        assert capture.running.sim_rig is not None
        yield capture.running.sim_rig, capture.session


def torque(sim: SimRig) -> list[int]:
    assert sim.emulator is not None
    return [sim.emulator.read_item(i, "Torque Enable") for i in (1, 2)]


def captures(session_dir: Path) -> list[Capture]:
    return list(open_session(session_dir).captures())


def later(delay_s: float, *signals: signal.Signals, gap_s: float = 0.05) -> Callable[[], None]:
    """A hook that sends ``signals`` to this process ``delay_s`` after the move started."""

    def fire() -> None:
        for i, sig in enumerate(signals):
            threading.Timer(delay_s + i * gap_s, os.kill, (os.getpid(), sig)).start()

    return fire


# ------------------------------------------------------------------ the wiring
def test_running_capture_holds_the_session_lock_and_the_signal_handlers_until_it_ends(
    tmp_path: Path
) -> None:
    before = signal.getsignal(signal.SIGTERM)
    with build(tmp_path, poses=2) as (sim, session):
        assert signal.getsignal(signal.SIGTERM) is not before  # the daemon's handler
        with pytest.raises(LockHeldError), session_lock_for(session.cfg.session_dir):
            pass  # a second writer of the session is refused
        result = session.run()
        assert result.state is DaemonState.DONE and result.ok == 2
        assert sim.emulator is not None
    assert signal.getsignal(signal.SIGTERM) is before
    assert sim.emulator is None  # stopped on the way out
    with session_lock_for(session.cfg.session_dir):
        pass  # released


# ------------------------------------------------------------------ signals
def test_sigterm_mid_move_finishes_that_capture_then_parks(
    tmp_path: Path
) -> None:
    # at sim speed 8 a move takes a few tenths of a second; the signal arrives 0.05 s
    # into move 2
    with build(tmp_path, poses=6, sim_speed=8.0,
               hooks={2: later(0.05, signal.SIGTERM)}) as (sim, session):
        result = session.run()
        assert result.state is DaemonState.STOPPED and result.exit_code == EXIT_OK
        caps = captures(session.cfg.session_dir)
        assert [c.index for c in caps] == [0, 1, 2]  # index 2 was in flight: kept
        assert all(c.ok for c in caps)
        assert verify(session.cfg.session_dir).ok  # closed file, nothing missing
        assert sim.emulator is not None
        pos = sim.emulator.positions()
        assert abs(pos[2] - 2048) <= 20 and abs(pos[1] - 2048) <= 20  # parked
        assert torque(sim) == [0, 0]


def test_second_signal_mid_move_aborts_without_parking(
    tmp_path: Path
) -> None:
    with build(tmp_path, poses=8, sim_speed=2.0,
               hooks={2: later(0.1, signal.SIGINT, signal.SIGINT)}) as (sim, session):
        result = session.run()
        assert result.exit_code == EXIT_ABORTED
        caps = captures(session.cfg.session_dir)
        assert [c.index for c in caps] == [0, 1]  # the aborted move is not recorded
        assert verify(session.cfg.session_dir).ok
        assert torque(sim) == [0, 0]
        assert sim.emulator is not None
        pos = sim.emulator.positions()
        goal = PoseSchedule(5).pose(2)
        assert abs(pos[2] - goal.yaw_ticks) > 20 or abs(pos[1] - goal.pitch_ticks) > 20


@pytest.mark.parametrize("n_signals", [1, 2])
def test_signal_mid_write_leaves_closed_files(
    tmp_path: Path, n_signals: int
) -> None:
    class SignallingWriter:
        """The real writer; SIGINT(s) arrive while capture 2 is being written."""

        def __init__(self, session_dir: Path, meta: SessionMeta, cfg: SessionConfig) -> None:
            self.inner = default_writer_factory(session_dir, meta, cfg)

        def write_capture(self, capture: Capture) -> None:
            if capture.index == 2:
                for _ in range(n_signals):
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(0.05)  # two signals sent at once would merge into one
            self.inner.write_capture(capture)

        def close(self) -> None:
            self.inner.close()

    with build(tmp_path, poses=8,
               writer_factory=SignallingWriter) as (sim, session):
        result = session.run()
        assert result.exit_code == (EXIT_OK if n_signals == 1 else EXIT_ABORTED)
        caps = captures(session.cfg.session_dir)
        # capture 2 was being written (in the writer thread) while the rig took view 3:
        # capture 2 always completes; view 3 is kept unless a second signal abandoned it
        # before it was submitted
        assert [c.index for c in caps] in ([0, 1, 2], [0, 1, 2, 3])
        res = verify(session.cfg.session_dir)
        assert res.ok, res.problems
        assert torque(sim) == [0, 0]


# ------------------------------------------------------------------ motor faults
def test_motor_comm_and_hardware_faults_are_survived(tmp_path: Path) -> None:
    with build(tmp_path, poses=6) as (sim, session):
        assert sim.emulator is not None
        emu = sim.emulator

        def faults() -> None:
            emu.inject(2, Fault.NO_REPLY, count=2)
            emu.inject(1, Fault.CORRUPT_CRC, count=1)
            emu.inject(1, Fault.OVERLOAD, count=1, immediate=True)

        session.rig.bus.hooks[2] = faults  # type: ignore[attr-defined]
        result = session.run()
        assert result.state is DaemonState.DONE and result.ok == 6 and result.failed == 0
        applied = emu.applied_faults()
        assert applied[2]["no_reply"] == 2 and applied[1]["overload"] == 1
        assert verify(session.cfg.session_dir).ok


def test_a_stalled_move_is_recorded_failed_and_the_run_continues(tmp_path: Path) -> None:
    with build(tmp_path, poses=6, motors=motor_config(move_timeout_s=0.3)) as (sim, session):
        assert sim.emulator is not None
        emu = sim.emulator
        session.rig.bus.hooks[3] = lambda: emu.inject(2, Fault.STALL, count=1)  # type: ignore[attr-defined]
        result = session.run()
        assert result.state is DaemonState.DONE and result.exit_code == EXIT_OK
        caps = captures(session.cfg.session_dir)
        assert [c.index for c in caps] == list(range(6))
        failed = [c for c in caps if not c.ok]
        assert [c.index for c in failed] == [3]
        assert "MoveTimeoutError" in failed[0].failure_reason
        assert session.snapshot.last_error == failed[0].failure_reason
        assert verify(session.cfg.session_dir).ok  # FAILED poses are notes, not problems


def test_persistent_motor_fault_ends_in_a_clear_non_zero_exit(tmp_path: Path) -> None:
    with build(tmp_path, poses=20, motors=motor_config(move_timeout_s=0.2),
               max_fail=3) as (sim, session):
        assert sim.emulator is not None
        emu = sim.emulator
        session.rig.bus.hooks[2] = lambda: emu.inject(2, Fault.STALL, count=50)  # type: ignore[attr-defined]
        result = session.run()
        assert result.state is DaemonState.FAILED and result.exit_code == EXIT_FAILED
        assert "3 consecutive poses failed" in result.reason
        assert "MoveTimeoutError" in result.reason
        caps = captures(session.cfg.session_dir)
        assert [c.ok for c in caps] == [True, True, False, False, False]
        assert verify(session.cfg.session_dir).ok
        assert torque(sim) == [0, 0]
        assert session.snapshot.state is DaemonState.FAILED


# ------------------------------------------------------------------ camera faults
def test_camera_timeouts_and_a_lost_camera_are_survived(tmp_path: Path) -> None:
    with build(tmp_path, poses=6) as (sim, session):

        def timeouts() -> None:
            assert sim.last_camera is not None
            sim.last_camera.inject_faults(frame_timeouts=2)  # the driver retries, reconnects

        def unplug() -> None:
            assert sim.last_camera is not None
            sim.last_camera.inject_faults(unplug=True)  # lost: the rig opens a fresh camera

        session.rig.bus.hooks.update({1: timeouts, 3: unplug})  # type: ignore[attr-defined]
        result = session.run()
        assert result.state is DaemonState.DONE and result.ok == 6 and result.failed == 0
        assert sim.cameras_made == 2
        assert verify(session.cfg.session_dir).ok


# ------------------------------------------------------------------ crash + resume
def test_resume_after_a_torn_write_recaptures_the_torn_index(tmp_path: Path) -> None:
    class CrashingWriter:
        """Dies (no footer, last capture torn) while writing capture 3, like SIGKILL."""

        def __init__(self, session_dir: Path, meta: SessionMeta, cfg: SessionConfig) -> None:
            self.inner = default_writer_factory(session_dir, meta, cfg)

        def write_capture(self, capture: Capture) -> None:
            self.inner.write_capture(capture)
            if capture.index == 3:
                path = self.inner.segment_path  # type: ignore[attr-defined]
                self.inner.abort()  # type: ignore[attr-defined]
                os.truncate(path, path.stat().st_size - 200)
                raise KeyboardInterrupt("simulated crash")

        def close(self) -> None:
            self.inner.close()

    with build(tmp_path, poses=6, writer_factory=CrashingWriter) as (_, session), \
            pytest.raises(KeyboardInterrupt):
        session.run()
    assert not verify(session.cfg.session_dir).ok  # torn: no footer, capture 3 incomplete
    with build(tmp_path, poses=6) as (_, session):
        result = session.run()
    assert result.state is DaemonState.DONE and result.written == 3  # 3, 4, 5
    caps = captures(session.cfg.session_dir)
    assert sorted(c.index for c in caps) == list(range(6)) and len(caps) == 6
    res = verify(session.cfg.session_dir)
    assert res.ok, res.problems
    assert (session.cfg.session_dir / "segment-00000.mcap.torn").exists()

"""The rig control layer and the sampling loop against in-test fakes.

The fakes enforce the same preconditions as the real devices (no move before connect,
goals inside the limits, no capture before connect) and raise the same typed errors.
The end-to-end behaviour on the emulated rig is in test_capture_sim.py.
"""

from __future__ import annotations

import json
import os
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import ClassVar

import numpy as np
import pytest

from daemon.camera.base import DepthFrame
from daemon.camera.errors import CameraStateError, DeviceLostError, FrameTimeoutError
from daemon.errors import ConfigError, DaemonError
from daemon.motors.base import MoveResult
from daemon.motors.errors import (
    BusClosedError,
    GoalOutOfLimitsError,
    MotorCommError,
    MoveAbortedError,
)
from daemon.notify import SdNotifier
from daemon.rig import Rig, RigPolicy
from daemon.schedule import MAX_POSES, Pose, PoseSchedule, ScheduleKind
from daemon.session.config import SessionConfig, SessionConfigError
from daemon.session.loop import CaptureSession
from daemon.session.result import EXIT_ABORTED, EXIT_FAILED, EXIT_OK
from daemon.session.stop import AbortNow, StopRequest
from daemon.status import DaemonState, read_status, status_path
from recordings.rig import RigGeometry
from recordings.types import CameraIntrinsics, Capture, CaptureStatus, SessionMeta

INTR = CameraIntrinsics(width=8, height=6, fx=5.0, fy=5.0, ppx=4.0, ppy=3.0)


class FakeBus:
    """Two axes that reach the goal within a few ticks; optional failures per move."""

    def __init__(self, fail_moves: set[int] | None = None,
                 on_move: Callable[[int], None] | None = None) -> None:
        self.open = False
        self.torque = False
        self.moves = 0
        self.parked = False
        self.closed = False
        self.pos = (2048, 2048)
        self.fail_moves = fail_moves or set()
        self.on_move = on_move
        self.aborted = False
        self.events: list[str] = []

    def connect(self) -> None:
        self.open = True
        self.events.append("connect")

    def apply_settings(self) -> None:
        if not self.open:
            raise BusClosedError("not connected")
        self.torque = True
        self.events.append("settings")

    def move(self, yaw_ticks: int, pitch_ticks: int) -> MoveResult:
        if not self.open:
            raise BusClosedError("not connected")
        if not 0 <= yaw_ticks <= 4095:
            raise GoalOutOfLimitsError("yaw", yaw_ticks, 0, 4095)
        if not 1024 <= pitch_ticks <= 3072:
            raise GoalOutOfLimitsError("pitch", pitch_ticks, 1024, 3072)
        n = self.moves
        self.moves += 1
        self.parked = False
        if self.on_move is not None:
            self.on_move(n)
        if self.aborted:
            raise MoveAbortedError("move aborted")
        if n in self.fail_moves:
            raise MotorCommError(f"no status packet from ID 2 (move {n})")
        self.pos = (yaw_ticks + 3 if yaw_ticks < 4090 else yaw_ticks, pitch_ticks - 2)
        return MoveResult(yaw_ticks, pitch_ticks, self.pos[0], self.pos[1], 0.01, True)

    def read_positions(self) -> tuple[int, int]:
        if not self.open:
            raise BusClosedError("not connected")
        return self.pos

    def park(self) -> None:
        if not self.open:
            raise BusClosedError("not connected")
        self.pos = (2048, 2048)
        self.parked = True
        self.events.append("park")

    def torque_off(self) -> None:
        if not self.open:
            raise BusClosedError("not connected")
        self.torque = False
        self.events.append("torque_off")

    def abort(self) -> None:
        self.aborted = True

    def close(self, *, park: bool = True) -> None:
        if self.open:
            self.aborted = False
            if park:
                self.park()
            self.torque_off()
            self.open = False
            self.closed = True
            self.events.append("close")

    def __enter__(self) -> FakeBus:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class CameraScript:
    """Shared by the FakeCamera instances of one rig: capture-call counter, failures."""

    def __init__(self, bus: FakeBus, failures: dict[int, type[Exception]] | None = None) -> None:
        self.bus = bus
        self.calls = 0
        self.connects = 0
        self.failures = failures or {}
        self.instances = 0

    def factory(self) -> FakeCamera:
        return FakeCamera(self)


class FakeCamera:
    """Frames whose cloud encodes the pose. Like CameraDriver: no capture before
    connect, and a closed camera cannot be reconnected (a new one is made instead)."""

    def __init__(self, script: CameraScript) -> None:
        self.script = script
        script.instances += 1
        self.state = "new"

    @property
    def open(self) -> bool:
        return self.state == "connected"

    def connect(self) -> None:
        if self.state == "closed":
            raise CameraStateError("camera was closed; create a new one to reconnect")
        self.state = "connected"
        self.script.connects += 1

    def capture(self) -> DepthFrame:
        if self.state != "connected":
            raise CameraStateError(f"capture() needs a connected camera (state: {self.state})")
        sc = self.script
        n = sc.calls
        sc.calls += 1
        err = sc.failures.get(n)
        if err is FrameTimeoutError:
            raise FrameTimeoutError(3, 100, 0)
        if err is DeviceLostError:
            raise DeviceLostError("123", 0, 0.1)
        yaw, pitch = sc.bus.pos
        pts = np.array([[yaw, pitch, 0.5]], dtype=np.float32)
        return DepthFrame(np.full((6, 8), 500, np.uint16), INTR, pts, 1_000 + n)

    def close(self) -> None:
        self.state = "closed"

    def __enter__(self) -> FakeCamera:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def make_rig(bus: FakeBus, failures: dict[int, type[Exception]] | None = None,
             policy: RigPolicy | None = None) -> tuple[Rig, CameraScript]:
    script = CameraScript(bus, failures)
    return Rig(bus, script.factory(), policy, camera_factory=script.factory), script


class FakeWriter:
    instances: ClassVar[list[FakeWriter]] = []

    def __init__(self, session_dir: Path, meta: SessionMeta, cfg: SessionConfig) -> None:
        self.meta = meta
        self.captures: list[Capture] = []
        self.closed = False
        FakeWriter.instances.append(self)

    def write_capture(self, capture: Capture) -> None:
        assert not self.closed
        self.captures.append(capture)

    def close(self) -> None:
        self.closed = True


def make_session(tmp_path: Path, bus: FakeBus, *, poses: int = 12,
                 stop: StopRequest | None = None, notifier: SdNotifier | None = None,
                 max_fail: int = 4,
                 kind: ScheduleKind = ScheduleKind.UNIFORM) -> CaptureSession:
    FakeWriter.instances.clear()
    cfg = SessionConfig(object_name="cube", out_dir=tmp_path / "out", poses=poses, seed=3,
                        schedule=kind, max_consecutive_failures=max_fail, status_interval_s=0.0)
    rig, _ = make_rig(bus)
    return CaptureSession(cfg, rig, RigGeometry(), stop=stop, notifier=notifier,
                          run_dir=tmp_path / "run", writer_factory=FakeWriter)


def written() -> list[Capture]:
    return [c for w in FakeWriter.instances for c in w.captures]


# ------------------------------------------------------------------ rig
def test_view_records_read_back_pose_not_goal() -> None:
    bus = FakeBus()
    rig, _ = make_rig(bus)
    cam = rig.camera
    assert isinstance(cam, FakeCamera)
    assert rig.connect() == INTR
    res = rig.view(Pose(100, 2000))
    cap = res.to_capture(7, "cube")
    assert cap.ok and cap.index == 7
    assert (cap.goal_yaw_ticks, cap.goal_pitch_ticks) == (100, 2000)
    assert (cap.yaw_ticks, cap.pitch_ticks) == (103, 1998)
    assert cap.points_m[0, 0] == 103  # the frame was grabbed after the move
    assert cap.intrinsics == INTR and cap.depth is not None
    rig.close()
    assert bus.events[-3:] == ["park", "torque_off", "close"]
    assert not cam.open


def test_view_before_connect_is_refused() -> None:
    rig, _ = make_rig(FakeBus())
    with pytest.raises(Exception, match="connect"):
        rig.view(Pose(0, 2000))


def test_camera_timeouts_are_retried_then_reconnected() -> None:
    bus = FakeBus()
    # call 0 is the connect probe; calls 1, 2 time out (one connection), the reconnect works
    rig, script = make_rig(bus, {1: FrameTimeoutError, 2: FrameTimeoutError},
                           RigPolicy(grab_attempts=2, camera_reconnects=1))
    rig.connect()
    res = rig.view(Pose(10, 2000))
    assert res.ok and res.camera_reconnects == 1 and res.grab_retries == 1
    assert script.connects == 2 and script.instances == 2  # a fresh camera was made


def test_lost_camera_is_reconnected_at_once() -> None:
    bus = FakeBus()
    rig, script = make_rig(bus, {1: DeviceLostError}, RigPolicy(grab_attempts=3,
                                                                 camera_reconnects=1))
    rig.connect()
    res = rig.view(Pose(10, 2000))
    assert res.ok and res.camera_reconnects == 1 and script.calls == 3


def test_camera_failing_beyond_budget_fails_the_view_with_reason() -> None:
    bus = FakeBus()
    rig, _ = make_rig(bus, dict.fromkeys(range(1, 10), FrameTimeoutError),
                      RigPolicy(grab_attempts=2, camera_reconnects=1))
    rig.connect()
    cap = rig.view(Pose(10, 2000)).to_capture(0, "cube")
    assert cap.status is CaptureStatus.FAILED
    assert "FrameTimeoutError" in cap.failure_reason and "2 grabs x 2 connections" in \
        cap.failure_reason
    assert cap.points_m.shape == (0, 3) and cap.yaw_ticks == 13  # the move did happen


def test_motor_error_fails_the_view_without_grabbing() -> None:
    bus = FakeBus(fail_moves={0})
    rig, script = make_rig(bus)
    rig.connect()
    cap = rig.view(Pose(10, 2000)).to_capture(0, "cube")
    assert cap.status is CaptureStatus.FAILED and "MotorCommError" in cap.failure_reason
    assert script.calls == 1  # only the connect probe


# ------------------------------------------------------------------ loop
def test_full_run_writes_every_index_once_at_the_schedule_poses(tmp_path: Path) -> None:
    bus = FakeBus()
    session = make_session(tmp_path, bus, poses=12)
    result = session.run()
    assert result.state is DaemonState.DONE and result.exit_code == EXIT_OK
    caps = written()
    assert [c.index for c in caps] == list(range(12))
    sched = PoseSchedule(3)
    assert [(c.goal_yaw_ticks, c.goal_pitch_ticks) for c in caps] == [
        (p.yaw_ticks, p.pitch_ticks) for p in sched.poses(0, 12)]
    assert FakeWriter.instances[0].closed
    meta = FakeWriter.instances[0].meta
    assert meta.planned_poses == 12 and meta.seed == 3 and meta.schedule == "uniform"
    assert meta.intrinsics == INTR and meta.session_id == "uniform-seed3"
    assert meta.extra["schedule_generator"] == "blake2b-counter-v1"
    assert bus.events[-3:] == ["park", "torque_off", "close"]
    st = read_status(status_path(tmp_path / "run", "cube"))
    assert st.state is DaemonState.DONE and st.completed == 12 and st.ok == 12
    assert sum(st.bucket_counts) == 12 and st.pid == os.getpid()
    assert result.timing.n == 12 and result.timing.overhead_s >= 0


def test_a_plan_of_max_poses_never_builds_its_index_list(tmp_path: Path) -> None:
    """Issue 19.6: the to-do list is walked lazily. A list of MAX_POSES indices alone is
    8 MB of pointers (and 28 MB of int objects); the whole run stays far below that."""
    import tracemalloc

    make_session(tmp_path / "warm-up", FakeBus(), poses=3).run()  # lazy imports, caches
    stop = StopRequest()
    bus = FakeBus(on_move=lambda n: stop.handle_signal("SIGTERM") if n == 2 else None)
    tracemalloc.start()
    try:
        session = make_session(tmp_path, bus, poses=MAX_POSES, stop=stop)
        result = session.run()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert result.state is DaemonState.STOPPED and result.planned == MAX_POSES
    assert [c.index for c in written()] == [0, 1, 2]  # index 2 was in flight at the signal
    assert peak < 2 * 2**20, f"peak {peak / 2**20:.1f} MiB"
    st = read_status(status_path(tmp_path / "run", "cube"))
    assert (st.planned, st.completed, st.next_index) == (MAX_POSES, 3, 3)


def test_a_plan_beyond_max_poses_is_refused_naming_the_option(tmp_path: Path) -> None:
    with pytest.raises(SessionConfigError,
                       match=r"--poses = 1000001 is outside 1\.\.1,000,000") as info:
        SessionConfig(object_name="cube", out_dir=tmp_path, poses=MAX_POSES + 1)
    # typed under the daemon's root; still a ValueError for callers that caught that
    assert isinstance(info.value, ConfigError) and isinstance(info.value, DaemonError)
    assert isinstance(info.value, ValueError)
    for bad in (0, -1, 10**9):
        with pytest.raises(SessionConfigError, match=f"--poses = {bad} is outside"):
            SessionConfig(object_name="cube", out_dir=tmp_path, poses=bad)
    with pytest.raises(SessionConfigError, match="--poses must be an integer"):
        SessionConfig(object_name="cube", out_dir=tmp_path, poses=True)
    with pytest.raises(SessionConfigError, match=r"--seed .* got 18446744073709551616"):
        SessionConfig(object_name="cube", out_dir=tmp_path, seed=2**64)
    assert SessionConfig(object_name="cube", out_dir=tmp_path, poses=MAX_POSES).poses \
        == MAX_POSES
    assert not tmp_path.joinpath("cube").exists()  # refused before anything is created


def test_resumed_indices_are_skipped_and_the_next_index_looks_ahead(tmp_path: Path) -> None:
    """The lazy to-do list with a gap: the status's next index is the next one not
    complete, also across indices completed by an earlier run."""
    from daemon.session.resume import ExistingSession

    session = make_session(tmp_path, FakeBus(), poses=8)
    done = frozenset({0, 1, 3, 4, 7})
    seen: list[tuple[int, int]] = []
    session.scan = lambda: ExistingSession(None, done, 5, 0, (0,) * 200)  # type: ignore[method-assign]
    real_status = session._status

    def spy(**changes: object) -> None:
        if "next_index" in changes and "completed" in changes:
            seen.append((int(changes["completed"]), int(changes["next_index"])))  # type: ignore[call-overload]
        real_status(**changes)  # type: ignore[arg-type]

    session._status = spy  # type: ignore[method-assign]
    result = session.run()
    assert result.state is DaemonState.DONE and result.completed == 8
    assert [c.index for c in written()] == [2, 5, 6]
    # after each write: (complete, next index not complete); first the resume, last the end
    assert seen == [(5, 2), (6, 5), (7, 6), (8, 8), (8, 8)]


def test_failed_poses_are_recorded_and_the_run_continues(tmp_path: Path) -> None:
    bus = FakeBus(fail_moves={2, 5, 6})
    session = make_session(tmp_path, bus, poses=10)
    result = session.run()
    assert result.state is DaemonState.DONE and result.exit_code == EXIT_OK
    caps = written()
    assert [c.index for c in caps] == list(range(10))
    assert [c.index for c in caps if not c.ok] == [2, 5, 6]
    assert result.failed == 3 and result.ok == 7
    st = read_status(status_path(tmp_path / "run", "cube"))
    assert "MotorCommError" in st.last_error and st.failed == 3


def test_too_many_consecutive_failures_park_and_exit_non_zero(tmp_path: Path) -> None:
    bus = FakeBus(fail_moves=set(range(3, 100)))
    session = make_session(tmp_path, bus, poses=20, max_fail=4)
    result = session.run()
    assert result.state is DaemonState.FAILED and result.exit_code == EXIT_FAILED
    assert "4 consecutive poses failed" in result.reason and "MotorCommError" in result.reason
    assert len(written()) == 7  # 3 ok + 4 failed, all recorded
    assert bus.events[-3:] == ["park", "torque_off", "close"]
    st = read_status(status_path(tmp_path / "run", "cube"))
    assert st.state is DaemonState.FAILED and "consecutive" in st.message


def test_first_signal_finishes_the_capture_in_flight(tmp_path: Path) -> None:
    stop = StopRequest()
    bus = FakeBus(on_move=lambda n: stop.handle_signal("SIGTERM") if n == 4 else None)
    session = make_session(tmp_path, bus, poses=12, stop=stop)
    result = session.run()
    assert result.state is DaemonState.STOPPED and result.exit_code == EXIT_OK
    assert [c.index for c in written()] == [0, 1, 2, 3, 4]  # index 4 was in flight
    assert all(c.ok for c in written()) and FakeWriter.instances[0].closed
    assert bus.events[-3:] == ["park", "torque_off", "close"]


def test_second_signal_aborts_the_move_without_parking(tmp_path: Path) -> None:
    stop = StopRequest()

    def signals(n: int) -> None:
        if n == 4:
            stop.handle_signal("SIGINT")
            stop.handle_signal("SIGINT")

    bus = FakeBus(on_move=signals)
    session = make_session(tmp_path, bus, poses=12, stop=stop)
    result = session.run()
    assert result.exit_code == EXIT_ABORTED and result.state is DaemonState.STOPPED
    assert [c.index for c in written()] == [0, 1, 2, 3]  # the aborted view is not recorded
    assert FakeWriter.instances[0].closed
    assert "park" not in bus.events and bus.events[-2:] == ["torque_off", "close"]


def test_third_signal_raises_into_the_loop_but_files_are_closed(tmp_path: Path) -> None:
    stop = StopRequest()

    class StubbornBus(FakeBus):
        def abort(self) -> None:  # a driver that cannot abort a move
            pass

    def signals(n: int) -> None:
        if n == 2:
            for _ in range(3):
                stop.handle_signal("SIGINT")

    bus = StubbornBus(on_move=signals)
    session = make_session(tmp_path, bus, poses=12, stop=stop)
    result = session.run()
    assert result.exit_code == EXIT_ABORTED
    assert [c.index for c in written()] == [0, 1] and FakeWriter.instances[0].closed
    assert bus.closed and not bus.torque


def test_abort_is_deferred_while_writing() -> None:
    stop = StopRequest()
    stop.handle_signal("SIGINT")
    stop.handle_signal("SIGINT")
    with stop.critical():
        stop.handle_signal("SIGINT")  # would raise outside the critical section
    with pytest.raises(AbortNow):
        stop.handle_signal("SIGINT")


def test_sd_notify_sequence(tmp_path: Path) -> None:
    path = str(tmp_path / "n.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(1.0)
    msgs: list[str] = []

    def drain() -> None:
        while True:
            try:
                msgs.append(sock.recv(4096).decode())
            except OSError:
                return

    reader = threading.Thread(target=drain)
    reader.start()
    bus = FakeBus()
    notifier = SdNotifier(environ={"NOTIFY_SOCKET": path})
    make_session(tmp_path, bus, poses=5, notifier=notifier).run()
    reader.join()
    sock.close()
    keys = [m.split("=", 1)[0] for m in msgs]
    assert keys.index("READY") < keys.index("STOPPING")
    assert any(m.startswith("STATUS=5/5 poses") for m in msgs)
    assert "WATCHDOG" in keys


def test_status_file_is_json_with_coverage(tmp_path: Path) -> None:
    bus = FakeBus()
    make_session(tmp_path, bus, poses=200, kind=ScheduleKind.STRATIFIED).run()
    data = json.loads(status_path(tmp_path / "run", "cube").read_text())
    assert data["completed"] == 200 and data["state"] == "done"
    # stratified: the first 200 goals hit every bucket; read-back offsets of a few ticks
    # may move a pose next to a bucket edge into the neighbour
    assert sum(1 for c in data["bucket_counts"] if c > 0) >= 190


# ------------------------------------------------------------------ damaged segments
def test_a_crc_failure_in_a_finished_segment_is_recaptured_once_and_left_alone(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """recordings/FORMAT.md: resume repairs in place only a segment whose writer died; a
    segment closed normally whose chunk fails its CRC later is left as it is (no
    ``.torn``, not rewritten) for ``nbv-rec verify`` to show, and the damaged capture is
    captured again, once, in a new segment."""
    from mcap.reader import make_reader

    from daemon.session.writer import default_writer_factory
    from recordings.mcapio import DropCause
    from recordings.reader import open_session
    from recordings.verify import verify

    def run() -> CaptureSession:
        cfg = SessionConfig(object_name="cube", out_dir=tmp_path / "out", poses=6, seed=3,
                            captures_per_segment=3, status_interval_s=0.0, fsync=False)
        rig, _ = make_rig(FakeBus())
        session = CaptureSession(cfg, rig, RigGeometry(), run_dir=tmp_path / "run",
                                 writer_factory=default_writer_factory)
        session.run()
        return session

    first = run()
    d = first.cfg.session_dir
    seg = d / "segment-00000.mcap"
    stamp = {c.index: c.stamp_ns for c in open_session(d).captures()}
    with seg.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    [chunk] = [ci for ci in summary.chunk_indexes if ci.message_start_time == stamp[1]]
    original = seg.read_bytes()
    middle = chunk.chunk_start_offset + chunk.chunk_length - chunk.compressed_size // 2
    for offset in range(middle, middle + 64):  # a flip zstd still decompresses (most do)
        data = bytearray(original)
        data[offset] ^= 0x01
        seg.write_bytes(bytes(data))
        lost = [i for s in open_session(d).report.segments for i in s.incomplete]
        # a CRC failure whose chunk still names its capture (the flip may also hit the
        # bytes that say which capture it is: then the index is unknown, "?")
        if [(i.cause, i.label()) for i in lost] == [(DropCause.CRC, "1?")]:
            break
    else:
        pytest.fail("no single-byte flip in the chunk gave a CRC failure")
    damaged = seg.read_bytes()
    before = verify(d)
    assert "missing capture indices: 1" in before.problems

    with caplog.at_level("WARNING", logger="daemon.session"):
        resumed = run()
    assert "event=damaged_segment" in caplog.text and "lost_indices=1?" in caplog.text
    assert seg.read_bytes() == damaged  # not rewritten
    assert sorted(p.name for p in d.iterdir()) == [
        "segment-00000.mcap", "segment-00001.mcap", "segment-00002.mcap"]  # no .torn
    reread = open_session(d)
    caps = list(reread.captures(dedupe=False))
    assert sorted(c.index for c in caps) == list(range(6))  # each index exactly once
    assert [(s.path.name, s.captures) for s in reread.report.segments] == [
        ("segment-00000.mcap", 2), ("segment-00001.mcap", 3), ("segment-00002.mcap", 1)]
    assert [c.index for c in caps][-1] == 1  # the new segment holds the capture taken again
    pose = resumed.schedule.pose(1)
    assert (caps[-1].goal_yaw_ticks, caps[-1].goal_pitch_ticks) == (pose.yaw_ticks,
                                                                    pose.pitch_ticks)
    res = verify(d)
    # the honest report of the damaged file, and nothing else: nothing missing, no duplicate
    assert res.problems and all(str(seg) in p for p in res.problems), res.problems
    assert any("incomplete capture 1?" in p and "CRC" in p for p in res.problems)
    assert not any("missing" in p or "recorded 2 times" in p for p in res.problems)
    # a further resume finds the session complete: nothing is captured a second time
    third = run()
    assert third.snapshot.state is DaemonState.DONE
    assert len(list(d.glob("segment-*.mcap"))) == 3 and seg.read_bytes() == damaged

"""Live view in Foxglove (``--foxglove``, daemon/live.py; issue #21 item 4).

A WebSocket client speaking the Foxglove WebSocket protocol connects, subscribes and
decodes what it receives with the recordings' reader-side ROS 2 decoder
(:class:`recordings.ros2.Decoders`, :func:`recordings.convert.points_from_msg`); the
clouds are compared with what the capture wrote. Also: the address option (exit 2,
named), a port in use (exit 2, named), a stalled viewer that never reads (publishing
never blocks), errors while publishing (logged, the capture goes on), the lazy import.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.records import Schema
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from daemon.cli import main
from daemon.live import (
    DEFAULT_HOST,
    STATUS_TOPIC,
    LiveAddress,
    LivePublisher,
    LiveViewError,
    parse_address,
)
from recordings.convert import points_from_msg
from recordings.reader import open_session
from recordings.ros2 import Decoders
from recordings.schemas import (
    POINT_FIELD_FLOAT32,
    TOPIC_CAPTURE,
    TOPIC_CLOUD,
    TOPIC_JOINT_STATES,
    TOPIC_TF,
    TOPICS_IN_WRITE_ORDER,
)
from recordings.synthetic import demo_meta, make_demo_capture
from recordings.types import Capture, CaptureStatus
from recordings.writer import SessionWriter
from tests.daemon.test_capture_sim import write_small_camera_toml

NBV_CAPTURE = str(Path(sys.executable).with_name("nbv-capture"))
# foxglove-sdk 0.30 negotiates its own subprotocol names; offering the classic one first
# as Foxglove does is what a client of either generation sends
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


# ------------------------------------------------------------------ the test client
@dataclass
class Received:
    topic: str
    log_time: int
    payload: bytes
    t_recv_ns: int


@dataclass
class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client (JSON control, binary messages)."""

    ws: ClientConnection
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # by topic
    subs: dict[int, str] = field(default_factory=dict)  # subscription id -> topic
    received: list[Received] = field(default_factory=list)

    def _handle(self, msg: str | bytes) -> None:
        if isinstance(msg, bytes):
            assert msg[0] == 0x01, f"unexpected binary opcode {msg[0]}"
            sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
            self.received.append(Received(self.subs[sub_id], log_time, msg[13:],
                                          time.time_ns()))
            return
        doc = json.loads(msg)
        if doc["op"] == "advertise":
            for ch in doc["channels"]:
                self.channels[ch["topic"]] = ch

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub_id = len(self.subs) + 1
            self.subs[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def pump(self, until: Any, timeout_s: float = 10.0) -> None:
        """Read until ``until(self)`` holds (or the server closes the connection)."""
        deadline = time.monotonic() + timeout_s
        while not until(self):
            left = deadline - time.monotonic()
            assert left > 0, f"timed out; got {[r.topic for r in self.received]}"
            try:
                self._handle(self.ws.recv(timeout=min(left, 1.0)))
            except TimeoutError:
                continue

    def pump_until_closed(self, timeout_s: float) -> None:
        """Read until the server closes the connection."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            assert left > 0, "the server did not close the connection"
            try:
                self._handle(self.ws.recv(timeout=min(left, 1.0)))
            except TimeoutError:
                continue
            except ConnectionClosed:
                return

    def of(self, topic: str) -> list[Received]:
        return [r for r in self.received if r.topic == topic]

    def decode(self, r: Received) -> Any:
        """The recordings' reader-side decoder, given the schema the server advertised."""
        ch = self.channels[r.topic]
        schema = Schema(id=int(ch["id"]), name=ch["schemaName"], encoding=ch["schemaEncoding"],
                        data=ch["schema"].encode())
        decoder = Decoders().decoder(ch["encoding"], schema)
        assert decoder is not None
        return decoder(r.payload)



@contextlib.contextmanager
def viewer(url: str, *, timeout_s: float = 30.0, want: int = 7,
           alive: Callable[[], bool] | None = None) -> Iterator[FoxgloveClient]:
    """A connected client (retrying until the server listens) that has read the
    server's info and its ``want`` channel advertisements."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ws = connect(url, subprotocols=SUBPROTOCOLS,  # type: ignore[arg-type]
                         open_timeout=5, max_size=2**28)
            break
        except OSError:
            if alive is not None:
                assert alive(), "the daemon exited before its live view listened"
            assert time.monotonic() < deadline, f"no live view at {url}"
            time.sleep(0.05)
    with ws:
        client = FoxgloveClient(ws)
        client.server_info = json.loads(ws.recv(timeout=5))
        assert client.server_info["op"] == "serverInfo"
        while len(client.channels) < want:
            client._handle(ws.recv(timeout=5))
        yield client


@pytest.fixture
def live() -> Iterator[LivePublisher]:
    with LivePublisher(LiveAddress(DEFAULT_HOST, 0), name="test") as pub:
        yield pub


def free_port() -> int:
    with socket.socket() as s:
        s.bind((DEFAULT_HOST, 0))
        port: int = s.getsockname()[1]
        return port


def check_cloud(msg: Any, expected: np.ndarray) -> None:
    """A decoded PointCloud2 holds exactly ``expected`` as float32 x, y, z."""
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, POINT_FIELD_FLOAT32, 1), ("y", 4, POINT_FIELD_FLOAT32, 1),
        ("z", 8, POINT_FIELD_FLOAT32, 1)]
    assert (msg.height, msg.width, msg.point_step) == (1, len(expected), 12)
    assert msg.header.frame_id == "camera_depth_optical_frame"
    np.testing.assert_array_equal(points_from_msg(msg), expected)


# ------------------------------------------------------------------ the address
@pytest.mark.parametrize(("text", "want"), [
    ("8765", LiveAddress("127.0.0.1", 8765)),
    ("0", LiveAddress("127.0.0.1", 0)),
    ("localhost:9000", LiveAddress("localhost", 9000)),
    ("0.0.0.0:8765", LiveAddress("0.0.0.0", 8765)),
    ("rig-pc.lan:8765", LiveAddress("rig-pc.lan", 8765)),
    ("[::1]:8765", LiveAddress("::1", 8765)),
])
def test_address_port_alone_binds_localhost(text: str, want: LiveAddress) -> None:
    assert parse_address(text) == want
    assert parse_address(text).is_loopback == (want.host in ("127.0.0.1", "localhost", "::1"))


@pytest.mark.parametrize("text", ["", "abc", "70000", "host:", ":8765", "a b:1", "1.2.3.4:-1",
                                  "http://x:1", "[::1]"])
def test_bad_address_is_refused_naming_it(text: str) -> None:
    with pytest.raises(ValueError, match=r"is not|outside") as info:
        parse_address(text)
    assert repr(text) in str(info.value)


@pytest.mark.parametrize("cmd", ["run", "serve"])
def test_bad_foxglove_option_exits_2_naming_the_value(cmd: str, tmp_path: Path) -> None:
    r = CliRunner().invoke(main, [cmd, "--sim", "--object", "bunny", "--out", str(tmp_path),
                                  "--foxglove", "rig:99999"])
    assert r.exit_code == 2, r.output
    assert "--foxglove" in r.output and "'rig:99999'" in r.output
    assert "outside 0..65535" in r.output
    assert not any(tmp_path.iterdir())  # refused before anything was opened


def test_help_lists_the_option_and_does_not_import_the_sdk() -> None:
    code = ("import sys\nfrom daemon.cli import main\n"
            "try:\n    main(['run', '--help'])\nexcept SystemExit:\n    pass\n"
            "assert 'foxglove' not in sys.modules, 'foxglove imported by --help'\n"
            "assert 'daemon.live' not in sys.modules\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    assert "--foxglove [HOST:]PORT" in r.stdout and "docs/live-view.md" in r.stdout


# ------------------------------------------------------------------ the publisher
def test_channels_carry_the_recording_topics_and_ros2_schemas(live: LivePublisher) -> None:
    with viewer(live.url) as client:
        assert client.ws.subprotocol is not None
        assert client.ws.subprotocol.startswith("foxglove.")
        for topic in TOPICS_IN_WRITE_ORDER:
            ch = client.channels[topic.name]
            assert (ch["encoding"], ch["schemaEncoding"]) == ("cdr", "ros2msg")
            assert ch["schemaName"] == topic.schema.name
            assert ch["schema"] == topic.schema.text  # the recording's definition, verbatim
        status = client.channels[STATUS_TOPIC]
        assert (status["encoding"], status["schemaEncoding"]) == ("json", "jsonschema")


def test_the_sdk_negotiates_its_own_subprotocol_name(live: LivePublisher) -> None:
    """foxglove-sdk 0.30 accepts ``foxglove.sdk.v1`` only (docs/live-view.md, protocol
    notes): a client offering just the classic name is refused."""
    with pytest.raises(InvalidStatus) as info:
        connect(live.url, subprotocols=["foxglove.websocket.v1"],  # type: ignore[list-item]
                open_timeout=5)
    assert info.value.response.status_code == 400
    with viewer(live.url) as client:
        assert client.ws.subprotocol in ("foxglove.sdk.v1", "foxglove.sdk.v1.1")
        assert client.server_info["capabilities"] == []  # read-only: no client publishing


def test_a_non_loopback_address_is_logged_as_reachable(caplog: pytest.LogCaptureFixture
                                                       ) -> None:
    caplog.set_level(logging.INFO, logger="daemon.live")
    with LivePublisher(LiveAddress("0.0.0.0", 0)) as pub:
        assert pub.url == f"ws://0.0.0.0:{pub.port}" and pub.port > 0
    warned = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "reachable from the network" in warned[0].getMessage()


def test_a_subscriber_receives_and_decodes_a_capture(live: LivePublisher,
                                                     tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    meta = demo_meta("cube", session_id="live-test")
    caps = [make_demo_capture(i, rng, object_name="cube", n_points=700) for i in range(2)]
    caps.append(make_demo_capture(2, rng, object_name="cube", status=CaptureStatus.FAILED))
    live.set_status_source(lambda: {"object_name": "cube", "completed": 3})
    with viewer(live.url) as client:
        client.subscribe(TOPIC_CLOUD.name, TOPIC_CAPTURE.name, TOPIC_JOINT_STATES.name,
                         TOPIC_TF.name, STATUS_TOPIC)
        time.sleep(0.3)  # the subscription reaches the server
        with SessionWriter(tmp_path / "s", meta) as inner:
            writer = live.wrap_writer(inner, meta)
            for cap in caps:
                writer.write_capture(cap)
        client.pump(lambda c: len(c.of(TOPIC_CAPTURE.name)) == 3 and c.of(STATUS_TOPIC))
    recorded = {c.index: c for c in open_session(tmp_path / "s").captures()}
    clouds = client.of(TOPIC_CLOUD.name)
    assert len(clouds) == 2  # the failed capture has no cloud, as in the recording
    for r in clouds:
        msg = client.decode(r)
        index = (r.log_time - 1_700_000_000_000_000_000) // 10**9  # demo stamps
        assert r.log_time == caps[index].stamp_ns
        check_cloud(msg, recorded[index].points_m)  # what the writer wrote
        assert len(msg.data) == 12 * 700
    states = [client.decode(r) for r in client.of(TOPIC_CAPTURE.name)]
    assert [(s.index, s.status, s.point_count, s.session_id) for s in states] == [
        (0, 0, 700, "live-test"), (1, 0, 700, "live-test"), (2, 1, 0, "live-test")]
    joints = [client.decode(r) for r in client.of(TOPIC_JOINT_STATES.name)]
    assert [list(j.name) for j in joints] == [["yaw", "pitch"]] * 3
    tf = client.decode(client.of(TOPIC_TF.name)[0])
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [
        ("object", "rig"), ("rig", "camera_depth_optical_frame")]
    assert json.loads(client.of(STATUS_TOPIC)[-1].payload) == {"object_name": "cube",
                                                               "completed": 3}
    assert live.stats.published == 3 and live.stats.failed == 0


def test_without_a_viewer_nothing_is_encoded(live: LivePublisher,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    import recordings.convert

    calls = []
    monkeypatch.setattr(recordings.convert, "capture_to_messages",
                        lambda *a: calls.append(a) or [])
    rng = np.random.default_rng(0)
    for i in range(5):
        live.publish(make_demo_capture(i, rng), demo_meta())
    time.sleep(0.3)
    assert calls == [] and live.stats.published == 0 and live.stats.failed == 0


def test_a_stalled_viewer_never_blocks_publishing(live: LivePublisher) -> None:
    """A client that subscribes to everything and never reads: every publish() returns at
    once, the publisher thread is not stuck (it keeps handing messages to the server, which
    drops the oldest), and a second viewer still gets the newest cloud."""
    rng = np.random.default_rng(1)
    meta = demo_meta()
    big = make_demo_capture(0, rng, n_points=200_000)  # 2.4 MB per cloud
    calls = []
    with viewer(live.url) as stalled:
        stalled.subscribe(*[t.name for t in TOPICS_IN_WRITE_ORDER])
        time.sleep(0.3)
        for i in range(150):  # 360 MB of clouds for a viewer that reads nothing
            cap = Capture(**{**big.__dict__, "index": i, "stamp_ns": big.stamp_ns + i})
            t0 = time.perf_counter()
            live.publish(cap, meta)
            calls.append(time.perf_counter() - t0)
            time.sleep(0.002)
        deadline = time.monotonic() + 20
        while live.stats.published + live.stats.dropped < 150:
            assert time.monotonic() < deadline, live.stats  # the thread is not blocked
            time.sleep(0.05)
        assert max(calls) < 0.01, max(calls)
        assert live.stats.failed == live.stats.unwatched == 0  # the stalled one stays on
        with viewer(live.url) as fresh:
            fresh.subscribe(TOPIC_CLOUD.name)
            time.sleep(0.3)
            last = make_demo_capture(999, rng, n_points=321)
            live.publish(last, meta)
            fresh.pump(lambda c: bool(c.of(TOPIC_CLOUD.name)))
            check_cloud(fresh.decode(fresh.of(TOPIC_CLOUD.name)[-1]), last.points_m)
        stalled.ws.close_socket()  # no closing handshake behind megabytes never read


def test_publishing_errors_are_logged_and_the_capture_goes_on(
        live: LivePublisher, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    import recordings.ros2

    def broken(schema: object) -> Any:
        raise RuntimeError("encoder exploded")

    monkeypatch.setattr(recordings.ros2, "encoder_for", broken)
    rng = np.random.default_rng(2)
    meta = demo_meta()
    caplog.set_level(logging.WARNING, logger="daemon.live")
    with viewer(live.url) as client:
        client.subscribe(TOPIC_CLOUD.name)
        time.sleep(0.3)
        with SessionWriter(tmp_path / "s", meta) as inner:
            writer = live.wrap_writer(inner, meta)
            for i in range(30):
                writer.write_capture(make_demo_capture(i, rng, n_points=50))
                time.sleep(0.01)  # let the publisher thread fail on each one
    assert [c.index for c in open_session(tmp_path / "s").captures()] == list(range(30))
    deadline = time.monotonic() + 5
    while live.active:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    text = caplog.text
    assert "event=live_view_error n=1" in text and "encoder exploded" in text
    assert "event=live_view_disabled after=20" in text
    assert live.stats.failed == 20
    live.publish(make_demo_capture(99, rng), meta)  # a disabled live view ignores it


def test_port_in_use_is_a_config_error_naming_the_port() -> None:
    with socket.socket() as taken:
        taken.bind((DEFAULT_HOST, 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        pub = LivePublisher(LiveAddress(DEFAULT_HOST, port))
        with pytest.raises(LiveViewError, match=rf"127\.0\.0\.1:{port}: .*in use"):
            pub.start()
        pub.close()


# ------------------------------------------------------------------ end to end
def _daemon(tmp_path: Path, *args: str) -> subprocess.Popen[bytes]:
    log = (tmp_path / "daemon.log").open("ab")
    return subprocess.Popen([NBV_CAPTURE, "-v", *args], stdout=log, stderr=log)


@pytest.mark.slow
def test_run_with_port_in_use_exits_2_before_capturing(tmp_path: Path) -> None:
    cam = write_small_camera_toml(tmp_path / "cam.toml")
    with socket.socket() as taken:
        taken.bind((DEFAULT_HOST, 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        r = subprocess.run(
            [NBV_CAPTURE, "run", "--sim", "--object", "bunny", "--poses", "3", "--out",
             str(tmp_path / "out"), "--camera-config", str(cam), "--runtime-dir",
             str(tmp_path / "run"), "--no-progress", "--foxglove", f"127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2, r.stderr
    assert f"--foxglove 127.0.0.1:{port}" in r.stderr and "in use" in r.stderr
    assert not list((tmp_path / "out").rglob("segment-*.mcap"))


@pytest.mark.slow
def test_run_publishes_its_captures_live(tmp_path: Path) -> None:
    """``nbv-capture run --sim --foxglove``: a viewer connected during the run receives
    clouds identical to the recording's, the capture messages, joint states, TF, and the
    status; the run is not disturbed."""
    cam = write_small_camera_toml(tmp_path / "cam.toml")
    port = free_port()
    out = tmp_path / "out"
    proc = _daemon(tmp_path, "run", "--sim", "--object", "bunny", "--poses", "25", "--seed",
                   "5", "--out", str(out), "--camera-config", str(cam), "--sim-speed", "30",
                   "--runtime-dir", str(tmp_path / "run"), "--no-progress", "--no-fsync",
                   "--foxglove", f"127.0.0.1:{port}")
    try:
        with viewer(f"ws://127.0.0.1:{port}", timeout_s=60,
                    alive=lambda: proc.poll() is None) as client:
            client.subscribe(TOPIC_CLOUD.name, TOPIC_CAPTURE.name, TOPIC_JOINT_STATES.name,
                             TOPIC_TF.name, STATUS_TOPIC)
            client.pump_until_closed(timeout_s=120)  # the server stops when the run ends
        assert proc.wait(timeout=60) == 0, (tmp_path / "daemon.log").read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    log = (tmp_path / "daemon.log").read_text()
    assert f"live view: ws://127.0.0.1:{port}" in log
    recorded = {c.stamp_ns: c for c in open_session(out / "bunny" / "uniform-seed5").captures()}
    assert len(recorded) == 25
    states = [client.decode(r) for r in client.of(TOPIC_CAPTURE.name)]
    clouds = client.of(TOPIC_CLOUD.name)
    assert len(clouds) >= 5, f"only {len(clouds)} clouds received"
    for r in clouds:
        cap = recorded[r.log_time]  # the message time is the capture's stamp
        check_cloud(client.decode(r), cap.points_m)
    for s in states:
        cap = recorded[s.header.stamp.sec * 10**9 + s.header.stamp.nanosec]
        assert (s.index, s.point_count, s.yaw_ticks) == (cap.index, len(cap.points_m),
                                                         cap.yaw_ticks)
        assert s.session_id == "uniform-seed5"
    assert len(client.of(TOPIC_JOINT_STATES.name)) == len(states)
    status = [json.loads(r.payload) for r in client.of(STATUS_TOPIC)]
    assert status and status[-1]["object_name"] == "bunny" and status[-1]["planned"] == 25
    assert status[-1]["state"] in ("stopping", "done")
    latency_ms = sorted((r.t_recv_ns - r.log_time) / 1e6 for r in clouds)
    print(f"grab-to-viewer latency: median {latency_ms[len(latency_ms) // 2]:.1f} ms, "
          f"max {latency_ms[-1]:.1f} ms over {len(latency_ms)} clouds")
    assert "event=live_view_closed" in log


@pytest.mark.slow
def test_serve_publishes_each_recorded_capture(tmp_path: Path) -> None:
    from tests.daemon.test_serve import Line

    cam = write_small_camera_toml(tmp_path / "cam.toml")
    port = free_port()
    sock = Path(tempfile_dir()) / "rig.sock"
    proc = _daemon(tmp_path, "serve", "--sim", "--object", "bunny", "--out",
                   str(tmp_path / "out"), "--socket", str(sock), "--camera-config", str(cam),
                   "--sim-speed", "50", "--foxglove", f"127.0.0.1:{port}")
    try:
        with viewer(f"ws://127.0.0.1:{port}", timeout_s=60,
                    alive=lambda: proc.poll() is None) as v:
            v.subscribe(TOPIC_CLOUD.name, TOPIC_CAPTURE.name, STATUS_TOPIC)
            deadline = time.monotonic() + 60
            while not sock.exists():
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.05)
            c = Line(sock)
            assert c.rq("hello", client="test")["ok"]
            opened = c.rq("open", episode="ep-live")
            replies = [c.rq("capture", yaw_ticks=y, pitch_ticks=2048) for y in (800, 2400)]
            assert all(r["ok"] for r in replies), replies
            v.pump(lambda v: len(v.of(TOPIC_CLOUD.name)) == 2 and any(
                json.loads(r.payload).get("captures") == 2 for r in v.of(STATUS_TOPIC)))
            c.rq("bye")
            c.close()
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    recorded = {cap.index: cap for cap in open_session(Path(opened["session_dir"])).captures()}
    states = [v.decode(r) for r in v.of(TOPIC_CAPTURE.name)]
    assert [(s.index, s.session_id, s.point_count) for s in states] == [
        (i, "ep-live", r["point_count"]) for i, r in enumerate(replies)]
    for r, s in zip(v.of(TOPIC_CLOUD.name), states, strict=True):
        check_cloud(v.decode(r), recorded[s.index].points_m)


def tempfile_dir() -> str:
    import tempfile

    return tempfile.mkdtemp(prefix="nbv-live-")  # short: AF_UNIX paths max 107 bytes

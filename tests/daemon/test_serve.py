"""``nbv-capture serve`` on the emulated rig, as a subprocess: the protocol
(recordings/PROTOCOL.md), one client at a time, limits refused before a move, a client
vanishing mid-request, a fuzz of malformed lines, SIGTERM, TCP with a token."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from recordings.layout import list_segments
from recordings.verify import verify
from tests.daemon.test_capture_sim import write_small_camera_toml

OBJECT = "perforated_cube"
NBV_CAPTURE = str(Path(sys.executable).with_name("nbv-capture"))


def capture_messages(session_dir: Path) -> list[Any]:
    """Every /topo_nbv/capture message of a session, decoded by mcap's own ROS 2 reader."""
    out = []
    for seg in list_segments(session_dir):
        with seg.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages(topics=["/topo_nbv/capture"]):
                assert channel.topic == "/topo_nbv/capture"
                out.append(msg)
    return out


class Line:
    """A JSON-lines connection to the server."""

    def __init__(self, path: Path, timeout_s: float = 30.0) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.sock.connect(str(path))
        self.f = self.sock.makefile("rwb")

    def send_raw(self, data: bytes) -> None:
        self.f.write(data)
        self.f.flush()

    def read(self) -> dict[str, Any]:
        raw = self.f.readline()
        assert raw, "server closed the connection"
        doc: dict[str, Any] = json.loads(raw)
        return doc

    def rq(self, cmd: str, **args: Any) -> dict[str, Any]:
        self.send_raw(json.dumps({"v": 1, "cmd": cmd, **args}).encode() + b"\n")
        return self.read()

    def close(self) -> None:
        self.f.close()
        self.sock.close()


class Server:
    def __init__(self, root: Path, *extra: str, env: dict[str, str] | None = None) -> None:
        self.root = root
        self.sock_dir = Path(tempfile.mkdtemp(prefix="nbv-test-"))
        self.socket = self.sock_dir / "rig.sock"
        self.out = root / "out"
        cam = write_small_camera_toml(root / "cam.toml")
        self.log = root / "serve.log"
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(
                [NBV_CAPTURE, "-v", "serve", "--sim", "--object", OBJECT, "--out",
                 str(self.out), "--socket", str(self.socket), "--camera-config", str(cam),
                 "--sim-speed", "50", *extra], stdout=log, stderr=log,
                env={**os.environ, **(env or {})})
        deadline = time.monotonic() + 90
        while not self.socket.exists():
            assert self.proc.poll() is None, self.log.read_text()
            assert time.monotonic() < deadline, "server did not listen"
            time.sleep(0.05)

    def client(self) -> Line:
        """A greeted connection (retried while the server still ends the previous one)."""
        deadline = time.monotonic() + 30
        while True:
            try:
                c = Line(self.socket)
                if c.rq("hello", client="test")["ok"]:
                    return c
            except OSError:
                pass
            assert time.monotonic() < deadline, "the server takes no new client"
            time.sleep(0.05)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(60)
        shutil.rmtree(self.sock_dir, ignore_errors=True)
        return code


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(tmp_path_factory.mktemp("serve"))
    yield srv
    srv.stop()


def test_protocol_round_trip_records_captures_with_the_episode_id(server: Server) -> None:
    c = Line(server.socket)
    first = c.rq("status")
    assert first["ok"] is False and first["error"]["code"] == "not_greeted"
    hello = c.rq("hello", client="test")
    assert hello["protocol"] == 1 and hello["object"] == OBJECT and hello["sim"] is True
    assert hello["limits"] == {"yaw_ticks": [0, 4095], "pitch_ticks": [1024, 3072]}
    assert hello["intrinsics"]["width"] == 320
    assert c.rq("capture")["error"]["code"] == "no_episode"
    opened = c.rq("open", episode="ep-round-trip")
    assert opened["next_index"] == 0 and opened["captures"] == []
    moved = c.rq("move", yaw_ticks=1500, pitch_ticks=2300)
    assert moved["ok"] and abs(moved["yaw_ticks"] - 1500) <= 5 and moved["duration_s"] > 0
    caps = [c.rq("capture", yaw_ticks=y, pitch_ticks=2048) for y in (500, 1500)]
    caps.append(c.rq("capture"))  # where it is
    assert [r["index"] for r in caps] == [0, 1, 2]
    assert all(r["ok"] and r["status"] == "ok" and r["point_count"] > 100 for r in caps)
    assert caps[2]["goal_yaw_ticks"] == caps[1]["yaw_ticks"]
    cloud = caps[0]["cloud"]
    import base64

    pts = np.frombuffer(base64.b64decode(cloud["data"]), "<f4").reshape(cloud["shape"])
    assert pts.shape == (caps[0]["point_count"], 3) and np.isfinite(pts).all()
    fetched = c.rq("fetch", index=0)
    assert fetched["cloud"]["data"] == cloud["data"]  # the recording holds what was sent
    status = c.rq("status")
    assert status["episode"] == "ep-round-trip" and status["captures"] == 3
    assert c.rq("bye")["bye"] is True
    c.close()
    session = Path(opened["session_dir"])
    time.sleep(0.5)  # the server finishes the segment after the client is gone
    msgs = capture_messages(session)
    assert [m.index for m in msgs] == [0, 1, 2]
    assert {m.session_id for m in msgs} == {"ep-round-trip"}
    report = verify(session)
    assert report.ok, report


def test_goal_outside_the_limits_is_refused_before_anything_moves(server: Server) -> None:
    c = server.client()
    c.rq("open", episode="ep-limits")
    at = c.rq("move", yaw_ticks=2000, pitch_ticks=2000)
    for goal in ({"yaw_ticks": 2000, "pitch_ticks": 900}, {"yaw_ticks": 5000, "pitch_ticks": 2000},
                 {"yaw_ticks": -1, "pitch_ticks": 2000}):
        for cmd in ("move", "capture"):
            r = c.rq(cmd, **goal)
            assert r["error"]["code"] == "out_of_limits", r
            assert "outside the configured limits" in r["error"]["message"]
    status = c.rq("status")
    assert status["pose"] == [at["yaw_ticks"], at["pitch_ticks"]]  # never moved
    assert status["captures"] == 0  # nothing recorded
    c.rq("bye")
    c.close()


def test_second_client_gets_busy_and_a_vanished_client_leaves_a_parked_rig(
        server: Server) -> None:
    c = server.client()
    c.rq("open", episode="ep-vanish")
    c.rq("capture", yaw_ticks=3000, pitch_ticks=2500)
    other = Line(server.socket)
    busy = other.read()
    assert busy["ok"] is False and busy["error"]["code"] == "busy"
    other.close()
    # a capture request, then the client is gone before the reply
    c.send_raw(json.dumps({"cmd": "capture", "yaw_ticks": 1000, "pitch_ticks": 2000}).encode()
               + b"\n")
    c.sock.shutdown(socket.SHUT_RDWR)
    c.close()
    d = server.client()  # the next client gets in once the server has parked
    status = d.rq("status")
    assert status["state"] == "idle" and status["pose"] is None  # episode closed, parked
    reopened = d.rq("open", episode="ep-vanish")
    assert [x["index"] for x in reopened["captures"]] == [0, 1]  # the vanished one is kept
    d.rq("bye")
    d.close()
    time.sleep(0.5)
    assert verify(Path(reopened["session_dir"])).ok


def _fuzz_lines(rng: np.random.Generator, n: int) -> list[bytes]:
    """Malformed requests of every kind (none contains a newline of its own)."""
    good_cmds = ["hello", "status", "open", "move", "capture", "fetch", "park", "bye"]
    kinds = []
    for k in range(n):
        kind = k % 10
        if kind == 0:  # bad JSON
            base = json.dumps({"cmd": rng.choice(good_cmds), "yaw_ticks": 10})
            cut = int(rng.integers(1, len(base)))
            kinds.append(base[:cut].encode())
        elif kind == 1:  # wrong types
            val = [None, "12", 1.5, True, [1], {"a": 1}][int(rng.integers(0, 6))]
            kinds.append(json.dumps({"cmd": "move", "yaw_ticks": val, "pitch_ticks": 2000})
                         .encode())
        elif kind == 2:  # huge numbers
            big = int(rng.choice([2**31, 2**63, 10**400, -(2**40)]))
            kinds.append(json.dumps({"cmd": "capture", "yaw_ticks": big,
                                     "pitch_ticks": 2000}).encode())
        elif kind == 3:  # unknown commands and arguments
            kinds.append(json.dumps({"cmd": f"x{int(rng.integers(10**6))}"}).encode()
                         if k % 20 < 10 else json.dumps({"cmd": "status", "bogus": 1}).encode())
        elif kind == 4:  # binary garbage
            data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            kinds.append(data.replace(b"\n", b" ").replace(b"\r", b" ") or b"\x00")
        elif kind == 5:  # not an object / constants JSON does not have
            kinds.append([b"[1,2,3]", b"42", b'"cmd"', b"null", b'{"cmd":"move","yaw_ticks":NaN,'
                          b'"pitch_ticks":1e999}', b'{"cmd":"capture","yaw_ticks":Infinity}']
                         [int(rng.integers(0, 6))])
        elif kind == 6:  # deep nesting
            depth = int(rng.integers(500, 30000))
            kinds.append(b"[" * depth + b"]" * depth)
        elif kind == 7:  # oversized lines
            kinds.append(b'{"cmd":"status","pad":"' + b"a" * int(rng.integers(70_000, 200_000))
                         + b'"}')
        elif kind == 8:  # bad versions and ids
            kinds.append(json.dumps([{"v": 2, "cmd": "status"}, {"v": "1", "cmd": "status"},
                                     {"cmd": "status", "id": [1]}, {"cmd": "status", "id": True},
                                     {"cmd": 5}][int(rng.integers(0, 5))]).encode())
        else:  # commands with bad arguments (would touch the rig if accepted)
            kinds.append(json.dumps([
                {"cmd": "open", "episode": "../etc"}, {"cmd": "open", "episode": ""},
                {"cmd": "open", "episode": 7}, {"cmd": "fetch", "index": 99999},
                {"cmd": "capture", "yaw_ticks": 100}, {"cmd": "capture", "cloud": "zip"},
                {"cmd": "move", "yaw_ticks": 2000}, {"cmd": "move", "yaw_ticks": 2000,
                                                     "pitch_ticks": 99999},
                {"cmd": "park", "now": True}, {"cmd": "bye", "x": 1},
            ][int(rng.integers(0, 10))]).encode())
    return kinds


def test_fuzz_of_malformed_lines_is_answered_and_disturbs_nothing(server: Server) -> None:
    rng = np.random.default_rng(18)
    lines = _fuzz_lines(rng, 600)
    c = server.client()
    opened = c.rq("open", episode="ep-fuzz")
    c.rq("capture", yaw_ticks=1200, pitch_ticks=2100)
    pose = c.rq("status")["pose"]
    codes: dict[str, int] = {}
    for n, line in enumerate(lines):
        c.send_raw(line + b"\n")
        r = c.read()
        assert r["ok"] is False, (n, line[:80], r)
        assert r["error"]["message"], r
        codes[r["error"]["code"]] = codes.get(r["error"]["code"], 0) + 1
        if n % 97 == 0:  # some connections simply vanish mid-line, then come back
            c.send_raw(b'{"cmd":"sta')
            c.close()
            c = server.client()
            c.rq("open", episode="ep-fuzz")
    assert set(codes) >= {"bad_json", "bad_request", "unknown_command", "too_long",
                          "out_of_limits", "version", "no_capture"}, codes
    status = c.rq("status")
    assert status["captures"] == 1, status  # nothing recorded by the fuzz
    assert status["pose"] in (pose, None)  # not moved (None: parked after a vanished client)
    good = c.rq("capture", yaw_ticks=2500, pitch_ticks=2000)
    assert good["ok"] and good["index"] == 1
    c.rq("bye")
    c.close()
    time.sleep(0.5)
    session = Path(opened["session_dir"])
    assert verify(session).ok
    assert [m.index for m in capture_messages(session)] == [0, 1]


@pytest.mark.slow
def test_sigterm_closes_the_episode_and_removes_the_socket(tmp_path: Path) -> None:
    notify_dir = Path(tempfile.mkdtemp(prefix="nbv-notify-"))
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_dir / "n.sock"))
    notify.settimeout(0.2)
    srv = Server(tmp_path, env={"NOTIFY_SOCKET": str(notify_dir / "n.sock"),
                                "WATCHDOG_USEC": "1000000"})
    c = srv.client()
    opened = c.rq("open", episode="ep-term")
    c.rq("capture", yaw_ticks=800, pitch_ticks=2000)
    time.sleep(1.2)  # idle: the watchdog is still pinged
    code = srv.stop()  # with the client still connected
    assert code == 0
    assert not srv.socket.exists()
    c.close()
    msgs = []
    while True:
        try:
            msgs.append(notify.recv(4096).decode())
        except OSError:
            break
    notify.close()
    shutil.rmtree(notify_dir, ignore_errors=True)
    text = "\n".join(msgs)
    assert "READY=1" in text and "STATUS=serving unix://" in text
    assert "WATCHDOG=1" in text and "STOPPING=1" in text
    assert "episode ep-term: 1 capture(s)" in text
    log = srv.log.read_text()
    assert "event=episode_closed episode=ep-term captures=1" in log
    assert verify(Path(opened["session_dir"])).ok


@pytest.mark.slow
def test_tcp_needs_a_token_and_checks_it(tmp_path: Path) -> None:
    token = tmp_path / "token"
    token.write_text("s3cret-token-0123456789\n")
    token.chmod(0o600)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    r = subprocess.run([NBV_CAPTURE, "serve", "--sim", "--object", OBJECT, "--listen",
                        f"tcp://127.0.0.1:{port}"], check=False, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "--token-file" in r.stderr
    cam = write_small_camera_toml(tmp_path / "cam.toml")
    proc = subprocess.Popen([NBV_CAPTURE, "serve", "--sim", "--object", OBJECT, "--out",
                             str(tmp_path / "out"), "--camera-config", str(cam), "--listen",
                             f"tcp://127.0.0.1:{port}", "--token-file", str(token)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                s = socket.create_connection(("127.0.0.1", port), 5)
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.1)
        f = s.makefile("rwb")

        def rq(doc: dict[str, Any]) -> dict[str, Any]:
            f.write(json.dumps(doc).encode() + b"\n")
            f.flush()
            out: dict[str, Any] = json.loads(f.readline())
            return out

        assert rq({"cmd": "hello"})["error"]["code"] == "unauthorized"
        assert rq({"cmd": "hello", "token": "wrong"})["error"]["code"] == "unauthorized"
        assert rq({"cmd": "status"})["error"]["code"] == "not_greeted"
        assert rq({"cmd": "hello", "token": "s3cret-token-0123456789"})["ok"]
        assert rq({"cmd": "status"})["ok"]
        s.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0


def test_an_episode_held_by_another_process_and_a_second_server_are_refused(
        server: Server, tmp_path: Path) -> None:
    from daemon.running import session_lock_for

    with session_lock_for(server.out / OBJECT / "ep-held"):
        c = server.client()
        r = c.rq("open", episode="ep-held")
        assert r["error"]["code"] == "locked" and "in use by PID" in r["error"]["message"]
        c.rq("bye")
        c.close()
    cam = write_small_camera_toml(tmp_path / "cam.toml")
    second = subprocess.run([NBV_CAPTURE, "serve", "--sim", "--object", OBJECT, "--out",
                             str(tmp_path / "out"), "--socket", str(server.socket),
                             "--camera-config", str(cam)],
                            check=False, capture_output=True, text=True, timeout=120)
    assert second.returncode == 75, second.stderr
    assert "another server is listening" in second.stderr
    assert server.proc.poll() is None and server.socket.exists()  # the first one serves on
    d = server.client()
    assert d.rq("status")["ok"]
    d.rq("bye")
    d.close()

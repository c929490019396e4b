"""Client side of the rig protocol (recordings/PROTOCOL.md), and the emulated server.

:class:`RigClient` speaks the JSON-lines protocol over a Unix socket (``unix:///path``)
or TCP (``tcp://host:port``, with a token). Every failure is a :class:`RigError`:
:class:`RigConnectionError` when the server is gone (closed socket, reset, timeout) and
:class:`RigRequestError` (with the protocol's error ``code``) when it refuses a request.

:class:`SimServer` starts ``nbv-capture serve --sim`` in a subprocess (the trainer
imports nothing of the daemon) and waits until its socket answers ``hello``.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.errors import TrainerError

PROTOCOL_VERSION = 1


class RigError(TrainerError):
    """Root of the explorer's rig errors."""


class RigConnectionError(RigError):
    """The server is not there or went away (socket closed, reset, timed out)."""


class RigRequestError(RigError):
    """The server refused a request; ``code`` is the protocol's error code."""

    def __init__(self, code: str, message: str, reply: dict[str, Any]) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.reply = reply


class _HelloLostError(RigConnectionError):
    """The connection closed during ``hello`` (a busy server sends its reply and closes
    before reading the request)."""


@dataclass(frozen=True)
class CaptureReply:
    """A ``capture`` or ``fetch`` reply: the recorded capture and its cloud."""

    episode: str
    index: int
    segment: str | None
    ok: bool
    failure_reason: str
    goal_yaw_ticks: int
    goal_pitch_ticks: int
    yaw_ticks: int
    pitch_ticks: int
    move_duration_s: float
    points_m: NDArray[np.float32]  # camera frame
    timing: dict[str, float]


def decode_cloud(field: dict[str, Any] | None) -> NDArray[np.float32]:
    if not field:
        return np.zeros((0, 3), dtype=np.float32)
    if field.get("dtype") != "<f4":
        raise RigError(f"unsupported cloud dtype {field.get('dtype')!r}")
    n = int(field["shape"][0])
    data = base64.b64decode(field["data"])
    if len(data) != 12 * n:
        raise RigError(f"cloud of {n} points carries {len(data)} bytes, not {12 * n}")
    return np.frombuffer(data, dtype="<f4").reshape(n, 3).astype(np.float32)


def parse_capture(doc: dict[str, Any]) -> CaptureReply:
    return CaptureReply(
        episode=str(doc.get("episode")), index=int(doc["index"]), segment=doc.get("segment"),
        ok=doc.get("status") == "ok", failure_reason=str(doc.get("failure_reason", "")),
        goal_yaw_ticks=int(doc["goal_yaw_ticks"]), goal_pitch_ticks=int(doc["goal_pitch_ticks"]),
        yaw_ticks=int(doc["yaw_ticks"]), pitch_ticks=int(doc["pitch_ticks"]),
        move_duration_s=float(doc.get("move_duration_s", 0.0)),
        points_m=decode_cloud(doc.get("cloud")), timing=dict(doc.get("timing") or {}))


class RigClient:
    """One connection to a rig server (context manager: ``bye`` and close on exit)."""

    def __init__(self, url: str, *, token: str | None = None, timeout_s: float = 120.0,
                 busy_wait_s: float = 15.0) -> None:
        self.url = url
        self.token = token
        self.timeout_s = timeout_s
        self.busy_wait_s = busy_wait_s  # retry a 'busy' server this long (it may be parking
        # after its previous client)
        self._sock: socket.socket | None = None
        self._file: Any = None
        self._next_id = 0
        self.hello: dict[str, Any] = {}

    def connect(self) -> dict[str, Any]:
        """Connect and greet; returns the ``hello`` reply (rig, limits, intrinsics). A
        ``busy`` server is retried for ``busy_wait_s``."""
        deadline = time.monotonic() + self.busy_wait_s
        while True:
            try:
                return self._connect_once()
            except RigRequestError as exc:
                self._drop()
                if exc.code != "busy" or time.monotonic() >= deadline:
                    raise
            except _HelloLostError:  # closed during the greeting: a busy server's close
                self._drop()
                if time.monotonic() >= deadline:
                    raise
            except RigConnectionError:
                self._drop()
                raise
            time.sleep(0.2)

    def _drop(self) -> None:
        for f in (self._file, self._sock):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass
        self._file = self._sock = None

    def _connect_once(self) -> dict[str, Any]:
        try:
            if self.url.startswith("unix://"):
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                sock.settimeout(self.timeout_s)
                sock.connect(self.url[len("unix://"):])
            elif self.url.startswith("tcp://"):
                host, _, port = self.url[len("tcp://"):].rpartition(":")
                sock = socket.create_connection((host.strip("[]"), int(port)), self.timeout_s)
            else:
                raise RigError(f"rig address {self.url!r} is neither unix:///PATH nor "
                               "tcp://HOST:PORT")
        except (OSError, ValueError) as exc:
            raise RigConnectionError(f"cannot connect to {self.url}: {exc}") from exc
        self._sock = sock
        self._file = sock.makefile("rwb")
        args: dict[str, Any] = {"client": "nbv-train explore"}
        if self.token is not None:
            args["token"] = self.token
        try:
            self.hello = self.request("hello", **args)
        except RigConnectionError as exc:
            raise _HelloLostError(str(exc)) from exc
        return self.hello

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one request and wait for its reply; RigRequestError when refused."""
        if self._file is None:
            raise RigConnectionError(f"not connected to {self.url}")
        self._next_id += 1
        line = json.dumps({"v": PROTOCOL_VERSION, "id": self._next_id, "cmd": cmd, **args})
        try:
            self._file.write(line.encode() + b"\n")
            self._file.flush()
            raw = self._file.readline()
        except OSError as exc:  # reset, broken pipe, timeout
            raise RigConnectionError(f"{cmd}: connection to {self.url} lost: {exc}") from exc
        if not raw:
            raise RigConnectionError(f"{cmd}: the server at {self.url} closed the connection "
                                     "(killed or stopped?)")
        try:
            doc = json.loads(raw)
        except ValueError as exc:
            raise RigError(f"{cmd}: the server's reply is not JSON: {exc}") from exc
        if not isinstance(doc, dict):
            raise RigError(f"{cmd}: the server's reply is not a JSON object")
        if not doc.get("ok"):
            err = doc.get("error") or {}
            raise RigRequestError(str(err.get("code", "unknown")),
                                  str(err.get("message", "")), doc)
        return doc

    def capture(self, yaw_ticks: int | None = None, pitch_ticks: int | None = None
                ) -> CaptureReply:
        goal = {} if yaw_ticks is None else {"yaw_ticks": int(yaw_ticks),
                                             "pitch_ticks": int(pitch_ticks or 0)}
        return parse_capture(self.request("capture", cloud="inline", **goal))

    def fetch(self, index: int) -> CaptureReply:
        return parse_capture(self.request("fetch", index=index, cloud="inline"))

    def close(self) -> None:
        if self._file is not None:
            try:
                self.request("bye")
            except RigError:
                pass
        self._drop()

    def __enter__(self) -> RigClient:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies (Linux prctl PR_SET_PDEATHSIG)."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def _capture_command() -> list[str]:
    """``nbv-capture`` of this environment (the console script next to the interpreter)."""
    exe = Path(sys.executable).with_name("nbv-capture")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("nbv-capture")
    if found:
        return [found]
    return [sys.executable, "-m", "daemon.cli"]


def _last_line(path: Path | None) -> str:
    """The last non-empty line of a log (e.g. the server's refusal naming a missing
    extra), or ""."""
    if path is None:
        return ""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    return next((ln.strip() for ln in reversed(lines) if ln.strip()), "")[:300]


class SimServer:
    """``nbv-capture serve --sim`` in a subprocess, for ``explore --sim`` and tests."""

    def __init__(self, object_name: str, out_dir: Path, socket_path: Path, *,
                 extra_args: Sequence[str] = (), log_path: Path | None = None,
                 start_timeout_s: float = 120.0) -> None:
        self.object_name = object_name
        self.out_dir = Path(out_dir)
        self.socket_path = Path(socket_path)
        self.extra_args = list(extra_args)
        self.log_path = log_path
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"unix://{self.socket_path}"

    def start(self) -> SimServer:
        cmd = [*_capture_command(), "-v", "serve", "--sim", "--object", self.object_name,
               "--out", str(self.out_dir), "--socket", str(self.socket_path),
               *self.extra_args]
        log_path = self.log_path if self.log_path is not None else Path(os.devnull)
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with log_path.open("ab") as log:
            # its own session (a Ctrl-C of the explorer does not reach it: the explorer
            # stops it), and SIGTERM when the explorer dies, even by SIGKILL
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                                         start_new_session=True,
                                         preexec_fn=_die_with_parent)  # noqa: PLW1509 (no threads yet)
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            code = self.proc.poll()
            if code is not None:
                where = f"; see {self.log_path}" if self.log_path else ""
                said = _last_line(self.log_path)
                raise RigConnectionError(f"the emulated rig server exited with code {code} "
                                         f"before listening{where}"
                                         + (f" (its last words: {said})" if said else ""))
            if self.socket_path.exists():
                try:
                    with RigClient(self.url, timeout_s=5.0, busy_wait_s=0.0):
                        return self
                except RigRequestError as exc:
                    if exc.code != "busy":
                        raise
                except RigConnectionError:
                    pass
            time.sleep(0.1)
        self.close()
        raise RigConnectionError(f"the emulated rig server did not listen on "
                                 f"{self.socket_path} within {self.start_timeout_s:g} s")

    def close(self, timeout_s: float = 30.0) -> int | None:
        """SIGTERM (the server parks and closes the episode), then wait."""
        proc, self.proc = self.proc, None
        if proc is None:
            return None
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                return proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                return proc.wait()
        return proc.returncode

    def __enter__(self) -> SimServer:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

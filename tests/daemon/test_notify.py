"""sd_notify: datagrams on $NOTIFY_SOCKET (path and abstract), watchdog rate limit."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from daemon.notify import SdNotifier


def parse(datagram: bytes) -> dict[str, str]:
    return dict(line.split("=", 1) for line in datagram.decode().split("\n"))


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    yield sock, path
    sock.close()


def test_messages_arrive_on_a_path_socket(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    with SdNotifier(environ={"NOTIFY_SOCKET": path}) as n:
        assert n.enabled
        assert n.ready(status="connected")
        msg = parse(sock.recv(4096))
        assert msg == {"READY": "1", "STATUS": "connected", "MAINPID": str(os.getpid())}
        assert n.status("12/60 poses, 0.10 s/pose, ETA 5s")
        assert parse(sock.recv(4096)) == {"STATUS": "12/60 poses, 0.10 s/pose, ETA 5s"}
        assert n.watchdog(force=True)
        assert parse(sock.recv(4096)) == {"WATCHDOG": "1"}
        assert n.stopping("parking\nrig")
        assert parse(sock.recv(4096)) == {"STOPPING": "1", "STATUS": "parking rig"}


def test_abstract_socket_names_start_with_at() -> None:
    name = f"nbv-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        n = SdNotifier(environ={"NOTIFY_SOCKET": "@" + name})
        assert n.status("hello")
        assert parse(sock.recv(4096)) == {"STATUS": "hello"}
        n.close()
    finally:
        sock.close()


def test_watchdog_is_rate_limited_to_half_the_interval(
    notify_socket: tuple[socket.socket, str],
) -> None:
    sock, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "60000000", "WATCHDOG_PID": str(os.getpid())}
    n = SdNotifier(environ=env)
    assert n.watchdog_interval_s == 60.0
    assert n.watchdog()
    assert not n.watchdog()  # within 30 s of the last ping
    assert parse(sock.recv(4096)) == {"WATCHDOG": "1"}
    sock.setblocking(False)
    with pytest.raises(BlockingIOError):
        sock.recv(4096)
    n.close()


def test_watchdog_usec_for_another_pid_is_ignored() -> None:
    n = SdNotifier(environ={"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000000",
                            "WATCHDOG_PID": "1"})
    assert n.watchdog_interval_s is None


def test_without_notify_socket_everything_is_a_no_op() -> None:
    n = SdNotifier(environ={})
    assert not n.enabled
    assert not n.ready() and not n.status("x") and not n.watchdog() and not n.stopping()


def test_a_vanished_socket_does_not_raise(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    n = SdNotifier(environ={"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert not n.status("x")
    assert not n.status("y")
    assert sum("sd_notify" in r.message for r in caplog.records) == 1  # warned once

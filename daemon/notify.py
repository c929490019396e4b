"""The systemd notification protocol (sd_notify), spoken directly.

systemd passes a datagram socket in ``$NOTIFY_SOCKET`` (a path, or an abstract socket
name starting with ``@``). A notification is one datagram of newline-separated
``KEY=VALUE`` lines. No systemd Python binding is needed; outside systemd (variable
unset) every call is a no-op.

Messages used by the daemon: ``READY=1`` once the rig is connected, ``STATUS=...`` with
progress, ``WATCHDOG=1`` from the capture loop (rate-limited to half of the
``$WATCHDOG_USEC`` interval), ``STOPPING=1`` when shutting down.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger(__name__)

SEND_TIMEOUT_S = 0.2


class SdNotifier:
    """Sends sd_notify datagrams to ``$NOTIFY_SOCKET`` (no-op when it is unset).

    Errors sending a notification are logged once and otherwise ignored: the capture
    must not stop because the service manager went away.
    """

    def __init__(
        self,
        socket_path: str | None = None,
        *,
        watchdog_usec: int | None = None,
        environ: Mapping[str, str] | None = None,
    ) -> None:
        env = os.environ if environ is None else environ
        path = socket_path if socket_path is not None else env.get("NOTIFY_SOCKET", "")
        self._address: str | bytes | None = None
        if path:
            self._address = ("\0" + path[1:]) if path.startswith("@") else path
        self._sock: socket.socket | None = None
        self._warned = False
        if watchdog_usec is None:
            watchdog_usec = _watchdog_usec_from_env(env)
        self.watchdog_interval_s: float | None = (
            watchdog_usec / 1e6 if watchdog_usec and watchdog_usec > 0 else None
        )
        self._last_ping = -float("inf")

    @property
    def enabled(self) -> bool:
        return self._address is not None

    # ------------------------------------------------------------------ protocol
    def notify(self, **fields: str | int) -> bool:
        """Send one datagram with ``KEY=VALUE`` lines; True when it was sent."""
        if self._address is None:
            return False
        lines = []
        for key, value in fields.items():
            text = str(value).replace("\n", " ")
            lines.append(f"{key}={text}")
        payload = ("\n".join(lines)).encode("utf-8")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                # never stall the capture loop on a slow reader (full datagram queue)
                self._sock.settimeout(SEND_TIMEOUT_S)
            self._sock.sendto(payload, self._address)
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %r failed: %s (further failures not logged)",
                            self._address, exc)
                self._warned = True
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        fields: dict[str, str | int] = {"READY": 1}
        if status is not None:
            fields["STATUS"] = status
        fields["MAINPID"] = os.getpid()
        return self.notify(**fields)

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text)

    def watchdog(self, *, force: bool = False) -> bool:
        """``WATCHDOG=1``, at most every half watchdog interval (unless forced).

        Without ``$WATCHDOG_USEC`` (watchdog not configured) pings go out at most once
        a second, which is harmless.
        """
        if self._address is None:
            return False
        now = time.monotonic()
        min_gap = self.watchdog_interval_s / 2 if self.watchdog_interval_s else 1.0
        if not force and now - self._last_ping < min_gap:
            return False
        self._last_ping = now
        return self.notify(WATCHDOG=1)

    def stopping(self, status: str | None = None) -> bool:
        fields: dict[str, str | int] = {"STOPPING": 1}
        if status is not None:
            fields["STATUS"] = status
        return self.notify(**fields)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SdNotifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _watchdog_usec_from_env(env: Mapping[str, str]) -> int | None:
    """``$WATCHDOG_USEC`` when it is meant for this process (``$WATCHDOG_PID``)."""
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        return int(raw)
    except ValueError:
        return None

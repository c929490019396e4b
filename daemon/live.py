"""Live view in Foxglove: the captures of ``run`` and ``serve`` published as they happen.

``--foxglove [HOST:]PORT`` starts a Foxglove WebSocket server (the foxglove-sdk package,
imported only when the option is given) and publishes every capture's messages on the
recording's own channels, with the recording's ROS 2 schemas and CDR encoding
(:func:`recordings.convert.capture_to_messages` and :func:`recordings.ros2.encoder_for`,
the encoders the segment writer uses): ``/joint_states``, ``/tf``, ``/topo_nbv/cloud``,
``/camera/depth/camera_info``, ``/camera/depth/image_rect_raw`` and ``/topo_nbv/capture``.
The daemon's progress (the ``nbv-capture status`` document) goes to ``/topo_nbv/status``
as JSON once a second when it changes. See docs/live-view.md.

Never in the way of the capture
    :meth:`LivePublisher.publish` only hands the capture to the publisher's own thread
    (a queue of :data:`QUEUE_DEPTH`; when full the oldest waiting capture is dropped and
    counted) and returns: it never blocks and never raises. That thread encodes only the
    channels a viewer subscribed to (nothing at all without a viewer) and gives the bytes
    to the server, which buffers at most ``backlog`` messages per client and drops the
    oldest for a slow client. An error while publishing is logged and the capture goes
    on; after :data:`MAX_CONSECUTIVE_FAILURES` errors in a row the live view is switched
    off (logged), the capture still goes on.

Only a bad address or a port that cannot be bound stops the daemon, at start-up, before
the rig moves (:class:`LiveViewError`, a configuration error: exit 2).
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol

from daemon.errors import ConfigError

if TYPE_CHECKING:
    from recordings.types import Capture, SessionMeta

log = logging.getLogger("daemon.live")

DEFAULT_HOST = "127.0.0.1"
STATUS_TOPIC = "/topo_nbv/status"
STATUS_SCHEMA: dict[str, Any] = {"title": "topo_nbv/DaemonStatus", "type": "object"}
QUEUE_DEPTH = 2  # captures waiting for the publisher thread; older ones are dropped
CLOSE_LINGER_S = 0.5  # on close, with a viewer: time for the server to send what it holds
DEFAULT_BACKLOG = 32  # messages buffered per viewer by the server (about 5 captures)
MAX_CONSECUTIVE_FAILURES = 20
SDK_REQUIREMENT = "foxglove-sdk>=0.30,<0.31"

_ADDRESS_RE = re.compile(
    r"^(?:(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?):)?"
    r"(?P<port>\d{1,5})$")


class LiveViewError(ConfigError):
    """The live view cannot start (bad ``--foxglove`` address, port in use, no SDK)."""


# ------------------------------------------------------------------ address
@dataclass(frozen=True)
class LiveAddress:
    """Where the live view listens. Port 0: a free port chosen by the system."""

    host: str = DEFAULT_HOST
    port: int = 8765

    @property
    def is_loopback(self) -> bool:
        return self.host in ("127.0.0.1", "::1", "localhost") or self.host.startswith("127.")

    def url(self, port: int | None = None) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port if port is None else port}"


def parse_address(text: str) -> LiveAddress:
    """``PORT`` (on localhost), ``HOST:PORT`` or ``[IPV6]:PORT``. Raises ValueError naming
    ``text``."""
    m = _ADDRESS_RE.match(text.strip())
    if m is None:
        raise ValueError(f"{text!r} is not [HOST:]PORT (e.g. 8765, 127.0.0.1:8765, "
                         "0.0.0.0:8765 or [::1]:8765)")
    port = int(m["port"])
    if port > 65535:
        raise ValueError(f"{text!r}: port {port} is outside 0..65535")
    host = m["host"].strip("[]") if m["host"] else DEFAULT_HOST
    return LiveAddress(host, port)


# ------------------------------------------------------------------ publisher
class _Sink(Protocol):  # the part of foxglove.Channel used here
    def has_sinks(self) -> bool: ...
    def log(self, msg: Any, *, log_time: int | None = None) -> None: ...
    def close(self) -> None: ...


StatusSource = Callable[[], Mapping[str, Any] | None]


@dataclass
class LiveStats:
    """What the publisher did (logged when it closes)."""

    submitted: int = 0
    published: int = 0  # captures whose messages went to at least one viewer
    unwatched: int = 0  # taken from the queue while no viewer subscribed (not encoded)
    dropped: int = 0  # replaced in the queue by a newer capture
    failed: int = 0
    status_sent: int = 0
    latencies_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=1000))
    """Time from ``publish()`` to the messages handed to the server, last 1,000."""


class LivePublisher:
    """The Foxglove WebSocket server of one daemon (context manager; :meth:`start` once,
    :meth:`close` when done)."""

    def __init__(self, address: LiveAddress, *, name: str = "nbv-capture",
                 backlog: int = DEFAULT_BACKLOG, status_interval_s: float = 1.0) -> None:
        self.address = address
        self.name = name
        self.backlog = backlog
        self.status_interval_s = status_interval_s
        self.stats = LiveStats()
        self.port = 0
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, _Sink] = {}
        self._status_channel: _Sink | None = None
        self._status_source: StatusSource | None = None
        self._queue: collections.deque[tuple[Capture, SessionMeta, float]] = \
            collections.deque(maxlen=QUEUE_DEPTH)
        self._cond = threading.Condition()
        self._closing = False
        self._disabled = False
        self._consecutive_failures = 0
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return self.address.url(self.port)

    @property
    def active(self) -> bool:
        return self._thread is not None and not self._disabled and not self._closing

    # ------------------------------------------------------------ lifecycle
    def start(self) -> LivePublisher:
        """Bind the server and advertise the channels. Raises :class:`LiveViewError`."""
        if self._thread is not None:
            raise RuntimeError("LivePublisher.start() called twice")
        try:
            import foxglove
        except ImportError as exc:
            raise LiveViewError(f"--foxglove needs the foxglove-sdk package ({exc}); install "
                                f"it with: pip install '{SDK_REQUIREMENT}'") from exc
        from recordings.ros2 import MESSAGE_ENCODING, SCHEMA_ENCODING
        from recordings.schemas import TOPICS_IN_WRITE_ORDER

        with contextlib.suppress(Exception):  # route the SDK's own log lines into logging
            foxglove.set_log_level(logging.WARNING)
        # the context must outlive the server: once it is collected, the channels are no
        # longer advertised
        self._context = context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.address.host, port=self.address.port,
                context=context, message_backlog_size=self.backlog)
        except Exception as exc:  # the SDK raises RuntimeError("FoxgloveError: ...")
            text = str(exc).removeprefix("FoxgloveError: ")
            hint = (" (another nbv-capture or Foxglove bridge listening? choose another "
                    "--foxglove port)" if "in use" in text.lower() else "")
            raise LiveViewError(f"--foxglove {self.address.host}:{self.address.port}: cannot "
                                f"serve the live view: {text}{hint}") from exc
        try:
            self.port = int(self._server.port)
            for topic in TOPICS_IN_WRITE_ORDER:
                schema = foxglove.Schema(name=topic.schema.name, encoding=SCHEMA_ENCODING,
                                         data=topic.schema.text.encode())
                self._channels[topic.name] = foxglove.Channel(
                    topic.name, schema=schema, message_encoding=MESSAGE_ENCODING,
                    context=context)
            self._status_channel = foxglove.Channel(STATUS_TOPIC, schema=STATUS_SCHEMA,
                                                    context=context)
        except BaseException:
            self._stop_server()
            raise
        self._thread = threading.Thread(target=self._run, name="nbv-live-view", daemon=True)
        self._thread.start()
        if self.address.is_loopback:
            log.info("event=live_view url=%s topics=%d", self.url, len(self._channels) + 1)
        else:
            log.warning("event=live_view url=%s topics=%d (reachable from the network: anyone "
                        "who can reach this port sees the rig's data, unencrypted)", self.url,
                        len(self._channels) + 1)
        return self

    def close(self) -> None:
        """Publish what is queued (briefly), stop the thread and the server. Idempotent."""
        with self._cond:
            if self._closing:
                return
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                log.warning("event=live_view_close_timeout (publisher thread still busy)")
            elif self._watched():
                # the server sends on its own threads and stopping it drops what a viewer
                # has not received yet: the last captures and the final status are worth
                # a moment at the end of a session
                time.sleep(CLOSE_LINGER_S)
        self._stop_server()
        s = self.stats
        if self._thread is not None:
            log.info("event=live_view_closed submitted=%d published=%d unwatched=%d "
                     "dropped=%d failed=%d", s.submitted, s.published, s.unwatched, s.dropped,
                     s.failed)

    def _watched(self) -> bool:
        channels = [*self._channels.values(), self._status_channel]
        try:
            return any(ch is not None and ch.has_sinks() for ch in channels)
        except Exception:  # pragma: no cover - defensive: closing must not fail
            return False

    def _stop_server(self) -> None:
        server, self._server = self._server, None
        self._context = None
        channels = [*self._channels.values(), self._status_channel]
        self._channels, self._status_channel = {}, None
        for ch in channels:
            if ch is not None:
                with contextlib.suppress(Exception):
                    ch.close()
        if server is not None:
            try:
                server.stop()
            except Exception as exc:
                log.warning("event=live_view_stop_failed error=%r", str(exc))

    def __enter__(self) -> LivePublisher:
        return self if self._thread is not None else self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------ inputs
    def set_status_source(self, source: StatusSource | None) -> None:
        """A function returning the daemon's status document (JSON-able), polled by the
        publisher thread every ``status_interval_s``; it must be cheap and thread-safe
        (read an immutable snapshot)."""
        self._status_source = source

    def publish(self, capture: Capture, meta: SessionMeta) -> None:
        """Queue ``capture`` for the viewers (``meta`` gives its rig, session id and
        intrinsics, as the writer's). Never blocks, never raises."""
        try:
            with self._cond:
                if self._closing or self._disabled or self._thread is None:
                    return
                if len(self._queue) == self._queue.maxlen:
                    self.stats.dropped += 1
                self._queue.append((capture, meta, time.perf_counter()))
                self.stats.submitted += 1
                self._cond.notify()
        except Exception as exc:  # pragma: no cover - defensive: never break the capture
            log.warning("event=live_view_publish_failed error=%r", str(exc))

    def wrap_writer(self, writer: CaptureWriterLike, meta: SessionMeta) -> PublishingWriter:
        """``writer`` whose every capture is also published (see :class:`PublishingWriter`)."""
        return PublishingWriter(writer, self, meta)

    # ------------------------------------------------------------ the thread
    def _run(self) -> None:
        last_status_t = -float("inf")
        last_status: Any = None
        while True:
            with self._cond:
                if not self._queue and not self._closing:
                    self._cond.wait(timeout=self.status_interval_s)
                item = self._queue.popleft() if self._queue else None
                closing = self._closing and not self._queue
            if item is not None and not self._disabled:
                self._guarded(self._send_capture, *item)
            now = time.monotonic()
            if (closing or now - last_status_t >= self.status_interval_s) \
                    and not self._disabled:
                last_status_t = now
                last_status = self._guarded(self._send_status, last_status, resets=False) \
                    or last_status
            if closing:
                return

    def _guarded(self, fn: Callable[..., Any], *args: Any, resets: bool = True) -> Any:
        """``fn(*args)``, an exception logged and counted; a success of a capture
        (``resets``) clears the count of consecutive failures."""
        try:
            result = fn(*args)
        except Exception as exc:
            self.stats.failed += 1
            self._consecutive_failures += 1
            n = self._consecutive_failures
            if n == 1 or n % 100 == 0:
                log.warning("event=live_view_error n=%d error=%r (the capture goes on)", n,
                            f"{type(exc).__name__}: {exc}")
            if n >= MAX_CONSECUTIVE_FAILURES:
                self._disabled = True
                log.error("event=live_view_disabled after=%d consecutive errors; last=%r "
                          "(the capture goes on without the live view)", n,
                          f"{type(exc).__name__}: {exc}")
            return None
        if resets:
            self._consecutive_failures = 0
        return result

    def _send_capture(self, capture: Capture, meta: SessionMeta, queued_t: float) -> None:
        from recordings.convert import capture_to_messages
        from recordings.ros2 import encoder_for

        channels = self._channels
        wanted = {name for name, ch in channels.items() if ch.has_sinks()}
        if not wanted:
            self.stats.unwatched += 1
            return  # nobody is watching: encode nothing
        for m in capture_to_messages(capture, meta.rig, meta.session_id, meta.intrinsics):
            if m.topic.name in wanted:
                data = encoder_for(m.topic.schema)(m.message)
                channels[m.topic.name].log(data, log_time=capture.stamp_ns)
        self.stats.published += 1
        self.stats.latencies_s.append(time.perf_counter() - queued_t)

    def _send_status(self, last: Any) -> Any:
        source, channel = self._status_source, self._status_channel
        if source is None or channel is None:
            return None
        doc = source()
        if doc is None:
            return None
        doc = dict(doc)
        if doc == last or not channel.has_sinks():
            return doc
        channel.log(json.dumps(doc).encode(), log_time=time.time_ns())
        self.stats.status_sent += 1
        return doc


class CaptureWriterLike(Protocol):
    def write_capture(self, capture: Capture) -> None: ...
    def close(self) -> None: ...


class PublishingWriter:
    """A capture writer that also publishes each capture live: the capture is handed to
    the publisher (non-blocking) first, then written by the wrapped writer, so a viewer
    sees it without waiting for the fsync."""

    def __init__(self, inner: CaptureWriterLike, publisher: LivePublisher,
                 meta: SessionMeta) -> None:
        self.inner = inner
        self.publisher = publisher
        self.meta = meta

    def write_capture(self, capture: Capture) -> None:
        self.publisher.publish(capture, self.meta)
        self.inner.write_capture(capture)

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str) -> Any:  # e.g. segment_path of a SessionWriter
        return getattr(self.inner, name)

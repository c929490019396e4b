"""The rig server: one client at a time over a Unix socket (or TCP with a token).

The main thread owns the rig and the recording and serves the active client's requests
one by one; an acceptor thread answers any further connection with a ``busy`` reply and
closes it. When the active client says ``bye``, closes its end or disappears mid-request,
the episode's segment is finished (summary, footer) and the rig parked, so the next
client finds a parked rig and a recording that verifies. SIGTERM/SIGINT finish the
request in flight, then the server closes the episode, parks and switches torque off
(through :func:`daemon.running.running_rig`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hmac
import json
import logging
import os
import queue
import shutil
import socket
import stat
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daemon import __version__
from daemon.errors import DaemonError, MotorError
from daemon.rig import describe
from daemon.running import RunningRig, session_lock_for
from daemon.schedule import Pose
from daemon.serve.protocol import (
    CLOUD_MODES,
    MAX_LINE_BYTES,
    PROTOCOL_VERSION,
    ProtocolError,
    Request,
    check_known,
    cloud_field,
    encode_line,
    get_int,
    get_str,
    parse_request,
    reply_error,
    reply_ok,
)
from daemon.session.episode import EpisodeError, LiveSession, LiveSessionConfig
from daemon.session.resume import SessionMismatchError
from recordings.errors import RecordingError
from recordings.types import CameraIntrinsics, Capture

if TYPE_CHECKING:
    from daemon.live import LivePublisher

log = logging.getLogger("daemon.serve")

POLL_S = 0.25  # how often the loops look at the stop flag and ping the watchdog


class ServeError(DaemonError):
    """The server cannot listen (socket path in use, bad address, permissions)."""


@dataclass(frozen=True)
class ServeConfig:
    """Where to listen and where episodes are recorded (options of ``serve``)."""

    out_dir: Path
    socket_path: Path | None = None  # Unix socket (the default transport)
    tcp_host: str | None = None  # --listen tcp://HOST:PORT (needs a token)
    tcp_port: int = 0
    token: bytes | None = None
    socket_group: str | None = None
    socket_mode: int = 0o660
    max_captures: int = 1000  # per episode (its planned_poses)
    captures_per_segment: int = 1  # finished at once: a kill leaves finished segments
    fsync: bool = True
    idle_timeout_s: float = 0.0  # drop a client silent this long (0: never)

    def __post_init__(self) -> None:
        if (self.socket_path is None) == (self.tcp_host is None):
            raise ServeError("give exactly one of a Unix socket path and a TCP address")
        if self.tcp_host is not None and not self.token:
            raise ServeError("TCP needs a token (--token-file)")
        if not 0 <= self.tcp_port <= 65535:
            raise ServeError(f"TCP port {self.tcp_port} is outside 0..65535")
        if self.max_captures < 1:
            raise ServeError(f"--max-captures must be >= 1, got {self.max_captures}")


@dataclass
class _Episode:
    session: LiveSession
    lock: Any  # daemon.lock.FileLock


class _ClientGoneError(Exception):
    """The client closed its end or the connection broke."""


class RigServer:
    """Serves one :class:`RunningRig` (see module doc). Use :meth:`run` once."""

    def __init__(self, cfg: ServeConfig, running: RunningRig, *,
                 live: LivePublisher | None = None) -> None:
        self.cfg = cfg
        self.running = running
        self.live = live  # --foxglove: every recorded capture is also published live
        self.rig = running.rig
        self.stop = running.stop
        self.prepared = running.prepared
        self.geometry = running.prepared.geometry
        self._listener: socket.socket | None = None
        self._incoming: queue.Queue[socket.socket] = queue.Queue()
        self._lock = threading.Lock()
        self._active = False
        self._closing = threading.Event()
        self._episode: _Episode | None = None
        self._pose: tuple[int, int] | None = None
        self._moved = False
        self._started = time.monotonic()
        self.address = ""
        self.intrinsics: CameraIntrinsics | None = None
        self.clients_served = 0
        self.requests_served = 0
        # the live view's status: refreshed by this (main) thread after each request and
        # read by the publisher's thread, which must not walk the episode's captures
        self._live_status: dict[str, Any] = self.status_fields()
        if live is not None:
            live.set_status_source(lambda: self._live_status)

    # ------------------------------------------------------------ listening
    def listen(self) -> str:
        """Bind and listen; returns the address (``unix:///path`` or ``tcp://h:p``)."""
        cfg = self.cfg
        if cfg.socket_path is not None:
            path = Path(cfg.socket_path)
            self._remove_stale(path)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                old = os.umask(0o777 & ~cfg.socket_mode)
                try:
                    sock.bind(str(path))
                finally:
                    os.umask(old)
                path.chmod(cfg.socket_mode)
                if cfg.socket_group:
                    shutil.chown(path, group=cfg.socket_group)
            except (OSError, LookupError) as exc:
                raise ServeError(f"cannot listen on {path}: {exc}") from exc
            self.address = f"unix://{path}"
        else:
            assert cfg.tcp_host is not None
            try:
                sock = socket.create_server((cfg.tcp_host, cfg.tcp_port), reuse_port=False)
            except OSError as exc:
                raise ServeError(f"cannot listen on tcp://{cfg.tcp_host}:{cfg.tcp_port}: "
                                 f"{exc}") from exc
            host, port = sock.getsockname()[:2]
            self.address = f"tcp://{host}:{port}"
        sock.listen(8)
        sock.settimeout(POLL_S)
        self._listener = sock
        return self.address

    @staticmethod
    def _remove_stale(path: Path) -> None:
        """A socket file left by a dead server is removed; a live one is refused."""
        try:
            st = path.lstat()
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise ServeError(f"{path} exists and is not a socket; refusing to replace it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(1.0)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink(missing_ok=True)  # nobody listens: stale
            return
        finally:
            probe.close()
        raise ServeError(f"another server is listening on {path}")

    # ------------------------------------------------------------ main loop
    def run(self) -> int:
        """Connect the rig, listen, serve until SIGTERM/SIGINT. Returns the exit code."""
        self.intrinsics = self.rig.connect()
        self.stop.on_abort(self.rig.abort)
        if self._listener is None:
            self.listen()
        acceptor = threading.Thread(target=self._accept_loop, name="nbv-serve-accept",
                                    daemon=True)
        acceptor.start()
        self.running.notifier.ready(status=f"serving {self.address}")
        log.info("event=serving address=%s object=%s rig=%s pid=%d", self.address,
                 self.prepared.object_name, self.prepared.rig_label, os.getpid())
        try:
            while not self.stop.stop_requested:
                self.running.notifier.watchdog()
                try:
                    conn = self._incoming.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                self._serve_client(conn)
        finally:
            self.running.notifier.stopping(status=f"stopping ({self.stop.reason or 'error'})")
            self._closing.set()
            acceptor.join(timeout=2 * POLL_S + 1)
            self._close_listener()
            self._end_episode()
        log.info("event=stopped reason=%r clients=%d requests=%d", self.stop.reason,
                 self.clients_served, self.requests_served)
        return 130 if self.stop.abort_requested else 0

    def _close_listener(self) -> None:
        sock, self._listener = self._listener, None
        if sock is not None:
            sock.close()
        if self.cfg.socket_path is not None:
            with contextlib.suppress(OSError):
                Path(self.cfg.socket_path).unlink()

    def _accept_loop(self) -> None:
        listener = self._listener
        assert listener is not None
        while not self._closing.is_set():
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._closing.is_set():
                    return
                time.sleep(POLL_S)
                continue
            with self._lock:
                if not self._active and self._incoming.empty():
                    self._active = True
                    self._incoming.put(conn)
                    continue
            self._send_busy(conn)

    @staticmethod
    def _send_busy(conn: socket.socket) -> None:
        with contextlib.suppress(OSError):
            conn.settimeout(1.0)
            conn.sendall(encode_line(reply_error(
                None, "busy", "the rig is serving another client; try again later")))
        conn.close()

    # ------------------------------------------------------------ one client
    def _serve_client(self, conn: socket.socket) -> None:
        self.clients_served += 1
        log.info("event=client_connected n=%d", self.clients_served)
        conn.settimeout(POLL_S)
        buf = bytearray()
        discarding = False
        greeted = False
        last_seen = time.monotonic()
        try:
            while not self.stop.stop_requested:
                self.running.notifier.watchdog()
                try:
                    data = conn.recv(65536)
                except TimeoutError:
                    idle = self.cfg.idle_timeout_s
                    if idle and time.monotonic() - last_seen > idle:
                        self._send(conn, reply_error(None, "timeout",
                                                     f"no request for {idle:g} s; closing"))
                        return
                    continue
                except OSError as exc:
                    raise _ClientGoneError(describe(exc)) from exc
                if not data:
                    raise _ClientGoneError("closed by the client")
                last_seen = time.monotonic()
                buf += data
                while True:
                    nl = buf.find(b"\n")
                    if nl < 0:
                        if len(buf) > MAX_LINE_BYTES:
                            if not discarding:
                                self._send(conn, self._too_long(len(buf)))
                            discarding = True
                            buf.clear()
                        break
                    line = bytes(buf[:nl])
                    del buf[:nl + 1]
                    if discarding:  # the end of an oversized line: already answered
                        discarding = False
                        continue
                    if len(line) > MAX_LINE_BYTES:
                        self._send(conn, self._too_long(len(line)))
                        continue
                    reply, greeted, done = self._handle_line(line.rstrip(b"\r"), greeted)
                    self._live_status = self.status_fields()
                    self._send(conn, reply)
                    if done:
                        return
        except _ClientGoneError as exc:
            log.info("event=client_gone reason=%r", str(exc))
        finally:
            conn.close()
            self._end_client()
            with self._lock:
                self._active = False

    @staticmethod
    def _too_long(n: int) -> dict[str, Any]:
        return reply_error(None, "too_long", f"request line of {n}+ bytes exceeds the limit "
                                             f"of {MAX_LINE_BYTES} bytes; line discarded")

    @staticmethod
    def _send(conn: socket.socket, doc: dict[str, Any]) -> None:
        data = encode_line(doc)
        conn.settimeout(30.0)
        try:
            conn.sendall(data)
        except OSError as exc:
            raise _ClientGoneError(f"sending the reply: {describe(exc)}") from exc
        finally:
            conn.settimeout(POLL_S)

    def _end_client(self) -> None:
        """The client is gone: finish the episode's segment, park the rig."""
        self._end_episode()
        if self._moved and not self.stop.abort_requested:
            self.rig.park()
            self._moved = False
            self._pose = None
            log.info("event=parked reason=client_gone")
        self._live_status = self.status_fields()

    def _end_episode(self) -> None:
        ep, self._episode = self._episode, None
        if ep is None:
            return
        try:
            ep.session.close()
        except (RecordingError, OSError) as exc:
            log.error("event=episode_close_failed episode=%s error=%r",
                      ep.session.cfg.episode_id, describe(exc))
        finally:
            ep.lock.release()
        log.info("event=episode_closed episode=%s captures=%d", ep.session.cfg.episode_id,
                 len(ep.session.captures))

    # ------------------------------------------------------------ requests
    def _handle_line(self, line: bytes, greeted: bool) -> tuple[dict[str, Any], bool, bool]:
        """(reply, greeted, close the connection)."""
        self.requests_served += 1
        req_id: Any = None
        try:
            if not line.strip():
                raise ProtocolError("bad_json", "empty request line")
            req = parse_request(line)
            req_id = req.id
            if req.cmd == "hello":
                return self._hello(req), True, False
            if not greeted:
                raise ProtocolError("not_greeted", "send 'hello' first")
            if req.cmd == "bye":
                check_known(req.args, (), "bye")
                return reply_ok(req_id, bye=True), greeted, True
            handler = getattr(self, f"_cmd_{req.cmd}")
            reply: dict[str, Any] = handler(req)
            return reply, greeted, False
        except ProtocolError as exc:
            return reply_error(req_id, exc.code, exc.message), greeted, False
        except (RecordingError, EpisodeError, OSError) as exc:
            log.error("event=request_failed error=%r", describe(exc))
            self._end_episode()  # the segment is finished as far as it goes
            return reply_error(req_id, "write_failed", describe(exc)), greeted, False
        except DaemonError as exc:
            log.error("event=request_failed error=%r", describe(exc))
            return reply_error(req_id, "rig_error", describe(exc)), greeted, False
        except Exception as exc:  # a bug must not take the rig server down: report it
            log.exception("event=internal_error error=%r", describe(exc))
            return reply_error(req_id, "internal", describe(exc)), greeted, False

    def _hello(self, req: Request) -> dict[str, Any]:
        check_known(req.args, ("client", "token"), "hello")
        get_str(req.args, "client", required=False)
        token = get_str(req.args, "token", required=False)
        if self.cfg.token is not None and (
                token is None or not hmac.compare_digest(token.encode(), self.cfg.token)):
            raise ProtocolError("unauthorized", "missing or wrong token")
        g = self.geometry
        return reply_ok(
            req.id, protocol=PROTOCOL_VERSION, server=f"topo-nbv-daemon {__version__}",
            object=self.prepared.object_name, sim=self.prepared.options.sim,
            seed=self.prepared.seed, rig=json.loads(g.to_json()),
            intrinsics=dataclasses.asdict(self.intrinsics) if self.intrinsics else None,
            limits={"yaw_ticks": [g.yaw.min_ticks, g.yaw.max_ticks],
                    "pitch_ticks": [g.pitch.min_ticks, g.pitch.max_ticks]},
            max_line_bytes=MAX_LINE_BYTES, max_captures=self.cfg.max_captures,
            out_dir=str(Path(self.cfg.out_dir).resolve()))

    def _cmd_status(self, req: Request) -> dict[str, Any]:
        check_known(req.args, (), "status")
        return reply_ok(req.id, **self.status_fields())

    def status_fields(self) -> dict[str, Any]:
        """The server's state (the ``status`` reply; also the live view's status)."""
        ep = self._episode
        return {
            "state": "episode" if ep else "idle",
            "pose": list(self._pose) if self._pose else None,
            "episode": ep.session.cfg.episode_id if ep else None,
            "captures": len(ep.session.captures) if ep else 0,
            "next_index": ep.session.next_index if ep else None,
            "uptime_s": round(time.monotonic() - self._started, 3),
            "clients": self.clients_served, "pid": os.getpid()}

    def _cmd_open(self, req: Request) -> dict[str, Any]:
        from daemon.lock import LockHeldError

        check_known(req.args, ("episode",), "open")
        episode_id = get_str(req.args, "episode")
        assert episode_id is not None
        self._end_episode()
        p = self.prepared
        cfg = LiveSessionConfig(
            object_name=p.object_name, out_dir=self.cfg.out_dir, episode_id=episode_id,
            seed=p.seed, max_captures=self.cfg.max_captures,
            captures_per_segment=self.cfg.captures_per_segment, fsync=self.cfg.fsync,
            sim=p.options.sim, attachments=p.attachments, extra=p.extra)
        lock = session_lock_for(cfg.session_dir)
        try:
            lock.acquire()
        except LockHeldError as exc:
            raise ProtocolError("locked", str(exc)) from None
        try:
            session = LiveSession(cfg, self.geometry, self.intrinsics)
            recorded = session.open()
        except SessionMismatchError as exc:
            lock.release()
            raise ProtocolError("mismatch", str(exc)) from None
        except BaseException:
            lock.release()
            raise
        self._episode = _Episode(session, lock)
        log.info("event=episode_opened episode=%s dir=%s captures=%d", episode_id,
                 cfg.session_dir, len(recorded))
        return reply_ok(req.id, episode=episode_id, session_dir=str(cfg.session_dir.resolve()),
                        next_index=session.next_index,
                        captures=[r.__dict__ for r in recorded])

    def _goal(self, req: Request, *, required: bool) -> Pose | None:
        yaw = get_int(req.args, "yaw_ticks", required=required)
        pitch = get_int(req.args, "pitch_ticks", required=required)
        if (yaw is None) != (pitch is None):
            raise ProtocolError("bad_request", "give both 'yaw_ticks' and 'pitch_ticks' or "
                                               "neither")
        if yaw is None or pitch is None:
            return None
        g = self.geometry
        for name, value, ax in (("yaw_ticks", yaw, g.yaw), ("pitch_ticks", pitch, g.pitch)):
            if not ax.min_ticks <= value <= ax.max_ticks:
                raise ProtocolError("out_of_limits", f"{name} = {value} is outside the "
                                    f"configured limits {ax.min_ticks}..{ax.max_ticks}")
        return Pose(yaw, pitch)

    def _cmd_move(self, req: Request) -> dict[str, Any]:
        check_known(req.args, ("yaw_ticks", "pitch_ticks"), "move")
        goal = self._goal(req, required=True)
        assert goal is not None
        self._moved = True
        try:
            move = self.rig.move(goal)
        except MotorError as exc:
            self._pose = None
            raise ProtocolError("move_failed", f"move to ({goal.yaw_ticks}, "
                                f"{goal.pitch_ticks}): {describe(exc)}") from None
        self._pose = (move.yaw_ticks, move.pitch_ticks)
        return reply_ok(req.id, yaw_ticks=move.yaw_ticks, pitch_ticks=move.pitch_ticks,
                        reached_tolerance=move.reached_tolerance, duration_s=move.duration_s)

    def _current_pose(self) -> Pose:
        if self._pose is None:
            try:
                self._pose = self.rig.bus.read_positions()
            except MotorError as exc:
                raise ProtocolError("move_failed", f"reading the pose: {describe(exc)}") \
                    from None
        return Pose(*self._pose)

    def _cmd_capture(self, req: Request) -> dict[str, Any]:
        check_known(req.args, ("yaw_ticks", "pitch_ticks", "cloud"), "capture")
        goal = self._goal(req, required=False)
        mode = get_str(req.args, "cloud", required=False, choices=CLOUD_MODES,
                       default="inline")
        ep = self._episode
        if ep is None:
            raise ProtocolError("no_episode", "open an episode first ('open')")
        index = ep.session.next_index
        if index >= self.cfg.max_captures:
            raise ProtocolError("episode_full", f"episode {ep.session.cfg.episode_id} holds "
                                f"{index} captures, the limit (--max-captures)")
        self._moved = True
        target = goal if goal is not None else self._current_pose()
        result = self.rig.view(target)
        if result.aborted or self.stop.abort_requested:
            raise ProtocolError("aborted", "the capture was aborted by a signal; not recorded")
        capture = result.to_capture(index, self.prepared.object_name)
        self._pose = (capture.yaw_ticks, capture.pitch_ticks) if result.move else None
        t0 = time.perf_counter()
        with self.stop.critical():
            segment = ep.session.write(capture)
        write_s = time.perf_counter() - t0
        if self.live is not None:  # non-blocking; never raises
            self.live.publish(capture, ep.session.build_meta())
        self.running.notifier.watchdog()
        self.running.notifier.status(f"episode {ep.session.cfg.episode_id}: "
                                     f"{len(ep.session.captures)} capture(s)")
        fields = self._capture_fields(capture, segment, mode)
        fields["timing"] = {"move_s": result.timing.move_s, "settle_s": result.timing.settle_s,
                            "grab_s": result.timing.grab_s, "write_s": write_s}
        log.info("event=capture episode=%s index=%d status=%s yaw=%d pitch=%d points=%d",
                 ep.session.cfg.episode_id, index, capture.status.value, capture.yaw_ticks,
                 capture.pitch_ticks, len(capture.points_m))
        if not capture.ok:
            return reply_error(req.id, "capture_failed", capture.failure_reason,
                               capture=fields)
        return reply_ok(req.id, **fields)

    def _capture_fields(self, capture: Capture, segment: Path | None, mode: str | None
                        ) -> dict[str, Any]:
        ep = self._episode
        fields: dict[str, Any] = {
            "episode": ep.session.cfg.episode_id if ep else None,
            "index": capture.index, "segment": segment.name if segment else None,
            "status": capture.status.value, "failure_reason": capture.failure_reason,
            "goal_yaw_ticks": capture.goal_yaw_ticks,
            "goal_pitch_ticks": capture.goal_pitch_ticks,
            "yaw_ticks": capture.yaw_ticks, "pitch_ticks": capture.pitch_ticks,
            "reached_tolerance": capture.reached_tolerance,
            "move_duration_s": capture.move_duration_s, "stamp_ns": capture.stamp_ns,
            "point_count": int(capture.points_m.shape[0]), "frame": "camera",
        }
        if mode == "inline":
            fields["cloud"] = cloud_field(capture.points_m)
        return fields

    def _cmd_fetch(self, req: Request) -> dict[str, Any]:
        check_known(req.args, ("index", "cloud"), "fetch")
        index = get_int(req.args, "index")
        mode = get_str(req.args, "cloud", required=False, choices=CLOUD_MODES,
                       default="inline")
        ep = self._episode
        if ep is None:
            raise ProtocolError("no_episode", "open an episode first ('open')")
        assert index is not None
        if index not in ep.session.captures:
            raise ProtocolError("no_capture", f"episode {ep.session.cfg.episode_id} has no "
                                              f"capture {index}")
        capture = ep.session.read(index)
        return reply_ok(req.id, **self._capture_fields(capture, None, mode))

    def _cmd_park(self, req: Request) -> dict[str, Any]:
        check_known(req.args, (), "park")
        try:
            self.rig.bus.park()
        except MotorError as exc:
            raise ProtocolError("move_failed", f"park: {describe(exc)}") from None
        self._pose = None
        self._moved = False
        return reply_ok(req.id, parked=True)

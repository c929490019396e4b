"""A running capture context: what ``nbv-capture run`` and ``nbv-capture serve`` share.

:func:`prepare_rig` loads and checks everything that needs no device (motor and camera
configs, the rig geometry, the firmware attachments, the seed, the mounted object of
``--sim``); :func:`running_rig` then takes the locks (the session locks, derived from the
session directories, and on the real rig the rig lock), installs the SIGTERM/SIGINT
handlers, opens the sd_notify socket, starts the emulated rig with ``--sim`` and builds
the :class:`~daemon.rig.Rig`. On the way out it closes the rig (park, torque off; a no-op
when the user of the context closed it already), stops the emulator, releases the locks
and restores the signal handlers, in that order.

:func:`running_capture` is the one way to a running capture session (``nbv-capture run``,
``bench/capture_bench.py``, the fault matrix, the tests): :func:`running_rig` for the
session of a :class:`~daemon.session.config.SessionConfig` (built from the prepared rig
by :func:`session_config`), the live view, and the
:class:`~daemon.session.loop.CaptureSession` on that rig.

Session lock
    One writer per session, whatever the options: the lock of a session directory
    ``.../OBJECT/SESSION`` is the file ``.../OBJECT/.SESSION.lock`` next to it (derived from
    the resolved path, so two daemons given other ``--lock-dir`` or another spelling of
    ``--out`` still meet on the same lock). It is taken before the session is scanned,
    so a second daemon is refused before its resume repair could touch a segment the
    first one is writing. ``--lock-dir`` only places the rig lock.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daemon.cli_object import ObjectChoice, mount_object, resolve_seed
from daemon.errors import ConfigError
from recordings.layout import session_lock_path

if TYPE_CHECKING:
    from daemon.camera.base import DepthCamera
    from daemon.camera.config import CameraConfig
    from daemon.live import LivePublisher
    from daemon.lock import DeviceLock, FileLock
    from daemon.motors.base import MotorBus
    from daemon.motors.config import MotorRigConfig
    from daemon.notify import SdNotifier
    from daemon.rig import Rig
    from daemon.session.config import SessionConfig
    from daemon.session.loop import CaptureSession
    from daemon.session.stop import StopRequest
    from daemon.session.writer import WriterFactory
    from daemon.sim.mounting import MountedObject
    from daemon.sim.rig import SimRig
    from recordings.rig import RigGeometry
    from recordings.types import SessionMeta

log = logging.getLogger("daemon.capture")

DEFAULT_SIM_SPEED = 20.0


@dataclass(frozen=True)
class RigOptions:
    """The device options of ``run`` and ``serve`` (after the CLI's checks)."""

    choice: ObjectChoice
    seed: int | None = None
    motor_config: Path | None = None
    camera_config: Path | None = None
    sim: bool = False
    sim_speed: float = DEFAULT_SIM_SPEED
    settle_s: float = 0.0
    port: str | None = None
    camera_serial: str | None = None


@dataclass(frozen=True)
class PreparedRig:
    """Everything known before a device is opened."""

    options: RigOptions
    motor_cfg: MotorRigConfig
    camera_cfg: CameraConfig
    geometry: RigGeometry
    attachments: dict[str, bytes]
    seed: int
    seed_source: str  # "explicit" or "name"
    extra: dict[str, str]  # session metadata: rig kind, seed source, object keys (--sim)
    mounted: MountedObject | None  # --sim only

    @property
    def object_name(self) -> str:
        return self.options.choice.name

    @property
    def rig_label(self) -> str:
        o = self.options
        return f"sim(x{o.sim_speed:g})" if o.sim else self.motor_cfg.port


@dataclass
class RunningRig:
    """The devices and process plumbing of a running daemon."""

    prepared: PreparedRig
    rig: Rig
    notifier: SdNotifier
    stop: StopRequest
    sim_rig: SimRig | None


def session_lock_for(session_dir: Path) -> FileLock:
    """The lock of one session (one writer per session directory)."""
    from daemon.lock import FileLock

    return FileLock(session_lock_path(session_dir), f"capture session {session_dir}")


def firmware_attachments(motor_source: Path, camera_cfg: object) -> dict[str, bytes]:
    """The motor and camera configuration files, stored in every segment."""
    files: dict[str, bytes] = {}
    paths = [("motors", motor_source)]
    cam_source = getattr(camera_cfg, "source_path", None)
    if cam_source is not None:
        paths.append(("camera", Path(cam_source)))
    preset = getattr(getattr(camera_cfg, "device", None), "preset_file", None)
    if preset is not None:
        paths.append(("camera", Path(preset)))
    for kind, path in paths:
        try:
            files[f"firmware_config/{kind}/{path.name}"] = path.read_bytes()
        except OSError as exc:
            raise ConfigError(f"cannot read {path} to attach it to the recording: {exc}") \
                from exc
    return files


def session_geometry(motor_cfg: MotorRigConfig, camera_cfg: CameraConfig) -> RigGeometry:
    """The rig geometry a session records: the motor config's IDs and limits, and the crop
    the camera applies (its ``[crop] half_extent_m`` if set, else the rig's)."""
    from daemon.rig import geometry_from_motor_config

    geometry = geometry_from_motor_config(motor_cfg)
    crop_m = camera_cfg.crop_half_extent(geometry.crop_half_extent_m)
    return dataclasses.replace(geometry, crop_half_extent_m=crop_m)


def prepare_rig(options: RigOptions, *, note: Callable[[str], None] | None = None
                ) -> PreparedRig:
    """Load the configs, resolve the seed, mount the object (``--sim``). Raises
    :class:`ConfigError` (a bad file or value, an unknown object) naming the culprit."""
    from daemon.camera.config import load_camera_config
    from daemon.motors.config import load_rig_config

    motor_cfg = load_rig_config(options.motor_config)
    if options.port is not None:
        motor_cfg = motor_cfg.replace(port=options.port)
    camera_cfg = load_camera_config(options.camera_config)
    geometry = session_geometry(motor_cfg, camera_cfg)
    attachments = firmware_attachments(motor_cfg.source, camera_cfg)
    seed, seed_source = resolve_seed(options.seed, options.choice.name)
    extra = {"rig": "simulated" if options.sim else "hardware", "object_seed_source": seed_source}
    mounted = None
    if options.sim:
        from recordings.meshio import GROUND_TRUTH_ATTACHMENT

        mounted = mount_object(options.choice, geometry.crop_half_extent_m)
        if mounted.note and note is not None:
            note(mounted.note)
        extra.update(sim_speed=f"{options.sim_speed:g}", **mounted.metadata())
        attachments[GROUND_TRUTH_ATTACHMENT] = mounted.ground_truth_ply()
    return PreparedRig(options, motor_cfg, camera_cfg, geometry, attachments, seed,
                       seed_source, extra, mounted)


@contextlib.contextmanager
def running_rig(prepared: PreparedRig, *, lock_dir: Path,
                session_dirs: Sequence[Path] = ()) -> Iterator[RunningRig]:
    """Locks, signal handlers, sd_notify, the (emulated) devices and the :class:`Rig`.

    Raises :class:`~daemon.lock.LockHeldError` before anything is opened when another
    process holds one of the session locks or the rig. The rig is not connected: the
    user calls ``rig.connect()`` (the capture session does, after its resume scan)."""
    from daemon.lock import LockSet, rig_lock
    from daemon.notify import SdNotifier
    from daemon.rig import Rig, RigPolicy
    from daemon.session.stop import StopRequest, install_signal_handlers

    opts = prepared.options
    locks: list[FileLock | DeviceLock] = [session_lock_for(d) for d in session_dirs]
    if not opts.sim:
        locks.extend(rig_lock(lock_dir, prepared.motor_cfg.port).locks)
    stop = StopRequest()
    restore_signals = install_signal_handlers(stop)
    notifier = SdNotifier()
    sim_rig: SimRig | None = None
    rig: Rig | None = None
    try:
        held = LockSet(locks)
        held.acquire()
        try:
            bus: MotorBus
            factory: Callable[[], DepthCamera]
            if opts.sim:
                from daemon.sim.rig import SimRig

                assert prepared.mounted is not None
                sim_rig = SimRig(prepared.motor_cfg, prepared.camera_cfg, prepared.geometry,
                                 prepared.object_name, sim_speed=opts.sim_speed,
                                 seed=prepared.seed, mesh=prepared.mounted.mesh).start()
                bus = sim_rig.bus
                factory = sim_rig.camera_factory
                settle = opts.settle_s / opts.sim_speed
            else:
                from daemon.camera.realsense import RealSenseCamera
                from daemon.motors.driver import DynamixelBus

                bus = DynamixelBus(prepared.motor_cfg)
                camera_cfg, geometry, serial = (prepared.camera_cfg, prepared.geometry,
                                                opts.camera_serial)

                def factory() -> DepthCamera:
                    return RealSenseCamera(camera_cfg, geometry, serial)

                settle = opts.settle_s
            rig = Rig(bus, factory(), RigPolicy(settle_s=settle), camera_factory=factory,
                      heartbeat=notifier.watchdog)
            yield RunningRig(prepared, rig, notifier, stop, sim_rig)
        finally:
            if rig is not None:
                rig.close(park=not stop.abort_requested)  # no-op when already closed
            held.release()
    finally:
        if sim_rig is not None:
            sim_rig.close()
        restore_signals()
        notifier.close()


@dataclass
class RunningCapture:
    """A capture session ready to run on a :class:`RunningRig`."""

    running: RunningRig
    session: CaptureSession
    live: LivePublisher | None  # the live view of ``--foxglove``


def session_config(prepared: PreparedRig, out_dir: Path, **options: Any) -> SessionConfig:
    """The session of ``prepared``'s object, seed (resolved), rig kind, firmware
    attachments and metadata under ``out_dir``; ``options``: the other fields of
    :class:`~daemon.session.config.SessionConfig` (poses, schedule, ...). Raises
    :class:`~daemon.session.config.SessionConfigError` for an option out of range."""
    from daemon.session.config import SessionConfig

    return SessionConfig(object_name=prepared.object_name, out_dir=out_dir,
                         seed=prepared.seed, sim=prepared.options.sim,
                         attachments=prepared.attachments, extra=prepared.extra, **options)


@contextlib.contextmanager
def running_capture(prepared: PreparedRig, cfg: SessionConfig, *, lock_dir: Path,
                    run_dir: Path | None = None, writer_factory: WriterFactory | None = None,
                    live_view: Callable[[], LivePublisher | None] | None = None,
                    ) -> Iterator[RunningCapture]:
    """:func:`running_rig` with the lock of ``cfg``'s session, and the
    :class:`~daemon.session.loop.CaptureSession` on its rig (not run yet: the user calls
    ``session.run()``), its status file in ``run_dir`` (none without).

    ``writer_factory`` (default: the MCAP writer) makes the session's writer;
    ``live_view``, called once the locks are held and the rig is built, starts the live
    view (or returns None): every capture written is then published on it, with the
    session's status, and it is closed on the way out, before the rig."""
    from daemon.session.loop import CaptureSession
    from daemon.session.writer import default_writer_factory

    factory = writer_factory if writer_factory is not None else default_writer_factory
    with running_rig(prepared, lock_dir=lock_dir, session_dirs=[cfg.session_dir]) as running, \
            contextlib.ExitStack() as stack:
        live = live_view() if live_view is not None else None
        if live is not None:
            stack.callback(live.close)
            factory = _publishing(factory, live)
        session = CaptureSession(cfg, running.rig, prepared.geometry,
                                 notifier=running.notifier, stop=running.stop,
                                 run_dir=run_dir, writer_factory=factory)
        if live is not None:
            live.set_status_source(lambda: json.loads(session.snapshot.to_json()))
        yield RunningCapture(running, session, live)


def _publishing(inner: WriterFactory, live: LivePublisher) -> WriterFactory:
    """``inner``'s writers, each also publishing its captures on ``live``."""
    from daemon.session.writer import CaptureWriter

    def factory(session_dir: Path, meta: SessionMeta, cfg: SessionConfig) -> CaptureWriter:
        return live.wrap_writer(inner(session_dir, meta, cfg), meta)

    return factory

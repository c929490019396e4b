"""Make the sample recording of ``recordings/samples`` (see the README there).

    .venv/bin/python recordings/samples/make_sample.py

runs what ``nbv-capture run --sim --object mug --poses 20 --camera-config
firmware_config/camera/d415-848x480.toml --no-fsync`` runs (the same rig preparation,
capture session and writer, so the session carries the same metadata and attachments as
any ``nbv-capture`` session), and before the moves of poses 4, 11 and 16 injects a
``STALL`` into the yaw motor (``daemon.sim.dxl_faults``): the motor stops halfway, the
driver gives up after ``move.timeout_s`` (12 s of wall time) and the pose is recorded
FAILED with the ``MoveTimeoutError``. ``nbv-capture run`` has no fault option: faults are
injected through the emulator's control API, as the daemon's tests do.

The session is written in a temporary directory (its lock and status files stay there)
and copied to ``OUT/mug/<session>``; an existing copy is refused unless ``--force``.
This file is a tool, not part of the ``recordings`` package; nothing imports it.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
OBJECT = "mug"
POSES = 20
FAIL_AT = (4, 11, 16)  # capture indices (= move numbers of a fresh session) that stall
CAMERA_CONFIG = REPO / "firmware_config" / "camera" / "d415-848x480.toml"


class StallingBus:
    """The rig's motor bus, with a yaw stall injected before chosen moves."""

    def __init__(self, inner: Any, emulator: Any, fail_at: tuple[int, ...]) -> None:
        self._inner = inner
        self._emulator = emulator
        self._fail_at = set(fail_at)
        self.moves = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def move(self, yaw_ticks: int, pitch_ticks: int) -> Any:
        from daemon.sim.dxl_faults import Fault

        if self.moves in self._fail_at:
            self._emulator.inject(2, Fault.STALL, count=1)  # motor ID 2: yaw
        self.moves += 1
        return self._inner.move(yaw_ticks, pitch_ticks)

    def close(self, *, park: bool = True) -> None:
        self._inner.close(park=park)


def capture(work: Path) -> Path:
    """Capture the session under ``work``; its directory."""
    from daemon.cli_object import ObjectChoice
    from daemon.running import RigOptions, prepare_rig, running_rig
    from daemon.session.config import SessionConfig
    from daemon.session.loop import CaptureSession

    choice = ObjectChoice(name=OBJECT, mesh_path=None, mesh_units=None, fit=False,
                          mounting="random")
    prepared = prepare_rig(RigOptions(choice=choice, camera_config=CAMERA_CONFIG, sim=True))
    out = work / "out"
    cfg = SessionConfig(object_name=OBJECT, out_dir=out, poses=POSES, seed=prepared.seed,
                        fsync=False, sim=True, attachments=prepared.attachments,
                        extra=prepared.extra)
    with running_rig(prepared, lock_dir=work / "locks",
                     session_dirs=[cfg.session_dir]) as running:
        assert running.sim_rig is not None and running.sim_rig.emulator is not None
        running.rig.bus = StallingBus(running.rig.bus, running.sim_rig.emulator, FAIL_AT)
        session = CaptureSession(cfg, running.rig, prepared.geometry,
                                 notifier=running.notifier, stop=running.stop,
                                 run_dir=work / "run")
        result = session.run()
    print(f"{result.state.value}: {result.ok} ok, {result.failed} failed in "
          f"{result.session_dir}", file=sys.stderr)
    if result.failed != len(FAIL_AT) or result.ok != POSES - len(FAIL_AT):
        raise SystemExit(f"expected {len(FAIL_AT)} failed poses, got {result.failed}")
    return Path(result.session_dir)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "recordings" / "samples",
                    help="recording root the session is copied to (default: %(default)s)")
    ap.add_argument("--force", action="store_true", help="replace an existing copy")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="nbv-sample-") as tmp:
        made = capture(Path(tmp))
        target = args.out / OBJECT / made.name
        if target.exists():
            if not args.force:
                print(f"{target} exists (use --force to replace it)", file=sys.stderr)
                return 1
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(made, target)
    size = sum(p.stat().st_size for p in target.iterdir())
    print(f"{target}: {size / 2**20:.1f} MiB")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())

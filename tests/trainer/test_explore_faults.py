"""Faults in the loop, in-process: a rig server (daemon.serve) whose moves start failing
mid-episode and whose camera stops delivering. The explorer stops with a clear message,
keeps every step, the failed capture is recorded once (FAILED, as ``run`` records it),
and ``--resume`` completes the episode once the rig works again."""

from __future__ import annotations

import shutil
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from daemon.camera.errors import FrameTimeoutError
from daemon.cli_object import ObjectChoice
from daemon.errors import MotorError
from daemon.running import RigOptions, RunningRig, prepare_rig, running_rig
from daemon.serve.server import RigServer, ServeConfig
from recordings.verify import verify
from tests.trainer.test_explore import CAM_TOML, OBJECT, capture_messages
from trainer.explore.loop import ExploreConfig, ExploreError, read_steps, run


@dataclass
class Faults:
    fail_moves_from: int | None = None  # the n-th move (0-based) and later raise
    fail_grabs_from: int | None = None  # grabs after the n-th move time out
    moves: int = 0


@dataclass
class Live:
    url: str
    running: RunningRig
    faults: Faults
    out: Path


@pytest.fixture
def live(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Live]:
    cam = tmp_path / "cam.toml"
    cam.write_text(CAM_TOML)
    prepared = prepare_rig(RigOptions(choice=ObjectChoice(OBJECT, None, None, False, "random"),
                                      sim=True, sim_speed=50.0, camera_config=cam))
    sock_dir = Path(tempfile.mkdtemp(prefix="nbv-test-"))
    faults = Faults()
    with running_rig(prepared, lock_dir=tmp_path / "locks") as running:
        bus: Any = running.rig.bus
        real_move = bus.move

        def move(yaw_ticks: int, pitch_ticks: int) -> Any:
            n = faults.moves
            faults.moves += 1
            if faults.fail_moves_from is not None and n >= faults.fail_moves_from:
                raise MotorError("simulated: the yaw motor did not reach its goal in 12 s")
            return real_move(yaw_ticks, pitch_ticks)

        bus.move = move
        from daemon.sim.camera import SimCamera

        real_capture = SimCamera.capture

        def capture(self: SimCamera) -> Any:  # every camera, also the reconnected ones
            if faults.fail_grabs_from is not None and faults.moves > faults.fail_grabs_from:
                raise FrameTimeoutError(2, 50, 1)
            return real_capture(self)

        monkeypatch.setattr(SimCamera, "capture", capture)
        server = RigServer(ServeConfig(out_dir=tmp_path / "rec",
                                       socket_path=sock_dir / "rig.sock"), running)
        server.listen()
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            yield Live(f"unix://{sock_dir / 'rig.sock'}", running, faults, tmp_path / "ep")
        finally:
            running.stop.request_stop("end of test")
            thread.join(60)
            shutil.rmtree(sock_dir, ignore_errors=True)


def _cfg(live: Live, **kw: Any) -> ExploreConfig:
    return ExploreConfig(out=live.out, rig_url=live.url, policy="fixed", views=4,
                         echo=lambda text: None, **kw)


@pytest.mark.parametrize("fault", ["move", "camera"])
def test_a_failing_rig_stops_the_explorer_and_resume_completes(live: Live, fault: str) -> None:
    if fault == "move":
        live.faults.fail_moves_from = 2  # the third view's move
    else:
        live.faults.fail_grabs_from = 2  # the third view's grab (after the rig's retries)
    with pytest.raises(ExploreError) as info:
        run(_cfg(live, episode_id="ep-fault"))
    msg = str(info.value)
    assert "capture_failed" in msg and "step 2" in msg and "--resume" in msg
    assert ("did not reach its goal" if fault == "move" else "no depth frame") in msg
    assert len(read_steps(live.out)) == 2  # every step so far is kept
    live.faults.fail_moves_from = live.faults.fail_grabs_from = None
    result = run(_cfg(live, resume=True))
    assert len(result.steps) == 4
    session = Path(result.session_dir)
    msgs = capture_messages(session)
    failed = [m for m in msgs if m.status == 1]
    assert len(failed) == 1 and failed[0].index == 2  # recorded once, FAILED, not retaken
    assert sorted(m.index for m in msgs if m.status == 0) == [s.index for s in result.steps]
    assert [s.index for s in result.steps] == [0, 1, 3, 4]
    assert verify(session).ok

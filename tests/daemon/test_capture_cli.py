"""``nbv-capture run`` as a process on the emulated rig: a full session that
``nbv-rec verify`` accepts (with sd_notify on a test socket), SIGKILL at random moments
and restart, a second instance refused, SIGTERM leaving closed files."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from daemon.motors.config import load_rig_config
from daemon.rig import geometry_from_motor_config
from daemon.schedule import PoseSchedule, PoseSpace
from recordings.reader import open_session
from recordings.types import Capture
from tests.daemon.test_capture_sim import write_small_camera_toml

BIN = Path(sys.executable).parent
POSES = 60
SEED = 7
TOLERANCE = load_rig_config().move_tolerance_ticks

pytestmark = pytest.mark.slow  # each daemon start costs a few seconds (imports, scene)


@dataclass
class Env:
    root: Path
    camera: Path

    @property
    def out(self) -> Path:
        return self.root / "out"

    @property
    def run_dir(self) -> Path:
        return self.root / "run"

    @property
    def session(self) -> Path:
        return self.out / "bunny" / f"uniform-seed{SEED}"

    def cmd(self, *extra: str, poses: int = POSES, speed: float = 100.0) -> list[str]:
        return [str(BIN / "nbv-capture"), "-v", "run", "--sim", "--object", "bunny",
                "--poses", str(poses), "--seed", str(SEED), "--out", str(self.out),
                "--camera-config", str(self.camera), "--sim-speed", str(speed),
                "--runtime-dir", str(self.run_dir), "--no-progress", "--no-fsync",
                "--captures-per-segment", "25", *extra]

    def start(self, *extra: str, env: dict[str, str] | None = None, poses: int = POSES,
              speed: float = 100.0, log_name: str = "log") -> subprocess.Popen[bytes]:
        log = (self.root / f"{log_name}.txt").open("ab")
        return subprocess.Popen(self.cmd(*extra, poses=poses, speed=speed), stdout=log,
                                stderr=log, env={**os.environ, **(env or {})})

    def log(self, name: str = "log") -> str:
        return (self.root / f"{name}.txt").read_text(errors="replace")

    def status(self) -> dict[str, object] | None:
        path = self.run_dir / "bunny.status.json"
        try:
            data: dict[str, object] = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return data


def make_env(base: Path) -> Env:
    base.mkdir(parents=True, exist_ok=True)
    return Env(base, write_small_camera_toml(base / "cam.toml"))


def wait_running(env: Env, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    """Until this process reports RUNNING (rig connected) in its status file."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = env.status()
        if st is not None and st.get("pid") == proc.pid and st.get("state") == "running":
            return
        if proc.poll() is not None:
            raise AssertionError(f"daemon exited early ({proc.returncode}):\n{env.log()}")
        time.sleep(0.02)
    raise AssertionError("daemon did not start capturing in time")


def nbv_rec_verify(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / "nbv-rec"), "verify", str(path)], capture_output=True,
                          text=True, timeout=60, check=False)


def read_all(path: Path) -> list[Capture]:
    return list(open_session(path).captures())


@pytest.fixture(scope="module")
def uninterrupted() -> Iterator[tuple[Env, list[Capture], list[str]]]:
    """One uninterrupted 60-pose session, with sd_notify datagrams collected."""
    base = Path(tempfile.mkdtemp(prefix="nbvcap-"))  # short: AF_UNIX paths max 107 bytes
    env = make_env(base)
    sock_path = str(base / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(0.5)
    msgs: list[str] = []
    done = threading.Event()

    def drain() -> None:
        while not done.is_set():
            try:
                msgs.append(sock.recv(4096).decode())
            except OSError:
                continue

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    proc = env.start(env={"NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "1000000"})
    try:
        assert proc.wait(timeout=120) == 0, env.log()
    finally:
        if proc.poll() is None:
            proc.kill()
        time.sleep(0.3)
        done.set()
        reader.join()
        sock.close()
    msgs.append(f"PID={proc.pid}")
    yield env, read_all(env.session), msgs
    shutil.rmtree(base, ignore_errors=True)


def test_full_session_is_a_valid_recording(
    uninterrupted: tuple[Env, list[Capture], list[str]],
) -> None:
    env, caps, _ = uninterrupted
    res = nbv_rec_verify(env.session)
    assert res.returncode == 0, res.stdout + res.stderr
    assert [c.index for c in caps] == list(range(POSES))
    assert all(c.ok for c in caps)
    geometry = geometry_from_motor_config(load_rig_config())
    sched = PoseSchedule(SEED, space=PoseSpace.from_rig(geometry))
    for c in caps:
        goal = sched.pose(c.index)
        assert (c.goal_yaw_ticks, c.goal_pitch_ticks) == (goal.yaw_ticks, goal.pitch_ticks)
        assert abs(c.yaw_ticks - goal.yaw_ticks) <= TOLERANCE
        assert abs(c.pitch_ticks - goal.pitch_ticks) <= TOLERANCE
        assert len(c.points_m) > 100  # the bunny is in view
    session = open_session(env.session)
    meta = session.meta
    assert (meta.object_name, meta.seed, meta.planned_poses, meta.schedule) == (
        "bunny", SEED, POSES, "uniform")
    assert meta.rig == geometry
    assert meta.intrinsics is not None and (meta.intrinsics.width, meta.intrinsics.height) == (
        320, 180)
    assert meta.extra["rig"] == "simulated" and meta.extra["sim_speed"] == "100"
    names = set(session.attachments())
    assert {"firmware_config/motors/rig.toml", "firmware_config/camera/cam.toml"} <= names
    assert len(list(env.session.glob("segment-*.mcap"))) == 3  # 25 captures per segment
    out = subprocess.run([str(BIN / "nbv-capture"), "status", "--object", "bunny", "--json",
                          "--runtime-dir", str(env.run_dir)], capture_output=True, text=True,
                         check=True)
    [st] = json.loads(out.stdout)  # one document per session of the object: one session
    assert st["state"] == "done" and st["completed"] == POSES and st["ok"] == POSES
    assert sum(st["bucket_counts"]) == POSES and st["alive"] is False


def test_sd_notify_messages_arrive_on_the_socket(
    uninterrupted: tuple[Env, list[Capture], list[str]],
) -> None:
    _, _, msgs = uninterrupted
    pid = msgs[-1].split("=")[1]
    parsed = [dict(line.split("=", 1) for line in m.split("\n")) for m in msgs[:-1]]
    ready = [m for m in parsed if m.get("READY") == "1"]
    assert len(ready) == 1 and ready[0]["MAINPID"] == pid
    i_ready = parsed.index(ready[0])
    i_stop = next(i for i, m in enumerate(parsed) if m.get("STOPPING") == "1")
    assert i_ready < i_stop
    statuses = [m["STATUS"] for m in parsed if "STATUS" in m]
    assert any(s.startswith(f"{POSES}/{POSES} poses") for s in statuses), statuses
    assert any("s/pose" in s and "ETA" in s for s in statuses), statuses
    assert any(m.get("WATCHDOG") == "1" for m in parsed[i_ready:i_stop])


def test_sigkill_and_restart_give_exactly_the_uninterrupted_session(
    tmp_path: Path, uninterrupted: tuple[Env, list[Capture], list[str]],
) -> None:
    _, reference, _ = uninterrupted
    env = make_env(tmp_path)
    rng = random.Random(2024)
    kills = 0
    for round_ in range(4):
        proc = env.start()
        if round_ == 0:
            time.sleep(rng.uniform(0.3, 2.0))  # during start-up
        else:
            wait_running(env, proc)
            time.sleep(rng.uniform(0.0, 0.6))  # somewhere in the capture loop
        if proc.poll() is not None:
            break  # finished before the kill
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        kills += 1
    assert kills >= 3
    final = env.start()
    assert final.wait(timeout=120) == 0, env.log()
    res = nbv_rec_verify(env.session)
    assert res.returncode == 0, res.stdout + res.stderr  # torn segments were repaired
    report = open_session(env.session).report
    assert not report.duplicates
    caps = read_all(env.session)
    assert sorted(c.index for c in caps) == list(range(POSES))  # none lost, none twice
    assert len(caps) == POSES
    by_index = {c.index: c for c in caps}
    for ref in reference:
        c = by_index[ref.index]
        assert (c.goal_yaw_ticks, c.goal_pitch_ticks) == (ref.goal_yaw_ticks,
                                                          ref.goal_pitch_ticks)
        assert abs(c.yaw_ticks - ref.yaw_ticks) <= 2 * TOLERANCE
        assert abs(c.pitch_ticks - ref.pitch_ticks) <= 2 * TOLERANCE
    assert "event=resume" in env.log()


def test_second_instance_is_refused_and_sigterm_leaves_closed_files(tmp_path: Path) -> None:
    env = make_env(tmp_path)
    first = env.start(poses=1000, speed=2.0, log_name="first")
    try:
        wait_running(env, first)
        second = subprocess.run(env.cmd(poses=1000, speed=2.0), capture_output=True,
                                text=True, timeout=60, check=False)
        assert second.returncode == 75
        assert f"PID {first.pid}" in second.stderr and "in use" in second.stderr
        shown = subprocess.run([str(BIN / "nbv-capture"), "status", "--runtime-dir",
                                str(env.run_dir)], capture_output=True, text=True, check=True)
        assert "running" in shown.stdout and f"pid {first.pid}" in shown.stdout
        time.sleep(0.3)  # mid-move at sim speed 2
        first.send_signal(signal.SIGTERM)
        assert first.wait(timeout=30) == 0, env.log("first")
    finally:
        if first.poll() is None:
            first.kill()
    res = nbv_rec_verify(env.session)
    assert res.returncode == 0, res.stdout + res.stderr  # closed files
    assert "unfinished" in res.stdout
    caps = read_all(env.session)
    assert 1 <= len(caps) < 1000 and [c.index for c in caps] == list(range(len(caps)))
    assert "stopped by SIGTERM" in env.log("first")
    st = env.status()
    assert st is not None and st["state"] == "stopped"

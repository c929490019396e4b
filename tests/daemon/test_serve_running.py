"""The running capture context shared by ``run`` and ``serve`` (daemon/running.py), and
the bad-input items of issue #19 that live in the capture CLI: one writer per session
whatever ``--lock-dir`` says (the lock lives next to the session, and a refused second
daemon never repairs the first one's live segment), ``--seed 2**64`` and
``--sim-speed nan`` refused with exit 2, a resume the file system refuses ends in a
message, not a traceback."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from daemon.cli import main
from daemon.lock import FileLock, LockHeldError
from daemon.running import session_lock_for
from daemon.schedule import ScheduleKind
from daemon.session.config import SessionConfig
from recordings.layout import session_lock_path
from tests.daemon.test_capture_cli import BIN, make_env, nbv_rec_verify, read_all

pytestmark = pytest.mark.slow


def test_session_lock_is_derived_from_the_resolved_session_path(tmp_path: Path) -> None:
    session = tmp_path / "out" / "bunny" / "uniform-seed7"
    assert session_lock_path(session) == session.parent / ".uniform-seed7.lock"
    other_spelling = tmp_path / "out" / "bunny" / ".." / "bunny" / "uniform-seed7"
    (tmp_path / "out" / "bunny").mkdir(parents=True)
    assert session_lock_path(other_spelling) == session_lock_path(session)
    with session_lock_for(session), pytest.raises(LockHeldError, match="in use by PID"):
        FileLock(session_lock_path(other_spelling), "again").acquire()


def test_second_daemon_with_another_lock_dir_is_refused_and_repairs_nothing(
        tmp_path: Path) -> None:
    env = make_env(tmp_path)
    first = env.start("--lock-dir", str(tmp_path / "locks-a"), poses=1000, speed=2.0,
                      log_name="first")
    try:
        deadline = time.monotonic() + 60
        while not list(env.session.glob("segment-*.mcap")):  # it writes its first segment
            assert first.poll() is None and time.monotonic() < deadline, env.log("first")
            time.sleep(0.05)
        second = subprocess.run(env.cmd("--lock-dir", str(tmp_path / "locks-b"), poses=1000,
                                        speed=2.0),
                                capture_output=True, text=True, timeout=60, check=False)
        assert second.returncode == 75, second.stderr
        assert f"PID {first.pid}" in second.stderr and ".uniform-seed7.lock" in second.stderr
        assert not list(env.session.glob("*.torn*"))  # the live segment was not touched
        first.send_signal(signal.SIGTERM)
        assert first.wait(timeout=30) == 0, env.log("first")
    finally:
        if first.poll() is None:
            first.kill()
    assert nbv_rec_verify(env.session).returncode == 0
    caps = read_all(env.session)
    assert [c.index for c in caps] == list(range(len(caps)))  # nothing twice


def _cli(args: list[str]) -> tuple[int, str]:
    r = subprocess.run([str(BIN / "nbv-capture"), *args], capture_output=True, text=True,
                       timeout=60, check=False)
    return r.returncode, r.stderr


@pytest.mark.parametrize("cmd", ["run", "serve"])
def test_bad_numbers_are_refused_with_exit_2(cmd: str, tmp_path: Path) -> None:
    base = [cmd, "--sim", "--object", "bunny", "--out", str(tmp_path)]
    if cmd == "serve":
        base += ["--socket", str(tmp_path / "s.sock")]
    for extra, needle in ((["--seed", str(2**64)], "--seed"),
                          (["--sim-speed", "nan"], "--sim-speed"),
                          (["--sim-speed", "inf"], "--sim-speed"),
                          (["--settle-s", "nan"], "--settle-s")):
        code, err = _cli([*base, *extra])
        assert code == 2, (extra, err)
        assert needle in err and "Traceback" not in err, (extra, err)
    assert not list(tmp_path.glob("bunny/*"))  # nothing started


def test_session_config_refuses_seeds_beyond_the_schedule(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="seed"):
        SessionConfig(object_name="bunny", out_dir=tmp_path, seed=2**64)
    assert SessionConfig(object_name="bunny", out_dir=tmp_path, seed=2**31 - 1,
                         schedule=ScheduleKind.UNIFORM).seed == 2**31 - 1


def test_resume_refused_by_the_file_system_is_a_message(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    env = make_env(tmp_path)
    proc = env.start(poses=20, log_name="first")
    assert proc.wait(timeout=120) == 0, env.log("first")
    seg = sorted(env.session.glob("segment-*.mcap"))[-1]
    data = seg.read_bytes()
    seg.write_bytes(data[: len(data) - 300])  # torn: the resume has to repair it

    import recordings.recover

    def read_only(src: Path, dst: Path, **kw: object) -> object:
        raise PermissionError(13, "Permission denied", str(dst))

    monkeypatch.setattr(recordings.recover, "recover_file", read_only)
    result = CliRunner().invoke(main, env.cmd(poses=20)[2:])
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit)  # no traceback
    assert "Permission denied" in result.output and ".recovering" in result.output


def _unit(path: Path) -> dict[str, dict[str, list[str]]]:
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] = {}
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), {})
            continue
        key, _, value = line.partition("=")
        current.setdefault(key, []).append(value)
    return sections


def test_serve_unit_follows_the_capture_unit_conventions() -> None:
    root = Path(__file__).resolve().parents[2] / "systemd"
    serve = _unit(root / "nbv-capture-serve@.service")
    capture = _unit(root / "nbv-capture@.service")
    for key in ("Type", "NotifyAccess", "DynamicUser", "StateDirectory", "RuntimeDirectory",
                "WatchdogSec", "KillSignal", "KillMode", "Restart", "RestartPreventExitStatus",
                "ProtectSystem", "NoNewPrivileges"):
        assert serve["Service"][key] == capture["Service"][key], key
    exec_start = serve["Service"]["ExecStart"][0]
    assert " serve --object %i " in exec_start and "--socket-group" in exec_start
    assert "nbv-capture@%i.service" in serve["Unit"]["Conflicts"][0]  # one user of the rig


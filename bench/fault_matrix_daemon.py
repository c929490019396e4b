"""Fault matrix of the capture daemon: kill it, starve it, break its bus and its camera.

Every case drives the real daemon on the emulated rig (dynamixel-sdk on the Protocol 2.0
emulator's pty, the simulated D415) and is judged by what is on disk afterwards:

* **clean**: the run ended as it should (done, stopped, or a clear error with no
  traceback), and after the fault is removed a resume completes the session with every
  planned index exactly once, each at its scheduled goal, and the recording verifies;
* **traceback**: a Python traceback on stderr (or an exception out of the session);
* **hung**: a run did not end within its time limit (it is killed);
* **lost/duplicated/wrong**: an index missing or recorded twice, a capture at the wrong
  goal, a FAILED capture claiming its goal as read-back, a recording that does not
  verify, an unexpected outcome (a bad config accepted, a fault not survived).

Fault classes (the number of cases in the full / quick run):

* SIGKILL at a random moment of a run (also of the resume that repairs it), then resume
  (24 / 2), through ``nbv-capture run --sim``;
* SIGTERM (once: stop after the capture in flight; twice: abort the move) mid-move and
  mid-write, then resume (8 / 2), in-process with the real signal handlers;
* every serial fault of the emulator (no reply, bad CRC, dropped bytes, late reply,
  every hardware error at once and mid-move, a persistent one, a stall, a dead bus)
  (14 / 7);
* camera faults: frame timeouts, a lost device, a camera that never delivers (3 / 3);
* disk full: a small tmpfs in a private mount namespace (``unshare -m``; else a file
  size limit), then more space and resume (3 / 1);
* read-only directories (``chattr +i``; skipped where unsupported): the session on
  resume, the object directory (it holds the session lock), the output root, the
  runtime directory (4 / 2);
* bad configs: camera and motor values out of range, non-finite, blinding the camera,
  contradicting each other, in-process and through the CLI (exit 2) (>= 50 / >= 50).

    .venv/bin/python bench/fault_matrix_daemon.py            # the full matrix, ~5 min
    .venv/bin/python bench/fault_matrix_daemon.py --quick    # one or two of each, ~1 min
    .venv/bin/python bench/fault_matrix_daemon.py --quick --json

Exit status 0 when every case is clean, 1 otherwise. ``bench/fault_matrix.py`` (another
program) covers the recordings and the trainer.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

BIN = Path(sys.executable).parent
SEED = 11
OBJECT = "bunny"
VERDICTS = ("clean", "traceback", "hung", "lost/duplicated/wrong")
TRACEBACK = "Traceback (most recent call last)"
SMALL_CAMERA = (
    "[stream]\nwidth = 320\nheight = 180\nfps = 30\n"
    "[capture]\nwarmup_frames = 0\nsettle_frames = 0\nframe_timeout_ms = 50\n"
    "frame_retries = 1\nreconnect_budget = 1\nreconnect_wait_s = 0.1\n"
)


@dataclasses.dataclass
class Case:
    fault_class: str
    name: str
    verdict: str = "clean"
    detail: str = ""
    seconds: float = 0.0


# ===================================================================== session checks
def session_dir(out: Path) -> Path:
    return out / OBJECT / f"uniform-seed{SEED}"


def check_session(sdir: Path, poses: int, *, complete: bool = True,
                  max_failed: int | None = 0) -> str:
    """What is lost, duplicated or wrong in the recording at ``sdir`` ("" if nothing)."""
    from daemon.motors.config import load_rig_config
    from daemon.rig import geometry_from_motor_config
    from daemon.schedule import PoseSchedule, PoseSpace
    from recordings.reader import open_session
    from recordings.verify import verify

    try:
        caps = list(open_session(sdir).captures())
    except Exception as exc:
        return f"cannot read the session: {type(exc).__name__}: {exc}"
    indices = [c.index for c in caps]
    problems: list[str] = []
    dup = sorted({i for i in indices if indices.count(i) > 1})
    if dup:
        problems.append(f"duplicated {dup}")
    if complete:
        lost = sorted(set(range(poses)) - set(indices))
        if lost:
            problems.append(f"lost {lost}")
    beyond = sorted(i for i in indices if not 0 <= i < poses)
    if beyond:
        problems.append(f"indices beyond the plan {beyond}")
    space = PoseSpace.from_rig(geometry_from_motor_config(load_rig_config()))
    schedule = PoseSchedule(SEED, space=space)
    for c in caps:
        goal = schedule.pose(c.index)
        if (c.goal_yaw_ticks, c.goal_pitch_ticks) != (goal.yaw_ticks, goal.pitch_ticks):
            problems.append(f"capture {c.index} at goal ({c.goal_yaw_ticks}, "
                            f"{c.goal_pitch_ticks}), scheduled {goal}")
        if c.ok and (abs(c.yaw_ticks - goal.yaw_ticks) > 30
                     or abs(c.pitch_ticks - goal.pitch_ticks) > 30):
            problems.append(f"OK capture {c.index} read back far from its goal")
        if c.ok and c.points_m.shape[0] == 0:
            problems.append(f"OK capture {c.index} has no points")
    failed = [c for c in caps if not c.ok]
    if max_failed is not None and len(failed) > max_failed:
        problems.append(f"{len(failed)} FAILED captures (expected at most {max_failed}): "
                        f"{failed[0].failure_reason[:120]}")
    res = verify(sdir)
    if not res.ok:
        problems.append(f"verify: {'; '.join(res.problems)[:200]}")
    return "; ".join(problems)


# ===================================================================== the CLI
class Cli:
    """``nbv-capture run --sim`` in a work directory."""

    def __init__(self, root: Path, *, poses: int, speed: float = 200.0,
                 timeout_s: float = 90.0) -> None:
        self.root = root
        self.poses = poses
        self.speed = speed
        self.timeout_s = timeout_s
        root.mkdir(parents=True, exist_ok=True)
        self.camera = root / "cam.toml"
        self.camera.write_text(SMALL_CAMERA)
        self.out = root / "out"
        self.run_dir = root / "run"
        self.logs: list[str] = []

    def cmd(self, *extra: str) -> list[str]:
        return [str(BIN / "nbv-capture"), "run", "--sim", "--object", OBJECT,
                "--poses", str(self.poses), "--seed", str(SEED), "--out", str(self.out),
                "--camera-config", str(self.camera), "--sim-speed", str(self.speed),
                "--runtime-dir", str(self.run_dir), "--no-progress", "--no-fsync",
                "--captures-per-segment", "4", *extra]

    def start(self, *extra: str, preexec: Callable[[], None] | None = None,
              prefix: tuple[str, ...] = ()) -> subprocess.Popen[str]:
        return subprocess.Popen([*prefix, *self.cmd(*extra)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=preexec)  # noqa: PLW1509 - setrlimit only

    def finish(self, proc: subprocess.Popen[str]) -> tuple[int | None, str]:
        """(exit code or None if it hung and was killed, stderr)."""
        try:
            _, err = proc.communicate(timeout=self.timeout_s)
            code: int | None = proc.returncode
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            code = None
        self.logs.append(err)
        return code, err

    def run(self, *extra: str, **kw: Any) -> tuple[int | None, str]:
        return self.finish(self.start(*extra, **kw))


def judge(case: Case, runs: list[tuple[int | None, str]], problems: str) -> Case:
    if any(code is None for code, _ in runs):
        case.verdict, case.detail = "hung", "a run did not end in time"
    elif any(TRACEBACK in err for _, err in runs):
        err = next(err for _, err in runs if TRACEBACK in err)
        case.verdict, case.detail = "traceback", err.strip().splitlines()[-1][:200]
    elif problems:
        case.verdict, case.detail = "lost/duplicated/wrong", problems
    return case


# ===================================================================== SIGKILL + resume
def sigkill_cases(work: Path, n: int, rng: random.Random) -> Iterator[Case]:
    poses = 10
    for k in range(n):
        t0 = time.monotonic()
        cli = Cli(work / f"kill{k}", poses=poses)
        runs: list[tuple[int | None, str]] = []
        delays = [rng.uniform(0.5, 6.0)]
        if k % 3 == 2:
            delays.append(rng.uniform(0.3, 4.0))  # kill the resume (repair) too
        for delay in delays:
            proc = cli.start()
            try:
                proc.wait(delay)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
            code, err = cli.finish(proc)
            if code not in (-signal.SIGKILL, 0):
                runs.append((code, err))  # anything but killed or done is judged
            elif TRACEBACK in err:
                runs.append((code, err))
        final = cli.run()
        runs.append(final)
        problems = "" if final[0] == 0 else f"final resume exited {final[0]}: " \
                                             f"{final[1].strip()[-200:]}"
        problems = problems or check_session(session_dir(cli.out), poses)
        name = "kill at " + ", ".join(f"{d:.1f} s" for d in delays)
        yield judge(Case("SIGKILL + resume", name, seconds=time.monotonic() - t0), runs,
                    problems)
        shutil.rmtree(cli.root, ignore_errors=True)


# ===================================================================== in-process harness
class HookBus:
    """Delegates to the sim bus; runs ``hooks[n]`` when move number ``n`` starts."""

    def __init__(self, inner: Any, hooks: dict[int, Callable[[], None]]) -> None:
        self.inner = inner
        self.hooks = hooks
        self.moves = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def move(self, yaw_ticks: int, pitch_ticks: int) -> Any:
        n = self.moves
        self.moves += 1
        hook = self.hooks.get(n)
        if hook is not None:
            hook()
        return self.inner.move(yaw_ticks, pitch_ticks)

    def close(self, *, park: bool = True) -> None:
        self.inner.close(park=park)

    def __enter__(self) -> HookBus:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@contextlib.contextmanager
def build(root: Path, *, poses: int, sim_speed: float = 200.0, motors: Any = None,
          hooks: dict[int, Callable[[], None]] | None = None, max_fail: int = 4,
          writer_factory: Any = None) -> Iterator[tuple[Any, Any]]:
    """A small session under ``root`` wired as the daemon wires it
    (:func:`daemon.running.running_capture`: locks, signal handlers, the emulated rig),
    the bus wrapped in a :class:`HookBus`: yields (the SimRig, the CaptureSession)."""
    from daemon.cli_object import ObjectChoice
    from daemon.running import (
        RigOptions,
        prepare_rig,
        running_capture,
        session_config,
        session_geometry,
    )

    camera = root / "camera.toml"
    camera.write_text(SMALL_CAMERA)
    prepared = prepare_rig(RigOptions(choice=ObjectChoice(OBJECT, None, None, False, "random"),
                                      seed=SEED, camera_config=camera, sim=True,
                                      sim_speed=sim_speed))
    if motors is not None:
        prepared = dataclasses.replace(prepared, motor_cfg=motors,
                                       geometry=session_geometry(motors, prepared.camera_cfg))
    cfg = session_config(prepared, root / "out", poses=poses,
                         max_consecutive_failures=max_fail, status_interval_s=0.0,
                         fsync=False, captures_per_segment=4)
    with running_capture(prepared, cfg, lock_dir=root / "locks", run_dir=root / "run",
                         writer_factory=writer_factory) as capture:
        rig = capture.running.rig
        rig.bus = HookBus(rig.bus, hooks or {})
        yield capture.running.sim_rig, capture.session


class HungError(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    def on_alarm(signum: int, frame: FrameType | None) -> None:
        raise HungError(f"no result within {seconds:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def run_inproc(case: Case, body: Callable[[Path], str], work: Path,
               limit_s: float = 60.0) -> Case:
    """``body(root)`` returns the problems found ("" when clean)."""
    root = Path(tempfile.mkdtemp(dir=work))
    t0 = time.monotonic()
    try:
        with time_limit(limit_s):
            problems = body(root)
        if problems:
            case.verdict, case.detail = "lost/duplicated/wrong", problems
    except HungError as exc:
        case.verdict, case.detail = "hung", str(exc)
    except BaseException as exc:
        case.verdict = "traceback"
        case.detail = f"{type(exc).__name__}: {exc}"[:200]
        traceback.print_exc(file=sys.stderr)
    finally:
        case.seconds = time.monotonic() - t0
        shutil.rmtree(root, ignore_errors=True)
    return case


def resume_and_check(root: Path, poses: int) -> str:
    with build(root, poses=poses) as (_, session):
        result = session.run()
    if result.state.value != "done":
        return f"resume ended {result.state.value}: {result.reason}"
    return check_session(session.cfg.session_dir, poses)


# ===================================================================== SIGTERM
def sigterm_cases(work: Path, n: int, rng: random.Random) -> Iterator[Case]:
    from daemon.session.writer import default_writer_factory

    poses = 8
    kinds = [("mid-move", 1), ("mid-write", 1), ("mid-move", 2), ("mid-write", 2)]
    for k in range(n):
        where, n_signals = kinds[k % len(kinds)]
        at = rng.randrange(1, poses - 2)

        def send() -> None:
            for _ in range(n_signals):  # noqa: B023 - bound per case
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)  # two signals at once would merge

        def body(root: Path, where: str = where, at: int = at,
                 n_signals: int = n_signals) -> str:
            hooks: dict[int, Callable[[], None]] = {}
            factory = None
            if where == "mid-move":
                hooks[at] = lambda: threading.Timer(0.01, send).start()
            else:
                class SignallingWriter:
                    def __init__(self, sdir: Path, meta: Any, cfg: Any) -> None:
                        self.inner = default_writer_factory(sdir, meta, cfg)

                    def write_capture(self, capture: Any) -> None:
                        if capture.index == at:
                            send()
                        self.inner.write_capture(capture)

                    def close(self) -> None:
                        self.inner.close()

                factory = SignallingWriter
            # the signals go to the handlers the daemon's wiring installs
            with build(root, poses=poses, sim_speed=20.0, hooks=hooks,
                       writer_factory=factory) as (_, session):
                result = session.run()
            want = 0 if n_signals == 1 else 130
            if result.exit_code != want:
                return f"exit code {result.exit_code}, expected {want} ({result.reason})"
            problem = check_session(session.cfg.session_dir, poses, complete=False)
            return problem or resume_and_check(root, poses)

        label = f"{'SIGTERM' if n_signals == 1 else 'SIGTERM x2'} {where} at capture {at}"
        yield run_inproc(Case("SIGTERM mid-move / mid-write", label), body, work)


# ===================================================================== serial faults
QUICK_SERIAL = {"no reply x2", "corrupt CRC x2", "dropped bytes x2", "late reply",
                "overload at once", "stall", "persistent encoder error"}


def serial_cases(work: Path, quick: bool) -> Iterator[Case]:
    from daemon.motors.config import load_rig_config
    from daemon.sim.dxl_faults import Fault

    poses = 6
    plans: list[tuple[str, dict[str, Any], str]] = [
        ("no reply x2", {"fault": Fault.NO_REPLY, "count": 2}, "survive"),
        ("corrupt CRC x2", {"fault": Fault.CORRUPT_CRC, "count": 2}, "survive"),
        ("dropped bytes x2", {"fault": Fault.DROP_BYTES, "count": 2}, "survive"),
        ("late reply", {"fault": Fault.DELAY_REPLY, "count": 1, "delay_s": 0.08}, "survive"),
    ]
    for fault in (Fault.OVERLOAD, Fault.OVERHEATING, Fault.ELECTRICAL_SHOCK,
                  Fault.INPUT_VOLTAGE, Fault.MOTOR_ENCODER):
        plans.append((f"{fault.value} at once", {"fault": fault, "immediate": True},
                      "survive"))
    plans += [
        ("overload mid-move", {"fault": Fault.OVERLOAD, "fraction": 0.5}, "survive"),
        ("input voltage mid-move", {"fault": Fault.INPUT_VOLTAGE, "fraction": 0.3}, "survive"),
        ("stall", {"fault": Fault.STALL, "count": 1, "fraction": 0.4}, "one failed"),
        ("persistent encoder error", {"fault": Fault.MOTOR_ENCODER, "immediate": True,
                                      "persistent": True}, "give up"),
        ("no reply x200 (bus dead)", {"fault": Fault.NO_REPLY, "count": 200}, "give up"),
    ]
    for name, spec, expect in plans:
        if quick and name not in QUICK_SERIAL:
            continue

        def body(root: Path, spec: dict[str, Any] = spec, expect: str = expect) -> str:
            motors = load_rig_config().replace(move_timeout_s=0.5, latency_timer_ms=10.0,
                                               reboot_wait_s=0.5)
            holder: dict[str, Any] = {}

            def inject() -> None:
                emu = holder["sim"].emulator
                kw = dict(spec)
                emu.inject(2, kw.pop("fault"), **kw)

            with build(root, poses=poses, motors=motors, hooks={2: inject},
                       max_fail=2) as (sim, session):
                holder["sim"] = sim
                result = session.run()
            sdir = session.cfg.session_dir
            state = result.state.value
            if expect == "survive":
                if state != "done":
                    return f"ended {state}: {result.reason}"
                return check_session(sdir, poses)
            if expect == "one failed":
                if state != "done" or result.failed != 1:
                    return f"ended {state} with {result.failed} failed: {result.reason}"
                problem = check_session(sdir, poses, max_failed=1)
                return problem or _failed_not_at_goal(sdir)
            if state != "failed" or result.exit_code != 1 or not result.reason:
                return f"ended {state} (exit {result.exit_code}), expected a clear failure"
            return check_session(sdir, poses, complete=False, max_failed=None)

        yield run_inproc(Case("serial faults (emulator)", name), body, work)


def _failed_not_at_goal(sdir: Path) -> str:
    """A FAILED (stalled) capture must carry its read-back, not its goal."""
    from recordings.reader import open_session

    for c in open_session(sdir).captures():
        if not c.ok and (c.yaw_ticks, c.pitch_ticks) == (c.goal_yaw_ticks, c.goal_pitch_ticks):
            return f"FAILED capture {c.index} records its goal as read-back"
        if not c.ok and c.move_duration_s <= 0.0:
            return f"FAILED capture {c.index} has move_duration_s {c.move_duration_s}"
    return ""


# ===================================================================== camera faults
def camera_cases(work: Path) -> Iterator[Case]:
    poses = 6
    plans: list[tuple[str, dict[str, Any], str]] = [
        ("frame timeouts x2", {"frame_timeouts": 2}, "survive"),
        ("device lost", {"unplug": True}, "survive"),
        ("never delivers", {"frame_timeouts": 10**6}, "give up"),
    ]
    for name, faults, expect in plans:
        def body(root: Path, faults: dict[str, Any] = faults, expect: str = expect) -> str:
            holder: dict[str, Any] = {}

            def inject() -> None:
                sim = holder["sim"]
                sim.last_camera.inject_faults(**faults)
                if expect == "give up":  # every fresh camera is as dead
                    original = sim.camera_factory

                    def dead() -> Any:
                        cam = original()
                        cam.inject_faults(frame_timeouts=10**6)
                        return cam

                    sim.camera_factory = dead
                    session.rig._camera_factory = dead

            with build(root, poses=poses, hooks={2: inject}, max_fail=2) as (sim, session):
                holder["sim"] = sim
                result = session.run()
            state = result.state.value
            if expect == "survive":
                if state != "done":
                    return f"ended {state}: {result.reason}"
                return check_session(session.cfg.session_dir, poses)
            if state != "failed" or "camera" not in result.reason:
                return f"ended {state}: {result.reason!r}, expected a camera failure"
            return check_session(session.cfg.session_dir, poses, complete=False,
                                 max_failed=None)

        yield run_inproc(Case("camera faults", name), body, work)


# ===================================================================== disk full
def can_unshare() -> bool:
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c",
                            "mount -t tmpfs -o size=64k tmpfs /mnt 2>/dev/null"],
                           capture_output=True, timeout=20, check=False)
    return probe.returncode == 0


def disk_full_case(root: Path, size_kb: int, poses: int) -> dict[str, Any]:
    """Runs inside ``unshare -m``: the session on a tmpfs of ``size_kb``, then 64 MB."""
    mnt = root / "mnt"
    mnt.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(mnt)],
                   check=True)
    cli = Cli(mnt / "w", poses=poses)
    first = cli.run()
    subprocess.run(["mount", "-o", "remount,size=65536k", str(mnt)], check=True)
    final = cli.run()
    problems = ""
    if first[0] == 0:
        problems = f"the run on a {size_kb} kB disk reported success"
    elif first[0] is not None and not any(w in first[1].lower() for w in
                                          ("no space", "disk", "space left")):
        problems = f"no disk-full message: {first[1].strip()[-200:]}"
    if final[0] != 0:
        problems = problems or f"resume exited {final[0]}: {final[1].strip()[-200:]}"
    problems = problems or check_session(session_dir(cli.out), poses)
    return {"runs": [list(first), list(final)], "problems": problems}


def disk_full_cases(work: Path, n: int) -> Iterator[Case]:
    poses = 8
    # the disk fills: while finishing the first segment (its footer), while writing its
    # preamble (the ground-truth mesh attachment comes first), at the rotation to the second
    sizes = [2120, 160, 2250][:n]
    use_ns = can_unshare()
    for size_kb in sizes:
        t0 = time.monotonic()
        root = Path(tempfile.mkdtemp(dir=work))
        case = Case("disk full", f"{size_kb} kB " + ("tmpfs (ENOSPC)" if use_ns
                                                     else "file size limit (EFBIG)"))
        try:
            if use_ns:
                proc = subprocess.run(
                    ["unshare", "-m", sys.executable, __file__, "--disk-full-child",
                     str(root), str(size_kb), str(poses)],
                    capture_output=True, text=True, timeout=240, check=False)
                try:
                    doc = json.loads(proc.stdout.strip().splitlines()[-1])
                except (ValueError, IndexError):
                    case.verdict = "traceback" if TRACEBACK in proc.stderr else "hung"
                    case.detail = proc.stderr.strip()[-200:]
                    yield case
                    continue
                runs = [(r[0], r[1]) for r in doc["runs"]]
                judge(case, runs, doc["problems"])
            else:
                cli = Cli(root / "w", poses=poses)

                def limit(size: int = size_kb * 1024) -> None:
                    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))

                first = cli.run(preexec=limit)
                final = cli.run()
                problems = "" if first[0] != 0 else "the limited run reported success"
                problems = problems or ("" if final[0] == 0 else f"resume exited {final[0]}")
                judge(case, [first, final],
                      problems or check_session(session_dir(cli.out), poses))
        except subprocess.TimeoutExpired:
            case.verdict, case.detail = "hung", "disk-full case did not end"
        finally:
            case.seconds = time.monotonic() - t0
            shutil.rmtree(root, ignore_errors=True)
        yield case


# ===================================================================== read-only dirs
def chattr_works(work: Path) -> bool:
    probe = work / "chattr-probe"
    probe.mkdir(exist_ok=True)
    try:
        made = subprocess.run(["chattr", "+i", str(probe)], check=False, capture_output=True)
        if made.returncode:
            return False
        try:
            (probe / "x").write_text("x")
        except OSError:
            return True
        return False
    except FileNotFoundError:
        return False
    finally:
        subprocess.run(["chattr", "-i", str(probe)], check=False, capture_output=True)
        shutil.rmtree(probe, ignore_errors=True)


@contextlib.contextmanager
def immutable(*paths: Path) -> Iterator[None]:
    for p in paths:
        subprocess.run(["chattr", "+i", str(p)], check=True, capture_output=True)
    try:
        yield
    finally:
        for p in paths:
            subprocess.run(["chattr", "-i", str(p)], check=False, capture_output=True)


READONLY = ("session directory on resume", "object directory (session lock)", "output root",
            "runtime directory")


def readonly_cases(work: Path, n: int) -> Iterator[Case]:
    poses = 8
    if not chattr_works(work):
        return
    for name in READONLY[:n]:
        t0 = time.monotonic()
        cli = Cli(Path(tempfile.mkdtemp(dir=work)) / "w", poses=poses)
        case = Case("read-only directories", name)
        runs: list[tuple[int | None, str]] = []
        problems = ""
        try:
            if name == "session directory on resume":
                proc = cli.start()
                deadline = time.monotonic() + cli.timeout_s
                while (proc.poll() is None and time.monotonic() < deadline
                       and not any(session_dir(cli.out).glob("segment-*.mcap"))):
                    time.sleep(0.05)
                time.sleep(0.3)  # into the first captures
                proc.send_signal(signal.SIGKILL)
                cli.finish(proc)
                sdir = session_dir(cli.out)
                if not sdir.exists():
                    problems = "the first run made no session"
                else:
                    with immutable(sdir):  # a clear error (or nothing to do), no traceback
                        runs.append(cli.run())
            elif name == "output root":
                cli.out.mkdir(parents=True)
                with immutable(cli.out):
                    runs.append(cli.run())
                if runs[-1][0] == 0:
                    problems = "a run into a read-only output root reported success"
            elif name == "runtime directory":
                cli.run_dir.mkdir(parents=True)
                with immutable(cli.run_dir):
                    runs.append(cli.run())
                if runs[-1][0] != 0:  # the status file is optional: the run completes
                    problems = f"exited {runs[-1][0]} for a read-only runtime directory"
            else:  # OUT/OBJECT holds the session lock (.SESSION.lock) and the session
                objdir = cli.out / OBJECT
                objdir.mkdir(parents=True)
                with immutable(objdir):
                    runs.append(cli.run())
                if runs[-1][0] == 0:
                    problems = "a run into a read-only object directory reported success"
            final = cli.run()
            runs.append(final)
            if not problems and final[0] != 0:
                problems = f"after the directory was writable again: exit {final[0]}: " \
                           f"{final[1].strip()[-200:]}"
            problems = problems or check_session(session_dir(cli.out), poses)
            judge(case, runs, problems)
        finally:
            case.seconds = time.monotonic() - t0
            shutil.rmtree(cli.root.parent, ignore_errors=True)
        yield case


# ===================================================================== bad configs
CAMERA_BAD: list[tuple[str, str]] = [
    # (TOML text, key the message must name)
    ("[device]\ndepth_units_m = 1e-6\n", "depth_units_m"),
    ("[device]\ndepth_units_m = 1e-5\n", "depth_units_m"),
    ("[device]\ndepth_units_m = 0.05\n", "depth_units_m"),
    ("[device]\ndepth_units_m = nan\n", "depth_units_m"),
    ("[device]\ndepth_units_m = -0.001\n", "depth_units_m"),
    ("[device]\nexposure_us = 0\n", "exposure_us"),
    ("[device]\nexposure_us = 120000\n", "exposure_us"),
    ("[device]\nlaser_power_mw = 400.0\n", "laser_power_mw"),
    ("[device]\nlaser_power_mw = inf\n", "laser_power_mw"),
    ("[device]\nemitter_enabled = 1\n", "emitter_enabled"),
    ("[device]\npreset_file = \"nope.json\"\n", "preset_file"),
    ("[crop]\nhalf_extent_m = 0.005\n", "half_extent_m"),
    ("[crop]\nhalf_extent_m = 3.0\n", "half_extent_m"),
    ("[crop]\nhalf_extent_m = nan\n", "half_extent_m"),
    ("[crop]\nhalf_extent_m = \"big\"\n", "half_extent_m"),
    ("[sim]\nppx = 1e9\n", "ppx"),
    ("[sim]\nppx = nan\n", "ppx"),
    ("[sim]\nppy = -5.0\n", "ppy"),
    ("[sim]\nppx = 1500.0\n", "ppx"),
    ("[sim]\nppx = 1279.0\nfx = 9000.0\n", "ppx"),
    ("[sim]\nfx = 0.0\n", "fx"),
    ("[sim]\nfy = inf\n", "fy"),
    ("[sim]\nnominal_width = 10\n", "nominal_width"),
    ("[sim]\nserial = \"\"\n", "serial"),
    ("[sim.noise]\nbaseline_m = 0.0\n", "baseline_m"),
    ("[sim.noise]\nmax_disparity_px = 16.0\nbaseline_m = 0.2\n", "max_disparity_px"),
    ("[sim.noise]\ndropout_fraction = 1.0\n", "dropout_fraction"),
    ("[sim.noise]\nflying_pixel_fraction = 2.0\n", "flying_pixel_fraction"),
    ("[sim.noise]\ngrazing_start_deg = 0.0\ngrazing_end_deg = 1.0\n", "grazing_start_deg"),
    ("[sim.noise]\ngrazing_start_deg = 80.0\ngrazing_end_deg = 70.0\n", "grazing_end_deg"),
    ("[sim.noise]\nsubpixel_px = nan\n", "subpixel_px"),
    ("[sim.pose_error]\nrotation_std_deg = 90.0\n", "rotation_std_deg"),
    ("[sim.pose_error]\ntranslation_std_m = -1.0\n", "translation_std_m"),
    ("[stream]\nfps = 1\n", "fps"),
    ("[stream]\nwidth = 10\n", "width"),
    ("[stream]\nheight = 5000\n", "height"),
    ("[stream]\nformat = \"rgb8\"\n", "format"),
    ("[stream]\nwidht = 640\n", "widht"),
    ("[capture]\nframe_timeout_ms = 20\n", "frame_timeout_ms"),
    ("[capture]\nframe_timeout_ms = 1.5\n", "frame_timeout_ms"),
    ("[capture]\nframes_per_capture = 0\n", "frames_per_capture"),
    ("[capture]\nreconnect_wait_s = nan\n", "reconnect_wait_s"),
    ("[filters.spatial]\nsmooth_alpha = 2.0\n", "smooth_alpha"),
    ("[filters.decimation]\nmagnitude = 1\n", "magnitude"),
    ("[filters.hole_filling]\nmode = 7\n", "mode"),
    ("not toml [", "TOML"),
]
MOTOR_BAD: list[tuple[str, str, str]] = [
    # (text in rig.toml, replacement, key the message must name)
    ("timeout_s = 12.0", "timeout_s = nan", "move.timeout_s"),
    ("timeout_s = 12.0", "timeout_s = inf", "move.timeout_s"),
    ("timeout_s = 12.0", "timeout_s = 0.5", "move.timeout_s"),
    ("timeout_s = 12.0", "timeout_s = -1.0", "move.timeout_s"),
    ("tolerance_ticks = 20", "tolerance_ticks = 0", "move.tolerance_ticks"),
    ("tolerance_ticks = 20", "tolerance_ticks = 4000", "move.tolerance_ticks"),
    ("poll_interval_s = 0.01", "poll_interval_s = nan", "move.poll_interval_s"),
    ("on_timeout = \"raise\"", "on_timeout = \"ignore\"", "move.on_timeout"),
    ("baud_rate = 57600", "baud_rate = 56000", "bus.baud_rate"),
    ("comm_retries = 3", "comm_retries = 100", "bus.comm_retries"),
    ("retry_backoff_s = 0.01", "retry_backoff_s = -inf", "bus.retry_backoff_s"),
    ("latency_timer_ms = 16", "latency_timer_ms = nan", "bus.latency_timer_ms"),
    ("reboot_wait_s = 2.0", "reboot_wait_s = 0.0", "bus.reboot_wait_s"),
    ("pitch_ticks = 2048", "pitch_ticks = 100", "park.pitch_ticks"),
    ("yaw_ticks = 2048", "yaw_ticks = 5000", "park.yaw_ticks"),
    ("id = 1\n", "id = 2\n", "motors.pitch.id"),
    ("id = 2\n", "id = 300\n", "motors.yaw.id"),
    ("profile_velocity = 25\n\n[motors.pitch]", "profile_velocity = 1\n\n[motors.pitch]",
     "move.timeout_s"),
    ("shutdown = 52", "shutdown = 52\ntemperature_limit = 30", "temperature_limit"),
    ("shutdown = 52", "shutdown = 52\nmax_voltage_limit = 95", "max_voltage_limit"),
    ("shutdown = 52", "shutdown = 52\nmin_voltage_limit = 130", "min_voltage_limit"),
    ("max_position_limit = 3072", "max_position_limit = 5000", "max_position_limit"),
    ("min_position_limit = 1024", "min_position_limit = 3500", "min_position_limit"),
    ("operating_mode = 3", "operating_mode = 4", "operating_mode"),
    ("drive_mode = 0", "drive_mode = 1", "drive_mode"),
    ("shutdown = 52", "present_position = 5", "present_position"),
    ("shutdown = 52", "baud_rate = 3", "baud_rate"),
    ("model = \"XL430-W250\"", "model = \"AX-12A\"", "model"),
]


def config_cases(work: Path) -> Iterator[Case]:
    from daemon.camera.config import load_camera_config
    from daemon.errors import ConfigError
    from daemon.motors.config import DEFAULT_RIG_CONFIG, load_rig_config

    def expect_refusal(case: Case, load: Callable[[Path], object], path: Path,
                       key: str) -> Case:
        try:
            load(path)
        except ConfigError as exc:
            text = str(exc)
            if str(path) not in text or key not in text:
                case.verdict = "lost/duplicated/wrong"
                case.detail = f"message does not name the file and {key!r}: {text[:160]}"
        except Exception as exc:
            case.verdict, case.detail = "traceback", f"{type(exc).__name__}: {exc}"[:200]
        else:
            case.verdict, case.detail = "lost/duplicated/wrong", "accepted"
        return case

    root = Path(tempfile.mkdtemp(dir=work))
    presets = {"dark.json": '{"exposure": 1}', "nan.json": '{"laser_power": NaN}'}
    for fname, options in presets.items():
        (root / fname).write_text(
            f'{{"format": "topo-nbv-camera-preset", "options": {options}}}')
    bad = [*CAMERA_BAD, (f'[device]\npreset_file = "{root / "dark.json"}"\n', "exposure"),
           (f'[device]\npreset_file = "{root / "nan.json"}"\n', "laser_power")]
    try:
        for i, (text, key) in enumerate(bad):
            path = root / f"cam{i}.toml"
            path.write_text(text)
            yield expect_refusal(Case("bad configs", f"camera {text.strip()[:40]!r}"),
                                 load_camera_config, path, key)
        rig_text = DEFAULT_RIG_CONFIG.read_text()
        for i, (old, new, key) in enumerate(MOTOR_BAD):
            path = root / f"rig{i}.toml"
            path.write_text(rig_text.replace(old, new, 1))
            yield expect_refusal(Case("bad configs", f"motors {new.strip()[:40]!r}"),
                                 load_rig_config, path, key)
        # through the command line: exit 2, a message, no traceback
        cli = Cli(root / "cli", poses=3, timeout_s=60.0)
        for label, cam_text, extra in (
                ("CLI camera depth_units_m = 1e-6", "[device]\ndepth_units_m = 1e-6\n", ()),
                ("CLI camera ppx = nan", "[sim]\nppx = nan\n", ()),
                ("CLI --sim-speed nan", SMALL_CAMERA, ("--sim-speed", "nan")),
                ("CLI --poses 1000000000", SMALL_CAMERA, ("--poses", "1000000000"))):
            cli.camera.write_text(cam_text)
            t0 = time.monotonic()
            code, err = cli.run(*extra)
            case = Case("bad configs", label, seconds=time.monotonic() - t0)
            problems = "" if code == 2 else f"exit {code}, expected 2: {err.strip()[-160:]}"
            yield judge(case, [(code, err)], problems)
    finally:
        shutil.rmtree(root, ignore_errors=True)


# ===================================================================== driver
def inproc_child(group: str, work: Path, n: int, seed: int) -> None:
    """Run one in-process group in this (child) process; one JSON line per case."""
    rng = random.Random(seed)
    gen = {"sigterm": lambda: sigterm_cases(work, n, rng),
           "serial": lambda: serial_cases(work, quick=n == 1),
           "camera": lambda: camera_cases(work)}[group]()
    for case in gen:
        print(json.dumps(dataclasses.asdict(case)), flush=True)


def run_group(group: str, work: Path, n: int, seed: int, limit_s: float) -> list[Case]:
    """An in-process group in a child process (a crash or hang there is a finding too)."""
    proc = subprocess.run([sys.executable, __file__, "--inproc", group, "--work", str(work),
                           "--n", str(n), "--seed", str(seed)],
                          capture_output=True, text=True, timeout=limit_s, check=False)
    cases = []
    for line in proc.stdout.splitlines():
        with contextlib.suppress(ValueError, TypeError):
            cases.append(Case(**json.loads(line)))
    if proc.returncode != 0:
        cases.append(Case(group, "the group's process", "traceback",
                          proc.stderr.strip()[-200:]))
    return cases


def table(cases: list[Case]) -> str:
    classes: dict[str, dict[str, int]] = {}
    for c in cases:
        row = classes.setdefault(c.fault_class, dict.fromkeys(VERDICTS, 0))
        row[c.verdict] += 1
    head = f"{'fault class':<30} {'cases':>5} {'clean':>5} {'traceback':>9} {'hung':>4} " \
           f"{'lost/duplicated/wrong':>21}"
    lines = [head, "-" * len(head)]
    for name, row in classes.items():
        lines.append(f"{name:<30} {sum(row.values()):>5} {row['clean']:>5} "
                     f"{row['traceback']:>9} {row['hung']:>4} "
                     f"{row['lost/duplicated/wrong']:>21}")
    total = {v: sum(r[v] for r in classes.values()) for v in VERDICTS}
    lines.append("-" * len(head))
    lines.append(f"{'total':<30} {sum(total.values()):>5} {total['clean']:>5} "
                 f"{total['traceback']:>9} {total['hung']:>4} "
                 f"{total['lost/duplicated/wrong']:>21}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one or two cases of each class")
    ap.add_argument("--seed", type=int, default=19, help="random moments (default 19)")
    ap.add_argument("--json", action="store_true", help="print the cases as JSON")
    ap.add_argument("--work", type=Path, default=None, help="work directory (default: tmp)")
    ap.add_argument("--only", default="", metavar="CLASSES",
                    help="comma-separated subset: configs, sigkill, sigterm, serial, camera, "
                         "disk, readonly")
    ap.add_argument("--inproc", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--disk-full-child", nargs=3, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.disk_full_child is not None:
        root, size, poses = args.disk_full_child
        print(json.dumps(disk_full_case(Path(root), int(size), int(poses))), flush=True)
        return 0
    if args.inproc is not None:
        inproc_child(args.inproc, args.work, args.n, args.seed)
        return 0

    quick = args.quick
    owned = args.work is None
    work = Path(tempfile.mkdtemp(prefix="nbv-fault-matrix-")) if owned else args.work
    work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    cases: list[Case] = []
    t0 = time.monotonic()
    try:
        steps: list[tuple[str, Callable[[], list[Case]]]] = [
            ("configs", lambda: list(config_cases(work))),
            ("sigkill", lambda: list(sigkill_cases(work, 2 if quick else 24, rng))),
            ("sigterm", lambda: run_group("sigterm", work, 2 if quick else 8, args.seed, 600)),
            ("serial", lambda: run_group("serial", work, 1 if quick else 0, args.seed, 900)),
            ("camera", lambda: run_group("camera", work, 0, args.seed, 600)),
            ("disk", lambda: list(disk_full_cases(work, 1 if quick else 3))),
            ("readonly", lambda: list(readonly_cases(work, 2 if quick else 4))),
        ]
        only = {w.strip() for w in args.only.split(",") if w.strip()}
        unknown = only - {label for label, _ in steps}
        if unknown:
            ap.error(f"--only: unknown class(es) {', '.join(sorted(unknown))}")
        for label, step in steps:
            if only and label not in only:
                continue
            s0 = time.monotonic()
            try:
                got = step()
            except subprocess.TimeoutExpired:
                got = [Case(label, "the whole class", "hung", "time limit")]
            cases += got
            print(f"# {label}: {len(got)} case(s) in {time.monotonic() - s0:.0f} s",
                  file=sys.stderr, flush=True)
    finally:
        if owned:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps({"cases": [dataclasses.asdict(c) for c in cases],
                          "seconds": time.monotonic() - t0}, indent=1))
    else:
        print(table(cases))
        bad = [c for c in cases if c.verdict != "clean"]
        for c in bad:
            print(f"  {c.verdict}: {c.fault_class} / {c.name}: {c.detail}")
        print(f"{len(cases)} cases in {time.monotonic() - t0:.0f} s")
    return 0 if all(c.verdict == "clean" for c in cases) else 1


if __name__ == "__main__":
    sys.exit(main())

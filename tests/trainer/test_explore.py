"""``nbv-train explore`` on the emulated rig: a 4-view episode end to end (every capture in
the recording exactly once, with the episode id), the explorer killed and the server
killed mid-episode (the recording verifies, ``--resume`` completes the episode), the
model policy, the baselines' choices and bad input."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from recordings.layout import list_segments
from recordings.reader import open_session
from recordings.verify import verify
from trainer.actions import ActionGrid
from trainer.errors import DataError
from trainer.explore.client import SimServer
from trainer.explore.loop import ExploreConfig, StepRecord, _stale_count, read_steps
from trainer.explore.policies import FixedPolicy, NewSurfacePolicy, Observation, RandomPolicy

OBJECT = "perforated_cube"
BIN = Path(sys.executable).parent
CAM_TOML = ("[stream]\nwidth = 320\nheight = 180\nfps = 30\n[capture]\nwarmup_frames = 0\n"
            "settle_frames = 0\nframe_timeout_ms = 50\nframe_retries = 1\n"
            "reconnect_budget = 1\nreconnect_wait_s = 0.1\n")


@pytest.fixture
def cam(tmp_path: Path) -> Path:
    path = tmp_path / "cam.toml"
    path.write_text(CAM_TOML)
    return path


def sim_args(cam: Path) -> list[str]:
    return ["--camera-config", str(cam), "--sim-speed", "50"]


def explore_cmd(out: Path, *args: str) -> list[str]:
    return [str(BIN / "nbv-train"), "explore", "-o", str(out), *args]


def sim_explore(out: Path, cam: Path, *args: str) -> list[str]:
    return explore_cmd(out, "--sim", "--object", OBJECT, *[f"--sim-arg={a}" for a in
                                                          sim_args(cam)], *args)


def capture_messages(session_dir: Path) -> list[Any]:
    out: list[Any] = []
    for seg in list_segments(session_dir):
        with seg.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            out.extend(msg for *_, msg in
                       reader.iter_decoded_messages(topics=["/topo_nbv/capture"]))
    return out


def check_episode(out: Path, views: int) -> tuple[list[StepRecord], Path]:
    """The episode is complete and every step's capture is recorded exactly once."""
    doc = json.loads((out / "episode.json").read_text())
    steps = read_steps(out)
    assert [s.step for s in steps] == list(range(views))
    assert doc["finished"] and (out / "union.ply").stat().st_size > 0
    assert (out / "progress.png").exists() and "| 3 |" in (out / "summary.md").read_text()
    session = Path(doc["session_dir"])
    assert verify(session).ok
    msgs = capture_messages(session)
    ok = [m for m in msgs if m.status == 0]
    assert sorted(m.index for m in ok) == sorted(s.index for s in steps)  # each once
    assert len({m.index for m in msgs}) == len(msgs)
    assert {m.session_id for m in msgs} == {doc["episode_id"]}
    assert len({s.action for s in steps}) == views  # no bucket twice
    return steps, session


@pytest.mark.slow
def test_explore_sim_four_view_episode_end_to_end(tmp_path: Path, cam: Path) -> None:
    out = tmp_path / "ep"
    r = subprocess.run(sim_explore(out, cam, "--policy", "new-surface", "--views", "4",
                                   "--episode-id", "ep-e2e"),
                       check=False, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("step ")]
    assert len(lines) == 4
    for field in ("ticks (", "capture ", "realised", "beta0 [", "beta1 [", " V ", "points ",
                  "register ", "betti "):
        assert all(field in ln for ln in lines), (field, lines)
    steps, session = check_episode(out, 4)
    assert session.name == "ep-e2e"
    assert steps[0].realised_reward is None and steps[1].realised_reward is not None
    assert steps[-1].points > steps[0].points  # the union grew
    assert all(s.predicted_reward is None for s in steps)  # a baseline predicts nothing
    # done: a second run refuses the directory, a resume says it is complete
    r2 = subprocess.run(sim_explore(out, cam, "--policy", "new-surface", "--views", "4"),
                        check=False, capture_output=True, text=True, timeout=300)
    assert r2.returncode == 2 and "--resume" in r2.stderr


def _read_until_step(proc: subprocess.Popen[str], step: int) -> list[str]:
    assert proc.stderr is not None
    seen = []
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if line.startswith(f"step {step}:"):
            return seen
    raise AssertionError(f"no step {step} line: {''.join(seen)}")


def _server_pid(log: Path) -> int:
    for line in log.read_text().splitlines():
        if "event=serving" in line:
            return int(line.rsplit("pid=", 1)[1].split()[0])
    raise AssertionError(f"no serving line in {log}")


def _wait_gone(pid: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError(f"process {pid} still alive")


@pytest.mark.slow
def test_explorer_killed_mid_episode_leaves_a_valid_recording_and_resumes(
        tmp_path: Path, cam: Path) -> None:
    out = tmp_path / "ep"
    proc = subprocess.Popen(sim_explore(out, cam, "--policy", "random", "--views", "4",
                                        "--seed", "3"),
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    _read_until_step(proc, 1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    _wait_gone(_server_pid(out / "server.log"))  # the emulated server follows its explorer
    doc = json.loads((out / "episode.json").read_text())
    assert "finished" not in doc
    assert verify(Path(doc["session_dir"])).ok  # the server closed the episode cleanly
    assert 2 <= len(read_steps(out)) < 4
    r = subprocess.run(sim_explore(out, cam, "--policy", "random", "--views", "4", "--seed",
                                   "3", "--resume"),
                       check=False, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming episode" in r.stderr
    check_episode(out, 4)


@pytest.mark.slow
def test_server_killed_mid_episode_stops_the_explorer_and_resume_completes(
        tmp_path: Path, cam: Path) -> None:
    rec = tmp_path / "rec"
    sock_dir = Path(tempfile.mkdtemp(prefix="nbv-test-"))
    sock = sock_dir / "rig.sock"
    out = tmp_path / "ep"
    try:
        server = SimServer(OBJECT, rec, sock, extra_args=sim_args(cam),
                           log_path=tmp_path / "s1.log").start()
        assert server.proc is not None
        proc = subprocess.Popen(explore_cmd(out, "--rig", server.url, "--policy", "fixed",
                                            "--views", "4"),
                                stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        _read_until_step(proc, 1)
        server.proc.send_signal(signal.SIGKILL)
        server.proc.wait(30)
        server.proc = None
        _, rest = proc.communicate(timeout=120)
        assert proc.returncode == 1, rest
        assert "--resume" in rest and "step" in rest  # a clear message, steps kept
        kept = read_steps(out)
        assert len(kept) >= 2
        # every acknowledged capture is in a finished segment already (one segment per
        # capture): only a capture the server was writing when killed can be torn
        session = Path(json.loads((out / "episode.json").read_text())["session_dir"])
        report = open_session(session).report
        finished = {seg.path.name for seg in report.segments if seg.ok}
        assert {s.segment for s in kept} <= finished
        assert len(report.segments) - len(finished) <= 1
        with SimServer(OBJECT, rec, sock, extra_args=sim_args(cam),
                       log_path=tmp_path / "s2.log") as again:
            r = subprocess.run(explore_cmd(out, "--rig", again.url, "--policy", "fixed",
                                           "--views", "4", "--resume"),
                               check=False, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        steps, _ = check_episode(out, 4)
        assert [s.index for s in steps[:len(kept)]] == [s.index for s in kept]
    finally:
        shutil.rmtree(sock_dir, ignore_errors=True)


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from trainer.policy.config import TrainConfig
    from trainer.policy.train import train
    from trainer.testing.tables import synthetic_tables

    tmp = tmp_path_factory.mktemp("explore-model")
    grid = ActionGrid(8, 4)
    cfg = TrainConfig(db=tmp / "t.npz", out=tmp / "m.pt", n_yaw=8, n_pitch=4, cycles=1,
                      train_batches=8, test_batches=1, show_progress=False)
    train(cfg, synthetic_tables(grid, 2, seed=5))
    return cfg.out


@pytest.mark.slow
def test_model_policy_predicts_every_next_view(tmp_path: Path, cam: Path, model: Path) -> None:
    out = tmp_path / "ep"
    r = subprocess.run(sim_explore(out, cam, "--model", str(model), "--views", "3",
                                   "--patience", "3"),
                       check=False, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    steps = read_steps(out)
    assert len(steps) == 3
    assert steps[0].predicted_reward is None
    assert all(s.predicted_reward is not None and np.isfinite(s.predicted_reward)
               for s in steps[1:])
    assert all(s.next_predicted_reward == n.predicted_reward
               for s, n in itertools.pairwise(steps))
    doc = json.loads((out / "episode.json").read_text())
    assert doc["grid"] == [8, 4]  # the model's action grid


@pytest.mark.slow
def test_policy_model_without_model_uses_the_shipped_tree_model(tmp_path: Path,
                                                                cam: Path) -> None:
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

    from trainer.pretrained.shipped import ENV_VAR

    from .test_pretrained import ensemble, export

    with threadpool_limits(1):
        tree_model = export(ensemble(ActionGrid(8, 4)), tmp_path / "default.npz")
    out = tmp_path / "ep"
    r = subprocess.run(sim_explore(out, cam, "--policy", "model", "--views", "4",
                                   "--patience", "4"),
                       check=False, capture_output=True, text=True, timeout=300,
                       env={**os.environ, ENV_VAR: str(tree_model), "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    assert f"no --model: using the shipped model {tree_model} (custom, trained on 3 " \
        "objects at size test, 8 x 4 grid)" in r.stderr
    steps, _ = check_episode(out, 4)
    assert all(s.next_action is not None for s in steps[:-1])
    assert all(s.predicted_reward is None for s in steps)  # scores, not rewards
    doc = json.loads((out / "episode.json").read_text())
    assert doc["grid"] == [8, 4] and doc["model"] == str(tree_model)


# ------------------------------------------------------------------ units
def _obs(grid: ActionGrid, union: np.ndarray, taken: set[int], step: int,
         first: int) -> Observation:
    return Observation(grid, union, (1,), (0,), 2048, 2048, frozenset(taken), step, first)


def test_baselines_choose_allowed_views_deterministically() -> None:
    grid = ActionGrid(20, 10)
    allowed = np.ones(grid.n_actions, dtype=bool)
    first = grid.bucket_of(2048, 2048)
    assert first is not None
    allowed[first] = False
    obs = _obs(grid, np.zeros((0, 3)), {first}, 1, first)
    fixed = FixedPolicy(views=4).choose(obs, allowed).action
    assert grid.split(fixed) == ((grid.split(first)[0] + 5) % 20, grid.split(first)[1])
    a = RandomPolicy(7).choose(obs, allowed).action
    assert a == RandomPolicy(7).choose(obs, allowed).action and allowed[a]
    # a hemisphere of points facing the first camera: new-surface looks from the far side
    d = grid.view_direction(*grid.centre_ticks(first))
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    pts = 0.03 * pts[pts @ -d > 0.2]
    best = NewSurfacePolicy().choose(_obs(grid, pts, {first}, 1, first), allowed).action
    assert grid.angular_difference_deg(best, first) > 120


def test_patience_counts_steps_without_improvement() -> None:
    cfg = ExploreConfig(out=Path(), rig_url="unix:///x", policy="random", patience=2)

    def step(value: float, points: int) -> StepRecord:
        return StepRecord(0, 0, 0, None, 0, 0, 0, 0, 0, points, [], [], value, None, None, "",
                          None, None)

    assert _stale_count(cfg, [step(-5, 100), step(-4, 200)]) == 0
    assert _stale_count(cfg, [step(-5, 100), step(-6, 100), step(-5, 100)]) == 2
    assert _stale_count(cfg, [step(-5, 100), step(-6, 100), step(-7, 150)]) == 0


def test_bad_input_exits_2_with_a_message(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from trainer.cli import main

    def invoke(*args: str) -> tuple[int, str, BaseException | None]:
        r = CliRunner().invoke(main, ["explore", "-o", str(tmp_path / "e"), *args])
        return r.exit_code, r.output, r.exception

    cases: list[tuple[list[str], str]] = [
        (["--sim", "--object", OBJECT], "--model"),
        (["--rig", "unix:///nowhere", "--policy", "fixed", "--resume"], "no episode"),
        (["--sim", "--policy", "fixed"], "--object"),
        (["--rig", "unix:///x", "--policy", "fixed", "--start", "12"], "YAW,PITCH"),
        (["--rig", "unix:///x", "--policy", "fixed", "--voxel", "nan"], "voxel"),
        (["--rig", "unix:///x", "--policy", "fixed", "--views", "0"], "--views"),
    ]
    for args, needle in cases:
        code, output, exc = invoke(*args)
        assert code == 2, (args, output)
        assert needle in output, (args, output)
        assert isinstance(exc, SystemExit), (args, exc)  # a message, no traceback
    code, output, exc = invoke("--rig", "unix:///nowhere/rig.sock", "--policy", "fixed")
    assert code == 1 and "cannot connect" in output and isinstance(exc, SystemExit)


def test_a_torn_last_step_line_is_dropped_and_rewritten(tmp_path: Path) -> None:
    from trainer.explore.loop import write_steps

    rec = StepRecord(0, 5, 0, "segment-00000.mcap", 1, 2, 1, 2, 10, 10, [1], [0], -0.85,
                     None, None, "first", 7, None, {"decision_s": 0.1})
    write_steps(tmp_path, [rec])
    with (tmp_path / "steps.jsonl").open("a") as f:
        f.write('{"step": 1, "action": 7, "ind')  # a kill while appending
    assert read_steps(tmp_path) == [rec]
    write_steps(tmp_path, read_steps(tmp_path))
    assert (tmp_path / "steps.jsonl").read_text().count("\n") == 1
    (tmp_path / "steps.jsonl").write_text('garbage\n{"step": 0}\n')
    with pytest.raises(DataError, match="line 1"):
        read_steps(tmp_path)


def test_a_server_that_refuses_to_start_is_reported_with_its_last_words(tmp_path: Path) -> None:
    from trainer.explore.client import RigConnectionError

    sock_dir = Path(tempfile.mkdtemp(prefix="nbv-test-"))
    try:
        server = SimServer("no_such_object", tmp_path / "rec", sock_dir / "rig.sock",
                           log_path=tmp_path / "server.log")
        with pytest.raises(RigConnectionError) as err:
            server.start()
    finally:
        shutil.rmtree(sock_dir, ignore_errors=True)
    text = str(err.value)
    assert "exited with code 2 before listening" in text and "server.log" in text
    assert "its last words:" in text and "no_such_object" in text

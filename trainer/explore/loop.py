"""One exploration episode: capture, register, Betti numbers and V, choose, move.

Each step takes a view through the rig server (``capture`` at the chosen bucket's centre;
the server records it in the episode's session, whose id is the episode id), registers
it into the episode's frame with the trainer's TUR code (the kinematic transform of the
read-back pose, refined by ICP against the union so far when the check accepts it),
computes the union's Betti numbers at the radii (the model's) and its topological value
V, and lets the policy choose the next bucket among those not yet taken. The episode
stops after ``views`` views, or when for ``patience`` steps in a row neither V rose nor
the union's point count grew by ``min_point_gain``.

Files in ``out`` (the commit point of a step is its line in ``steps.jsonl``, written and
fsync'ed after its view's cloud)::

    episode.json        settings, episode id, rig, where the recording is, end reason
    steps.jsonl         one JSON object per step
    views/step-NNN.npy  the registered view (object frame, voxel-filtered)
    union.ply           the union (object frame)
    summary.md          table of the steps and the plot progress.png
    recordings/         with --sim: the emulated server's recording root (and server.log)

``--resume`` reads them back, reopens the episode on the server (which repairs a
segment its death tore), takes over a capture the server recorded but the explorer did
not log (fetched from the recording), and continues.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry
from trainer.actions import ActionGrid
from trainer.errors import ConfigError, DataError, TrainerError
from trainer.explore.client import CaptureReply, RigClient, RigError, SimServer
from trainer.explore.config import (
    POLICY_NAMES,  # noqa: F401  (re-exported)
    ExploreConfig,
)
from trainer.explore.policies import (
    Choice,
    FixedPolicy,
    ModelPolicy,
    NewSurfacePolicy,
    Observation,
    Policy,
    RandomPolicy,
    TreeModelPolicy,
)

EPISODE_FILE = "episode.json"
STEPS_FILE = "steps.jsonl"
DEFAULT_VOXEL_M = 0.0005  # the view store's (trainer.tur.union.DEFAULT_VOXEL_SIZE_M)


class ExploreError(TrainerError):
    """The episode stopped on a fault (rig gone, failed move or capture); resumable."""


@dataclass
class StepRecord:
    """One step of the episode (a line of steps.jsonl)."""

    step: int
    action: int
    index: int  # capture index in the recording
    segment: str | None
    goal_yaw_ticks: int
    goal_pitch_ticks: int
    yaw_ticks: int
    pitch_ticks: int
    view_points: int
    points: int  # of the union after this view
    beta0: list[int]
    beta1: list[int]
    value: float  # V of the union
    realised_reward: float | None  # V - V of the previous union (None at step 0)
    predicted_reward: float | None  # the model's prediction for this view (None: baseline)
    registration: str  # "icp" (accepted), "kinematic: <why>" or "first"
    next_action: int | None  # chosen for the next step (None: the episode ends here)
    next_predicted_reward: float | None
    timing_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ExploreResult:
    episode_id: str
    out: Path
    steps: tuple[StepRecord, ...]
    reason: str  # why it ended
    session_dir: str


# ------------------------------------------------------------------ helpers
def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def _append_line(path: Path, doc: dict[str, Any]) -> None:
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps(doc) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_steps(out: Path) -> list[StepRecord]:
    """The logged steps (a torn last line, from a kill while writing it, is dropped)."""
    path = Path(out) / STEPS_FILE
    if not path.exists():
        return []
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    steps: list[StepRecord] = []
    for n, line in enumerate(lines):
        try:
            steps.append(StepRecord(**json.loads(line)))
        except (ValueError, TypeError) as exc:
            if n == len(lines) - 1:
                break  # torn by a kill
            raise DataError(f"{path}: line {n + 1} is not a step record: {exc}") from exc
    if [s.step for s in steps] != list(range(len(steps))):
        raise DataError(f"{path}: steps are not numbered 0..{len(steps) - 1}")
    return steps


def write_steps(out: Path, steps: list[StepRecord]) -> None:
    """Rewrite steps.jsonl (on resume: drops a torn last line before appending)."""
    _atomic_write(Path(out) / STEPS_FILE, "".join(json.dumps(asdict(s)) + "\n" for s in steps))


def _is_portable(path: Path) -> bool:
    from trainer.pretrained.info import is_portable

    return is_portable(path)


def _view_path(out: Path, step: int) -> Path:
    return Path(out) / "views" / f"step-{step:03d}.npy"


class _Episode:
    """The state of the episode and the per-step computations."""

    def __init__(self, cfg: ExploreConfig, rig: RigGeometry) -> None:
        from trainer.topology import DEFAULT_ALPHA, DEFAULT_RADII_M

        self.cfg = cfg
        self.rig = rig
        self.predictor: Any = None
        self.notes: list[str] = []  # for the user, said once the episode starts
        if cfg.model is not None and _is_portable(cfg.model):
            from trainer.pretrained.predictor import TreePredictor

            self.predictor = TreePredictor.load(cfg.model)
            g = self.predictor.grid
            if g.rig != rig:
                self.notes.append("warning: the rig's geometry differs from the model's; "
                                  "the model's features use its own, buckets are the rig's")
            self.grid = ActionGrid(g.n_yaw, g.n_pitch, rig=rig)
            radii = self.predictor.radii_m
            voxel = self.predictor.view_voxel_m
            alpha = self.predictor.model.metadata.training.alpha
        elif cfg.model is not None:
            from trainer.policy.predict import NbvPredictor

            self.predictor = NbvPredictor.load(cfg.model)
            g = self.predictor.grid
            self.grid = ActionGrid(g.n_yaw, g.n_pitch, rig=rig)
            radii = self.predictor.radii_m
            voxel = self.predictor.checkpoint.view_voxel_m
            alpha = self.predictor.config.alpha
        else:
            n_yaw, n_pitch = cfg.grid or (20, 10)
            self.grid = ActionGrid(n_yaw, n_pitch, rig=rig)
            radii, voxel, alpha = DEFAULT_RADII_M, None, DEFAULT_ALPHA
        self.radii_m = tuple(cfg.radii_m) if cfg.radii_m is not None else tuple(radii)
        self.voxel_m = cfg.voxel_m if cfg.voxel_m is not None else (voxel or DEFAULT_VOXEL_M)
        self.alpha = cfg.alpha if cfg.alpha is not None else float(alpha)
        self.policy = self._policy()
        self.views: list[NDArray[np.float32]] = []
        self.union = np.zeros((0, 3), dtype=np.float64)
        self.steps: list[StepRecord] = []
        self._reg_union: Any = None

    def _policy(self) -> Policy:
        name = self.cfg.policy
        if name == "model":
            from trainer.pretrained.predictor import TreePredictor

            if isinstance(self.predictor, TreePredictor):
                return TreeModelPolicy(self.predictor)
            return ModelPolicy(self.predictor)
        if name == "random":
            return RandomPolicy(self.cfg.seed)
        if name == "new-surface":
            return NewSurfacePolicy(seed=self.cfg.seed)
        return FixedPolicy(self.cfg.views)

    def start_action(self) -> int:
        cfg = self.cfg
        if cfg.start_yaw_ticks is not None and cfg.start_pitch_ticks is not None:
            a = self.grid.bucket_of(cfg.start_yaw_ticks, cfg.start_pitch_ticks)
            if a is None:
                raise ConfigError(f"start pitch {cfg.start_pitch_ticks} ticks is outside the "
                                  "rig's pitch limits")
            return a
        a = self.grid.bucket_of(self.rig.yaw.zero_ticks, self.rig.pitch.zero_ticks)
        return 0 if a is None else a

    def taken(self) -> frozenset[int]:
        out = set()
        for s in self.steps:
            b = self.grid.bucket_of(s.yaw_ticks, s.pitch_ticks)
            out.add(s.action)
            if b is not None:
                out.add(b)
        return frozenset(out)

    def restore(self, steps: list[StepRecord]) -> None:
        for s in steps:
            path = _view_path(self.cfg.out, s.step)
            try:
                view = np.load(path)
            except (OSError, ValueError) as exc:
                raise DataError(f"cannot read {path} of step {s.step} to resume: {exc}") \
                    from exc
            self.views.append(view.astype(np.float32))
            self.steps.append(s)
        if self.views:
            self.union = self._union_of(self.views)
            self._reg_union = None

    def _union_of(self, views: list[NDArray[np.float32]]) -> NDArray[np.float64]:
        from trainer.tur.union import voxel_filter

        pts = np.concatenate(views) if views else np.zeros((0, 3), np.float32)
        if pts.shape[0] == 0:
            return np.zeros((0, 3), dtype=np.float64)
        return voxel_filter(pts, self.voxel_m).astype(np.float64)

    # ------------------------------------------------------------ one step
    def register(self, cap: CaptureReply) -> tuple[NDArray[np.float32], str]:
        """The view in the episode's frame: kinematic, refined by ICP onto the union."""
        from trainer.tur.transform import apply, camera_position_object_m, kinematic_transform
        from trainer.tur.union import voxel_filter

        T = kinematic_transform(self.rig, cap.yaw_ticks, cap.pitch_ticks)
        view = apply(T, cap.points_m)
        how = "first"
        if self.views and self.cfg.icp and view.shape[0]:
            from trainer.tur.registration import RegistrationConfig, prepare, register

            reg_cfg = RegistrationConfig()
            axis = self.rig.yaw.rotation_axis
            src = prepare(view, reg_cfg, camera_position_object_m(
                self.rig, cap.yaw_ticks, cap.pitch_ticks), exclude_axis=axis)
            if self._reg_union is None:
                self._reg_union = prepare(self.union, reg_cfg, None, exclude_axis=axis)
            out = register(src, self._reg_union, reg_cfg)
            if out.accepted:
                view = apply(out.transformation, view)
                how = "icp"
            else:
                how = f"kinematic: {out.reason}"
        elif self.views:
            how = "kinematic"
        if view.shape[0]:
            view = voxel_filter(view, self.voxel_m)
        return view, how

    def betti(self, union: NDArray[np.float64]) -> tuple[tuple[int, ...], tuple[int, ...],
                                                          float]:
        from trainer.topology import BettiNumbers, compute_betti, topological_value

        if union.shape[0] == 0:
            b = BettiNumbers(self.radii_m, tuple(0 for _ in self.radii_m),
                             tuple(0 for _ in self.radii_m), 0)
        else:
            b = compute_betti(union, self.radii_m)
        return tuple(b.beta0), tuple(b.beta1), topological_value(b, self.alpha)

    def choose(self, b0: tuple[int, ...], b1: tuple[int, ...], cap: CaptureReply,
               first_action: int) -> Choice | None:
        taken = self.taken()
        allowed = np.ones(self.grid.n_actions, dtype=bool)
        allowed[list(taken)] = False
        if not allowed.any():
            return None
        obs = Observation(self.grid, self.union, b0, b1, cap.yaw_ticks, cap.pitch_ticks,
                          taken, len(self.steps), first_action, views=tuple(self.views),
                          view_poses=tuple((s.yaw_ticks, s.pitch_ticks) for s in self.steps))
        try:
            return self.policy.choose(obs, allowed)
        except ConfigError as exc:
            if "no allowed action" in str(exc):
                return None
            raise


# ------------------------------------------------------------------ the loop
def _format_step(s: StepRecord) -> str:
    pr = "-" if s.predicted_reward is None else f"{s.predicted_reward:+.2f}"
    rr = "-" if s.realised_reward is None else f"{s.realised_reward:+.2f}"
    t = s.timing_s
    return (f"step {s.step}: view {s.action} ticks ({s.yaw_ticks}, {s.pitch_ticks}) "
            f"capture {s.index} | reward predicted {pr} realised {rr} | "
            f"beta0 {s.beta0} beta1 {s.beta1} V {s.value:.2f} points {s.points} | "
            f"move {t.get('move_s', 0):.2f}s grab {t.get('grab_s', 0):.2f}s "
            f"register {t.get('register_s', 0):.2f}s betti {t.get('betti_s', 0):.2f}s "
            f"predict {t.get('predict_s', 0):.3f}s")


def _load_episode_file(out: Path) -> dict[str, Any] | None:
    path = out / EPISODE_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(f"{path} is not readable: {exc}") from exc
    if not isinstance(doc, dict) or "episode_id" not in doc:
        raise DataError(f"{path} is not an episode file")
    return doc


def run(cfg: ExploreConfig) -> ExploreResult:
    """Run (or with ``cfg.resume`` continue) one episode; raises ExploreError on a fault
    (every step so far is kept) and ConfigError for bad settings."""
    from recordings.layout import new_session_id

    echo = cfg.echo or (lambda text: print(text, file=sys.stderr))
    out = Path(cfg.out)
    existing = _load_episode_file(out)
    if existing is not None and not cfg.resume:
        raise ConfigError(f"{out} already holds episode {existing['episode_id']}; "
                          "continue it with --resume or choose another -o")
    if existing is None and cfg.resume:
        raise ConfigError(f"{out} holds no episode to resume ({EPISODE_FILE} missing)")
    if existing is not None:
        for key, want in (("policy", cfg.policy), ("object", cfg.sim_object)):
            if cfg.sim_object is None and key == "object":
                continue
            if existing.get(key) != want:
                raise ConfigError(f"episode {existing['episode_id']} in {out} was run with "
                                  f"{key} {existing.get(key)!r}, not {want!r}")
        episode_id = str(existing["episode_id"])
    else:
        episode_id = cfg.episode_id or new_session_id()
    (out / "views").mkdir(parents=True, exist_ok=True)

    server: SimServer | None = None
    sock_dir: str | None = None
    url = cfg.rig_url
    try:
        if cfg.sim_object is not None:
            sock_dir = tempfile.mkdtemp(prefix="nbv-rig-")
            server = SimServer(cfg.sim_object, out / "recordings", Path(sock_dir) / "rig.sock",
                               extra_args=cfg.sim_args, log_path=out / "server.log")
            echo(f"starting the emulated rig ({cfg.sim_object}); log {out / 'server.log'}")
            try:
                server.start()
            except RigError as exc:
                raise ExploreError(str(exc)) from exc
            url = server.url
        assert url is not None
        return _run_episode(cfg, url, episode_id, existing, echo)
    finally:
        if server is not None:
            server.close()
        if sock_dir is not None:
            shutil.rmtree(sock_dir, ignore_errors=True)


def _run_episode(cfg: ExploreConfig, url: str, episode_id: str,
                 existing: dict[str, Any] | None, echo: Callable[[str], None]) -> ExploreResult:
    out = Path(cfg.out)
    client = RigClient(url, token=cfg.token, timeout_s=cfg.timeout_s)
    try:
        hello = client.connect()
    except RigError as exc:
        raise ExploreError(f"rig server {url}: {exc}") from exc
    try:
        if existing is not None and existing.get("object") not in (None, hello.get("object")):
            raise ConfigError(f"episode {episode_id} explores {existing.get('object')!r}; the "
                              f"rig server at {url} has {hello.get('object')!r} on it")
        rig = RigGeometry.from_dict(hello["rig"])
        ep = _Episode(cfg, rig)
        for note in ep.notes:
            echo(note)
        try:
            opened = client.request("open", episode=episode_id)
        except RigError as exc:
            raise ExploreError(f"opening episode {episode_id}: {exc}") from exc
        doc = dict(existing or {})
        doc.update(episode_id=episode_id, policy=cfg.policy, object=hello.get("object"),
                   views=cfg.views, patience=cfg.patience, seed=cfg.seed,
                   model=str(cfg.model) if cfg.model else None, rig_url=cfg.rig_url,
                   sim=cfg.sim_object is not None, session_dir=opened["session_dir"],
                   grid=[ep.grid.n_yaw, ep.grid.n_pitch], radii_m=list(ep.radii_m),
                   voxel_m=ep.voxel_m, alpha=ep.alpha, rig=hello["rig"])
        doc.pop("finished", None)
        _atomic_write(out / EPISODE_FILE, json.dumps(doc, indent=1))
        steps = read_steps(out) if existing is not None else []
        if existing is not None:
            write_steps(out, steps)
        ep.restore(steps)
        logged = {s.index for s in steps}
        last_index = max(logged, default=-1)
        orphans = [c for c in opened["captures"]
                   if c["index"] > last_index and c["ok"] and c["index"] not in logged]
        if steps:
            echo(f"resuming episode {episode_id}: {len(steps)} step(s) logged, "
                 f"{len(orphans)} capture(s) recorded but not logged")
        else:
            echo(f"episode {episode_id}: recording to {opened['session_dir']}")
        reason = _loop(cfg, ep, client, orphans, echo)
        doc["finished"] = reason
        _atomic_write(out / EPISODE_FILE, json.dumps(doc, indent=1))
        _write_outputs(out, ep, episode_id, reason, doc)
        echo(f"episode {episode_id}: {reason}; {len(ep.steps)} view(s), "
             f"{ep.union.shape[0]} points; {out / 'summary.md'}")
        return ExploreResult(episode_id, out, tuple(ep.steps), reason, opened["session_dir"])
    finally:
        client.close()


def _loop(cfg: ExploreConfig, ep: _Episode, client: RigClient,
          orphans: list[dict[str, Any]], echo: Callable[[str], None]) -> str:
    first_action = ep.steps[0].action if ep.steps else ep.start_action()
    stale = _stale_count(cfg, ep.steps)
    while True:
        if len(ep.steps) >= cfg.views:
            return f"{cfg.views} view(s) taken"
        if stale >= cfg.patience:
            return (f"no improvement of V or of the point count for {cfg.patience} "
                    "step(s) (--patience)")
        if ep.steps:
            prev = ep.steps[-1]
            if prev.next_action is None:
                return "every bucket taken"
            action, predicted = prev.next_action, prev.next_predicted_reward
        else:
            action, predicted = first_action, None
        goal = ep.grid.centre_ticks(action)
        t0 = time.perf_counter()
        try:
            cap = (client.fetch(int(orphans.pop(0)["index"])) if orphans
                   else client.capture(*goal))
        except RigError as exc:
            raise ExploreError(f"step {len(ep.steps)} (view {action}, ticks {goal}): {exc}; "
                               f"{len(ep.steps)} step(s) kept, continue with --resume") \
                from exc
        capture_s = time.perf_counter() - t0
        step = _process(cfg, ep, cap, action=action, predicted=predicted,
                        first_action=first_action, capture_s=capture_s)
        echo(_format_step(step))
        stale = _stale_count(cfg, ep.steps)


def _stale_count(cfg: ExploreConfig, steps: list[StepRecord]) -> int:
    """Steps in a row, at the end, that improved neither V nor the point count."""
    best_v, best_n, stale = -math.inf, 0, 0
    for s in steps:
        improved = s.value > best_v or s.points > best_n * (1 + cfg.min_point_gain)
        stale = 0 if improved else stale + 1
        best_v, best_n = max(best_v, s.value), max(best_n, s.points)
    return stale


def _process(cfg: ExploreConfig, ep: _Episode, cap: CaptureReply, *, action: int,
             predicted: float | None, first_action: int, capture_s: float) -> StepRecord:
    t0 = time.perf_counter()
    view, how = ep.register(cap)
    t1 = time.perf_counter()
    union = ep._union_of([*ep.views, view])
    b0, b1, value = ep.betti(union)
    t2 = time.perf_counter()
    prev_value = ep.steps[-1].value if ep.steps else None
    ep.views.append(view)
    ep.union = union
    ep._reg_union = None
    n = len(ep.steps)
    record = StepRecord(
        step=n, action=action, index=cap.index, segment=cap.segment,
        goal_yaw_ticks=cap.goal_yaw_ticks, goal_pitch_ticks=cap.goal_pitch_ticks,
        yaw_ticks=cap.yaw_ticks, pitch_ticks=cap.pitch_ticks, view_points=int(view.shape[0]),
        points=int(union.shape[0]), beta0=list(b0), beta1=list(b1), value=value,
        realised_reward=None if prev_value is None else value - prev_value,
        predicted_reward=predicted, registration=how, next_action=None,
        next_predicted_reward=None)
    ep.steps.append(record)
    choice = None
    if n + 1 < cfg.views and _stale_count(cfg, ep.steps) < cfg.patience:
        choice = ep.choose(b0, b1, cap, first_action)
    t3 = time.perf_counter()
    if choice is not None:
        record.next_action = choice.action
        record.next_predicted_reward = choice.predicted_reward
    record.timing_s = {
        "capture_s": capture_s, "move_s": cap.timing.get("move_s", cap.move_duration_s),
        "grab_s": cap.timing.get("grab_s", 0.0), "write_s": cap.timing.get("write_s", 0.0),
        "register_s": t1 - t0, "betti_s": t2 - t1, "predict_s": t3 - t2,
        "decision_s": t3 - t0}
    np.save(_view_path(cfg.out, n), view)
    _append_line(Path(cfg.out) / STEPS_FILE, asdict(record))
    return record


def _write_outputs(out: Path, ep: _Episode, episode_id: str, reason: str,
                   doc: dict[str, Any]) -> None:
    from trainer.explore.report import write_summary
    from trainer.tur.io import write_cloud

    write_cloud(out / "union.ply", ep.union)
    write_summary(out, episode_id, ep.steps, reason, doc)

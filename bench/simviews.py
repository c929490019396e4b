"""Views of a catalogue object through the simulated D415, at the project's default settings,
for the benchmarks (shared by ``hash_bench.py`` and ``betti_bench.py``).

One view per bucket centre of an :class:`~trainer.actions.ActionGrid`
(``grid.centre_ticks(a)``): :class:`daemon.sim.camera.SimCamera` with the camera config
(default: the shipped ``firmware_config/camera/d415.toml``, 1280 x 720, +-0.1 m crop)
renders the object, adds the D415 noise model and runs the real librealsense filter
chain, ``rs.pointcloud`` and crop; ``capture().points_m`` is the cropped camera-frame
cloud. It is put in the object frame and filtered with the view store's default
(``filter_cloud(cloud, UnionConfig())``: 0.5 mm voxel, grid anchored at the object origin).

Registration is skipped. The simulator knows where the object was, so a view is placed
with its true pose (``placement="true"``, the default): the rig's kinematic transform
``RigGeometry.object_from_camera(yaw, pitch)`` combined with the pose error the simulator
drew for that capture (the manipulator bending, 0.3 deg / 0.5 mm per axis by default), i.e.
what a perfect registration would give. ``placement="kinematic"`` uses the kinematic
transform alone (what an unregistered store holds: views misaligned by that pose error).
The ticks are the bucket centres (integers), so the kinematic part is exact up to tick
rounding.

Seeded: capture ``k`` of the camera uses generators seeded with ``(seed, k, ...)``, and
the views are captured in increasing action order. Rendered views are cached as one .npz
under :func:`cache_root` keyed by everything that decides them (object, grid, actions,
camera config and its preset file, placement, filter, rig, seed, and the source of the
simulator, the catalogue and this module), so a rerun skips the render (~7 s for 200
views); :attr:`SimViews.cache_hit` says which happened. Writing a file deletes the
object's files for the same grid made by other source code (stale after an edit).

The bench scripts import this as ``bench.simviews`` (they put the repository root on
``sys.path``); daemon and trainer are both used here, which only a bench or a test may do.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.testing.view_sources import pack_clouds, unpack_clouds
from trainer.tur.transform import apply
from trainer.tur.union import UnionConfig, filter_cloud

FORMAT_VERSION = 1
PLACEMENTS = ("true", "kinematic")


@dataclass(frozen=True)
class SimViewsConfig:
    """What to render. ``actions`` None: every bucket of the ``n_yaw`` x ``n_pitch`` grid;
    ``camera_config`` None: the shipped default."""

    object_name: str = "bunny"
    n_yaw: int = 20
    n_pitch: int = 10
    actions: tuple[int, ...] | None = None
    camera_config: Path | None = None
    placement: str = "true"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.placement not in PLACEMENTS:
            raise ValueError(f"placement must be one of {PLACEMENTS}, got {self.placement!r}")
        grid = ActionGrid(self.n_yaw, self.n_pitch)  # checks the grid size
        if self.actions is not None:
            bad = [a for a in self.actions if not 0 <= a < grid.n_actions]
            if bad:
                raise ValueError(f"actions {bad} are outside 0..{grid.n_actions - 1}")

    @property
    def grid(self) -> ActionGrid:
        return ActionGrid(self.n_yaw, self.n_pitch)

    def action_list(self) -> list[int]:
        if self.actions is None:
            return list(range(self.grid.n_actions))
        return sorted(set(self.actions))


@dataclass(frozen=True)
class SimViews:
    """Filtered object-frame views (float32, metres) of the actions that saw something."""

    config: SimViewsConfig
    grid: ActionGrid
    clouds: dict[int, NDArray[np.float32]]
    raw_points: dict[int, int]  # points of the cropped cloud before the filter, per action
    camera: str  # "<width>x<height> from <config file>"
    render_s: float  # time the render took (when it was made, if this is a cache hit)
    cache_hit: bool
    cache_path: Path | None

    @property
    def voxel_size_m(self) -> float | None:
        return UnionConfig().voxel_size_m

    @property
    def registration_mode(self) -> str:
        return f"sim-{self.config.placement}-pose"

    def describe(self) -> str:
        """One line: object, views, points per view, where they came from."""
        sizes = sorted(len(c) for c in self.clouds.values())
        raw = sorted(self.raw_points.values())
        if sizes:
            pts = (f"points per view min/median/max {sizes[0]}/"
                   f"{int(statistics.median(sizes))}/{sizes[-1]} after the "
                   f"{_voxel_mm(self.voxel_size_m)} filter "
                   f"({raw[0]}/{int(statistics.median(raw))}/{raw[-1]} cropped)")
        else:
            pts = "no points"
        origin = (f"cache hit {self.cache_path}" if self.cache_hit
                  else f"rendered in {self.render_s:.1f} s")
        if not self.cache_hit and self.cache_path is not None:
            origin += f", cached as {self.cache_path}"
        return (f"{self.config.object_name}: {len(self.clouds)} views of "
                f"{len(self.config.action_list())} buckets ({self.grid.n_yaw}x"
                f"{self.grid.n_pitch} grid), simulated D415 {self.camera}, "
                f"{self.config.placement} pose; {pts}; {origin}")


def _voxel_mm(v: float | None) -> str:
    return "no voxel" if v is None else f"{v * 1000:g} mm voxel"


def cache_root() -> Path:
    """``$TOPO_NBV_CACHE_DIR`` or ``$XDG_CACHE_HOME/topo-nbv`` (``~/.cache/topo-nbv``),
    then ``bench/`` (the daemon keeps its meshes next to it)."""
    env = os.environ.get("TOPO_NBV_CACHE_DIR")
    base = Path(env) if env else (
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "topo-nbv")
    return base / "bench"


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """sha256 over the source of every module that decides what a view looks like."""
    import daemon.camera.config
    import daemon.camera.driver
    import daemon.camera.processing
    import daemon.sim.camera
    import daemon.sim.d415_noise
    import daemon.sim.objects
    import daemon.sim.scene
    import daemon.sim.software_device
    import recordings.rig
    import trainer.actions
    import trainer.tur.transform
    import trainer.tur.union

    mods: list[Any] = [
        daemon.camera.config, daemon.camera.driver, daemon.camera.processing,
        daemon.sim.camera, daemon.sim.d415_noise, daemon.sim.objects, daemon.sim.scene,
        daemon.sim.software_device, recordings.rig, trainer.actions, trainer.tur.transform,
        trainer.tur.union, sys.modules[__name__],
    ]
    h = hashlib.sha256()
    for m in mods:
        h.update(Path(m.__file__).read_bytes())
    return h.hexdigest()


def _camera(cfg: SimViewsConfig) -> Any:
    from daemon.camera.config import load_camera_config

    return load_camera_config(cfg.camera_config)


def cache_key(cfg: SimViewsConfig) -> str:
    """Hex digest of everything that decides the views (see the module)."""
    from daemon.sim.objects import cache_key as mesh_key

    cam = _camera(cfg)
    cam_dict = dataclasses.asdict(cam)
    cam_dict.pop("source_path", None)
    preset = cam.device.preset_file
    parts = {
        "format": FORMAT_VERSION,
        "views": dataclasses.asdict(dataclasses.replace(cfg, camera_config=None, actions=None)),
        "actions": cfg.action_list(),
        "camera": cam_dict,
        "preset": (hashlib.sha256(Path(preset).read_bytes()).hexdigest()
                   if preset is not None else None),
        "union": dataclasses.asdict(UnionConfig()),
        "rig": repr(cfg.grid.rig),
        "mesh": mesh_key(),
        "source": _source_digest(),
    }
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _prefix(cfg: SimViewsConfig) -> str:
    n = "all" if cfg.actions is None else f"{len(cfg.action_list())}a"
    return f"simviews-{cfg.object_name}-{cfg.n_yaw}x{cfg.n_pitch}-{n}-"


def cache_path(cfg: SimViewsConfig, root: Path | None = None) -> Path:
    """``<root>/simviews-<object>-<grid>-<all|Na>-<source digest>-<key>.npz``."""
    root = cache_root() if root is None else root
    return root / f"{_prefix(cfg)}{_source_digest()[:8]}-{cache_key(cfg)[:16]}.npz"


def _prune_stale(path: Path, cfg: SimViewsConfig) -> None:
    """Delete this object's and grid's cached views made by other source code."""
    src = _source_digest()[:8]
    for old in path.parent.glob(f"{_prefix(cfg)}*.npz"):
        rest = old.name[len(_prefix(cfg)):].split("-")
        if len(rest) == 2 and rest[0] != src:
            old.unlink(missing_ok=True)


class _Pose:
    """The pose callable SimCamera asks at each capture (the daemon passes the motors')."""

    def __init__(self) -> None:
        self.ticks = (2048, 2048)

    def __call__(self) -> tuple[int, int]:
        return self.ticks


def render(cfg: SimViewsConfig, progress: bool = True) -> tuple[
        dict[int, NDArray[np.float32]], dict[int, int], str]:
    """Render, place and filter the views (no cache): (clouds, raw point counts, camera)."""
    from daemon.sim.camera import SimCamera

    cam_cfg = _camera(cfg)
    grid = cfg.grid
    rig = grid.rig
    pose = _Pose()
    union_cfg = UnionConfig()
    clouds: dict[int, NDArray[np.float32]] = {}
    raw: dict[int, int] = {}
    actions = cfg.action_list()
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(actions), unit="view", desc=f"render {cfg.object_name}",
                   disable=None, leave=False)
    with SimCamera(cam_cfg, rig, cfg.object_name, pose, seed=cfg.seed) as cam:
        for a in actions:
            pose.ticks = grid.centre_ticks(a)
            points = cam.capture().points_m
            if cfg.placement == "true":
                assert cam.last_pose is not None
                T = np.asarray(np.linalg.inv(cam.last_pose.camera_from_object), np.float64)
            else:
                T = rig.object_from_camera(*pose.ticks)
            raw[a] = len(points)
            if len(points):
                cloud = filter_cloud(apply(T, points), union_cfg)
                if len(cloud):
                    clouds[a] = np.ascontiguousarray(cloud, dtype=np.float32)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    st = cam_cfg.stream
    src = cam_cfg.source_path.name if cam_cfg.source_path is not None else "defaults"
    return clouds, raw, f"{st.width}x{st.height} ({src})"


def _save(path: Path, clouds: dict[int, NDArray[np.float32]], raw: dict[int, int],
          camera: str, render_s: float) -> None:
    actions, offsets, points = pack_clouds(clouds)
    meta = {"camera": camera, "render_s": render_s,
            "raw_points": {str(a): n for a, n in raw.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), points=points, offsets=offsets,
                     actions=actions)
        Path(tmp).replace(path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path) -> tuple[dict[int, NDArray[np.float32]], dict[int, int], str, float]:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        points = np.asarray(z["points"], dtype=np.float32)
        offsets = z["offsets"]
        actions = z["actions"]
    clouds = unpack_clouds(points, offsets, actions)
    raw = {int(a): int(n) for a, n in meta["raw_points"].items()}
    return clouds, raw, str(meta["camera"]), float(meta["render_s"])


def load_views(cfg: SimViewsConfig, cache: bool = True, cache_dir: Path | None = None,
               progress: bool = True) -> SimViews:
    """The views of ``cfg``: from the cache when there, else rendered (and cached, unless
    ``cache`` is False). An unreadable or unwritable cache only costs the render."""
    path = cache_path(cfg, cache_dir) if cache else None
    if path is not None and path.is_file():
        try:
            clouds, raw, camera, render_s = _load(path)
        except (OSError, KeyError, ValueError) as exc:
            print(f"(ignoring unreadable view cache {path}: {exc})", file=sys.stderr)
        else:
            return SimViews(cfg, cfg.grid, clouds, raw, camera, render_s, True, path)
    t0 = time.perf_counter()
    clouds, raw, camera = render(cfg, progress=progress)
    render_s = time.perf_counter() - t0
    if path is not None:
        try:
            _save(path, clouds, raw, camera, render_s)
            _prune_stale(path, cfg)
        except OSError as exc:
            print(f"(cannot cache views in {path.parent}: {exc})", file=sys.stderr)
            path = None
    return SimViews(cfg, cfg.grid, clouds, raw, camera, render_s, False, path)

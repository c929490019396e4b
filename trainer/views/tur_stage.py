"""The ``nbv-train tur`` stage: the union of chosen bucket views of one object, to a file.

Views are named by bucket: ``Y,P`` (yaw bucket, pitch bucket; the default), ``a:N``
(action index ``N = n_pitch * Y + P``) or ``t:YAW,PITCH`` (encoder ticks, resolved to
the bucket that pose falls in). Each view is the bucket's representative (the capture
nearest to its centre).

``global`` mode (default) takes the views from the registered view store (built or
refreshed as needed), so the union is a concatenation. ``pairwise`` mode does what the
paper's TUR did, for just these views: in the given order, each view is registered to
the growing union of the ones before it.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.errors import ConfigError, DataError
from trainer.tur.io import write_cloud, write_preview
from trainer.tur.multiview import MultiviewReport, ViewInput, register_views
from trainer.tur.transform import apply
from trainer.tur.union import filter_cloud
from trainer.views.build import ViewStoreConfig, build_view_store
from trainer.views.ingest import IngestConfig, ingest
from trainer.views.store import StoreSettings

log = logging.getLogger(__name__)

_PAIR = re.compile(r"^\s*(-?\d+)\s*,\s*(-?\d+)\s*$")


@dataclass(frozen=True)
class ViewSpec:
    """A parsed view name, before it is checked against a grid: ``kind`` is ``"bucket"``
    (``a``, ``b`` = yaw, pitch bucket indices), ``"action"`` (``a``) or ``"ticks"``
    (``a``, ``b`` = yaw, pitch encoder ticks)."""

    text: str
    kind: str
    a: int
    b: int = 0


def parse_view_syntax(text: str) -> ViewSpec:
    """The syntax of a view name (``Y,P``, ``a:N`` or ``t:YAW,PITCH``), no grid needed:
    checked before any recording is read. Raises :class:`ConfigError` naming the value."""
    t = text.strip()
    if t.startswith("a:"):
        try:
            return ViewSpec(text, "action", int(t[2:]))
        except ValueError:
            raise ConfigError(f"view {text!r}: expected a:N with an integer N") from None
    ticks = t.startswith("t:")
    m = _PAIR.match(t[2:] if ticks else t)
    if m is None:
        raise ConfigError(
            f"view {text!r}: expected Y,P (bucket indices), a:N (action) or "
            f"t:YAW,PITCH (encoder ticks)"
        )
    return ViewSpec(text, "ticks" if ticks else "bucket", int(m.group(1)), int(m.group(2)))


def resolve_view(spec: ViewSpec, grid: ActionGrid) -> int:
    """The action index of a parsed view on ``grid`` (ranges checked here)."""
    text, a, b = spec.text, spec.a, spec.b
    if spec.kind == "action":
        if not 0 <= a < grid.n_actions:
            raise ConfigError(f"view {text!r}: action outside 0..{grid.n_actions - 1}")
        return a
    if spec.kind == "ticks":
        bucket = grid.bucket_of(a, b)
        if bucket is None:
            lo, hi = grid.pitch_axis.min_ticks, grid.pitch_axis.max_ticks
            raise ConfigError(f"view {text!r}: pitch {b} ticks is outside {lo}..{hi}")
        return bucket
    if not (0 <= a < grid.n_yaw and 0 <= b < grid.n_pitch):
        raise ConfigError(
            f"view {text!r}: bucket outside 0..{grid.n_yaw - 1}, 0..{grid.n_pitch - 1}"
        )
    return grid.index(a, b)


def parse_view(text: str, grid: ActionGrid) -> int:
    """A view name (``Y,P`` bucket indices, ``a:N`` action, ``t:YAW,PITCH`` ticks) ->
    action index. Raises :class:`ConfigError` naming the bad value."""
    return resolve_view(parse_view_syntax(text), grid)


@dataclass(frozen=True)
class TurRunConfig:
    """Write the union of some views of one object."""

    recordings: tuple[Path, ...]
    object_name: str
    views: tuple[str, ...]
    output: Path
    preview: Path | None = None  # None: next to the output, with suffix .png
    write_preview: bool = True
    store_dir: Path | None = None  # global mode: the view store (default in recordings)
    settings: StoreSettings = field(default_factory=StoreSettings)
    progress: bool = False

    def __post_init__(self) -> None:
        if not self.views:
            raise ConfigError("no views given (--views Y,P ...)")
        for v in self.views:  # syntax now, before any ingest; ranges need the grid
            parse_view_syntax(v)

    @property
    def preview_path(self) -> Path | None:
        if not self.write_preview:
            return None
        return self.preview if self.preview is not None else self.output.with_suffix(".png")


@dataclass(frozen=True)
class TurRunResult:
    output: Path
    preview: Path | None
    actions: tuple[int, ...]
    points_per_view: tuple[int, ...]
    mode: str
    registration: MultiviewReport
    content_key: str = ""  # global mode: the view store key of the object

    @property
    def n_points(self) -> int:
        return sum(self.points_per_view)

    def summary(self) -> str:
        return (
            f"wrote {self.n_points} points of {len(self.actions)} views to {self.output}"
            + (f" (preview {self.preview})" if self.preview else "")
            + f"; {self.registration.summary()}"
        )


def _global(
    cfg: TurRunConfig,
) -> tuple[ActionGrid, list[int], list[NDArray[np.float32]], MultiviewReport, str]:
    store = build_view_store(
        ViewStoreConfig(
            recordings=cfg.recordings,
            store_dir=cfg.store_dir,
            objects=(cfg.object_name,),
            settings=cfg.settings,
            progress=cfg.progress,
        )
    )
    views = store.views(cfg.object_name)
    actions = list(dict.fromkeys(parse_view(v, views.grid) for v in cfg.views))
    missing = [a for a in actions if a not in views.clouds]
    if missing:
        raise DataError(_empty_message(cfg.object_name, views.grid, missing))
    return (
        views.grid,
        actions,
        [views.clouds[a] for a in actions],
        views.registration,
        views.content_key,
    )


def _empty_message(name: str, grid: ActionGrid, missing: list[int]) -> str:
    named = ", ".join(f"{grid.split(a)[0]},{grid.split(a)[1]} (a:{a})" for a in missing)
    return f"{name}: no capture in bucket(s) {named}; these actions are masked"


def _pairwise(
    cfg: TurRunConfig,
) -> tuple[ActionGrid, list[int], list[NDArray[np.float32]], MultiviewReport, str]:
    s = cfg.settings
    index = ingest(
        cfg.recordings,
        [cfg.object_name],
        IngestConfig(
            n_yaw=s.n_yaw,
            n_pitch=s.n_pitch,
            keep_per_bucket=1,
            min_points=s.min_points,
            progress=cfg.progress,
        ),
    )[cfg.object_name]
    sel = index.selection(1)
    actions = list(dict.fromkeys(parse_view(v, index.grid) for v in cfg.views))
    missing = [a for a in actions if sel.representative(a) is None]
    if missing:
        raise DataError(_empty_message(cfg.object_name, index.grid, missing))
    inputs = []
    for a in actions:
        pos = sel.members[a][0]
        r = index.records[pos]
        inputs.append(
            ViewInput(pos, index.kept_clouds[pos], r.yaw_ticks, r.pitch_ticks, index.rig(r))
        )
    result = register_views(inputs, s.tur.registration, s.tur.multiview, progress=cfg.progress)
    clouds = [
        filter_cloud(apply(reg.transform, v.points_camera_m), s.tur.union)
        for v, reg in zip(inputs, result.views, strict=True)
    ]
    return index.grid, actions, clouds, result.report, ""


def run(cfg: TurRunConfig) -> TurRunResult:
    """Write the union of the configured views (and its preview)."""
    mode = cfg.settings.registration_mode
    grid, actions, clouds, report, key = _pairwise(cfg) if mode == "pairwise" else _global(cfg)
    union = np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32)
    write_cloud(cfg.output, union)
    preview = cfg.preview_path
    if preview is not None:
        labels = [
            f"{grid.split(a)[0]},{grid.split(a)[1]} ({len(c)} pts)"
            for a, c in zip(actions, clouds, strict=True)
        ]
        write_preview(
            preview,
            clouds,
            labels,
            f"{cfg.object_name}: union of {len(actions)} views, {len(union)} points "
            f"({mode} registration)",
        )
    result = TurRunResult(
        cfg.output, preview, tuple(actions), tuple(len(c) for c in clouds), mode, report, key
    )
    log.info("%s", result.summary())
    return result

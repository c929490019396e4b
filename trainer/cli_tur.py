"""``nbv-train`` subcommands: ``tur`` (a union of views to a file) and ``views`` (the
registered view store: build, show, check).

:func:`view_store_options` and :func:`view_store_config` are for other commands that
need the store (e.g. ``hash``): the same options, the same settings, the same store.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import click

from trainer.cli_errors import FiniteFloat, user_errors

F = TypeVar("F", bound=Callable[..., Any])


def view_store_options(func: F) -> F:
    """Options that decide the view store's location and settings (their defaults are
    :class:`~trainer.views.store.StoreSettings`' and :class:`~trainer.tur.config.TurConfig`'s,
    read from their light ``defaults`` modules)."""
    from trainer.tur import defaults as tur_defaults
    from trainer.views import defaults as store_defaults

    voxel = tur_defaults.VOXEL_SIZE_M
    options = [
        click.option(
            "--store",
            "store_dir",
            type=click.Path(path_type=Path),
            default=None,
            help="View store directory [default: RECORDINGS/.viewstore].",
        ),
        click.option(
            "--views-per-bucket",
            type=click.IntRange(1, 64),
            default=store_defaults.VIEWS_PER_BUCKET,
            show_default=True,
            help="Captures kept per bucket (the nearest to its centre first).",
        ),
        click.option(
            "--mode",
            type=click.Choice(["global", "pairwise"]),
            default=tur_defaults.REGISTRATION_MODE,
            show_default=True,
            help="Registration: global (all views into one frame) or pairwise "
            "(the paper's: each view to the growing union).",
        ),
        click.option(
            "--voxel-m",
            type=FiniteFloat(0.0),
            default=None,
            help="Voxel filter of each registered view, metres; 0 = off "
            f"[default: {voxel:g}].",
        ),
        click.option(
            "--yaw-buckets",
            type=click.IntRange(1, 720),
            default=store_defaults.N_YAW,
            show_default=True,
            help="Yaw buckets (over the full turn).",
        ),
        click.option(
            "--pitch-buckets",
            type=click.IntRange(1, 360),
            default=store_defaults.N_PITCH,
            show_default=True,
            help="Pitch buckets (over the pitch limits).",
        ),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def view_store_config(
    recordings: Sequence[Path],
    objects: Sequence[str] | None,
    *,
    store_dir: Path | None,
    views_per_bucket: int,
    mode: str,
    voxel_m: float | None,
    yaw_buckets: int,
    pitch_buckets: int,
    rebuild: bool = False,
    verify: bool = False,
    progress: bool = True,
) -> Any:
    """A :class:`trainer.views.build.ViewStoreConfig` from :func:`view_store_options`'
    values (every one of them given: their defaults live in the options)."""
    from trainer.tur.config import TurConfig
    from trainer.views.build import ViewStoreConfig
    from trainer.views.store import StoreSettings

    tur = TurConfig().with_mode(mode)
    if voxel_m is not None:
        tur = tur.with_voxel(voxel_m if voxel_m > 0 else None)
    settings = StoreSettings(
        n_yaw=yaw_buckets, n_pitch=pitch_buckets, views_per_bucket=views_per_bucket, tur=tur
    )
    return ViewStoreConfig(
        recordings=tuple(Path(r) for r in recordings),
        store_dir=store_dir,
        objects=tuple(objects) if objects else None,
        settings=settings,
        rebuild=rebuild,
        verify_content=verify,
        progress=progress,
    )


def _user_errors(fn: Callable[[], Any]) -> Any:
    """``fn()``; trainer, recording and OS errors become one-line messages (exit 2 for
    bad input, see :mod:`trainer.cli_errors`)."""
    with user_errors():
        return fn()


recordings_option = click.option(
    "--recordings",
    "recordings",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    multiple=True,
    required=True,
    help="Recordings directory (repeatable).",
)


@click.command("tur")
@recordings_option
@click.option("--object", "object_name", required=True, help="Object name.")
@click.option(
    "--views",
    "views",
    multiple=True,
    required=True,
    metavar="Y,P",
    help="Views to unite: Y,P = yaw and pitch bucket indices (e.g. 3,4); "
    "a:N = action index N (10*Y+P by default); t:YAW,PITCH = encoder ticks "
    "(the bucket that pose falls in). Several may follow one --views.",
)
@click.argument("more_views", nargs=-1, metavar="[Y,P]...")
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Output cloud: .ply, .pcd or .npy.",
)
@click.option(
    "--preview",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="PNG preview [default: OUTPUT with suffix .png].",
)
@click.option("--no-preview", is_flag=True, help="Do not write the PNG preview.")
@view_store_options
def tur_command(
    *,
    recordings: tuple[Path, ...],
    object_name: str,
    views: tuple[str, ...],
    more_views: tuple[str, ...],
    output: Path,
    preview: Path | None,
    no_preview: bool,
    **opts: Any,
) -> None:
    """Write the union of some bucket views of one object (TUR: transform, union,
    registration) as a point cloud, plus a PNG preview.

    \b
    Example:
      nbv-train tur --recordings rec --object mug --views 3,4 5,4 -o union.ply

    Global mode (default) takes the views from the registered view store (built on
    first use, rebuilt when the recordings change); pairwise mode registers just these
    views, in this order, each to the union of those before it (the paper's TUR).
    """
    from trainer.views.tur_stage import TurRunConfig, run

    def go() -> Any:
        store_cfg = view_store_config(recordings, [object_name], **opts)
        return run(
            TurRunConfig(
                recordings=store_cfg.recordings,
                object_name=object_name,
                views=(*views, *more_views),
                output=output,
                preview=preview,
                write_preview=not no_preview,
                store_dir=store_cfg.store_dir,
                settings=store_cfg.settings,
                progress=True,
            )
        )

    result = _user_errors(go)
    click.echo(result.summary())


@click.group("views")
def views_group() -> None:
    """The registered view store: every bucket's representative view of each object,
    registered into one object frame and cached on disk."""


@views_group.command("build")
@recordings_option
@click.option("--object", "objects", multiple=True, help="Object (repeatable) [default: all].")
@view_store_options
@click.option("--rebuild", is_flag=True, help="Rebuild even when the store is current.")
@click.option(
    "--verify", is_flag=True, help="Re-read the recordings even if their files look unchanged."
)
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
def views_build(
    recordings: tuple[Path, ...], objects: tuple[str, ...], as_json: bool, **opts: Any
) -> None:
    """Build or refresh the view store from recordings."""
    from trainer.views.build import build_views

    cfg = view_store_config(recordings, objects, progress=not as_json, **opts)
    report = _user_errors(lambda: build_views(cfg))
    if as_json:
        click.echo(
            json.dumps(
                {
                    "store": str(report.store.path),
                    "objects": [
                        {
                            "object": b.object_name,
                            "status": b.status,
                            "content_key": b.content_key,
                            "n_views": b.n_views,
                            "empty_actions": list(b.coverage.empty_actions),
                            "registration": b.registration.to_dict(),
                            "skipped_captures": b.n_skipped_captures,
                            "duration_s": b.duration_s,
                        }
                        for b in report.objects
                    ],
                },
                indent=1,
            )
        )
        return
    click.echo(f"view store {report.store.path}")
    for b in report.objects:
        click.echo("  " + b.summary())


@views_group.command("show")
@click.option(
    "--store",
    "store_dir",
    type=click.Path(path_type=Path),
    required=True,
    help="View store directory.",
)
@click.option("--object", "objects", multiple=True, help="Object (repeatable) [default: all].")
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
def views_show(store_dir: Path, objects: tuple[str, ...], as_json: bool) -> None:
    """Show what the view store holds: coverage, registration, fallbacks."""
    from trainer.views.store import ViewStore

    store = _user_errors(lambda: ViewStore.open(store_dir))
    names = list(objects) or store.objects
    with user_errors():
        entries = [store.entry(n) for n in names]
    if as_json:
        click.echo(
            json.dumps(
                {
                    "store": str(store.path),
                    "objects": {e.object_name: e.to_dict() for e in entries},
                },
                indent=1,
            )
        )
        return
    click.echo(f"view store {store.path}: {len(store.objects)} object(s)")
    for e in entries:
        r = e.registration
        click.echo(
            f"  {e.object_name}: {e.n_views} views, key {e.content_key[:12]}, "
            f"voxel {e.settings.voxel_size_m}, K={e.settings.views_per_bucket}"
        )
        click.echo(f"    coverage: {e.coverage.summary()}")
        click.echo(f"    registration: {r.summary()}")
        for rej in r.rejected[:10]:
            click.echo(f"      rejected {rej.source_key}->{rej.target_key}: {rej.reason}")


@views_group.command("check")
@recordings_option
@click.option("--object", "objects", multiple=True, help="Object (repeatable) [default: all].")
@view_store_options
def views_check(recordings: tuple[Path, ...], objects: tuple[str, ...], **opts: Any) -> None:
    """Re-read the recordings and say whether the store is current (exit 1 if stale)."""
    from trainer.views.build import check_current

    cfg = view_store_config(recordings, objects, **opts)
    status = _user_errors(lambda: check_current(cfg))
    for name, ok in status.items():
        click.echo(f"{name}: {'current' if ok else 'STALE (run `nbv-train views build`)'}")
    if not all(status.values()):
        raise SystemExit(1)


def register(group: click.Group) -> None:
    """Add this module's commands to ``group``."""
    group.add_command(tur_command)
    group.add_command(views_group)

"""``nbv-train`` subcommands: ``betti`` (the Betti numbers and value of one cloud) and
``hash`` (fill the Betti hash table of every view and view pair)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import click

from trainer.cli_errors import FiniteFloat, user_errors
from trainer.cli_tur import view_store_config, view_store_options
from trainer.errors import TrainerError

_DEFAULT_RADII = "0.002,0.003,0.004"


def _parse_radii(text: str) -> tuple[float, ...]:
    try:
        radii = tuple(float(t) for t in text.replace(" ", ",").split(",") if t)
    except ValueError as exc:
        raise click.BadParameter(f"expected comma-separated metres, got {text!r}") from exc
    if not all(math.isfinite(r) for r in radii):
        raise click.BadParameter(f"radii must be finite numbers of metres, got {text!r}")
    from trainer.topology.edges import check_radii

    try:
        return check_radii(radii)
    except TrainerError as exc:
        raise click.BadParameter(str(exc)) from exc


def _radii_callback(ctx: click.Context, param: click.Parameter, value: str) -> tuple[float, ...]:
    return _parse_radii(value)


radii_option = click.option(
    "--radii",
    default=_DEFAULT_RADII,
    show_default=True,
    callback=_radii_callback,
    help="Radii of the Vietoris-Rips complexes, metres, comma-separated, increasing.",
)


@click.command("betti")
@click.argument("cloud", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@radii_option
@click.option(
    "--voxel",
    "voxel_m",
    type=FiniteFloat(0.0, lo_open=True),
    default=None,
    help="Voxel-filter the cloud first (metres; grid anchored at the origin, as the view "
    "store's) [default: the cloud as given].",
)
@click.option("--alpha", type=FiniteFloat(0.0, 1.0), default=0.15, show_default=True,
              help="Weight of beta1 in V = a*sum(beta1) - (1-a)*sum(beta0).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object on stdout.")
def betti_command(
    *,
    cloud: Path, radii: tuple[float, ...], voxel_m: float | None, alpha: float, as_json: bool
) -> None:
    """Betti numbers (beta0, beta1 per radius) and the value V of one cloud.

    CLOUD is a .ply, .pcd or .npy (N x 3, metres) file, evaluated exactly as given.
    """
    from trainer.cloudio import read_cloud
    from trainer.topology import compute_betti, topological_value
    from trainer.topology.warmup import warm_up

    with user_errors():
        pts = read_cloud(cloud)
    n_read = int(pts.shape[0]) if pts.ndim >= 1 else 0
    with user_errors(f"{cloud}: "):
        if voxel_m is not None:
            import numpy as np

            from trainer.topology.edges import as_points
            from trainer.tur.union import voxel_filter

            pts = np.asarray(voxel_filter(as_points(pts), voxel_m), dtype=np.float64)
        warm_up(("betti",))  # load the compiled kernels first: the time below is the evaluation's
        t0 = time.perf_counter()
        b = compute_betti(pts, radii)
        dt = time.perf_counter() - t0
        value = topological_value(b, alpha)
    if as_json:
        click.echo(
            json.dumps(
                {
                    "file": str(cloud),
                    "n_points": b.n_points,
                    "radii": list(b.radii_m),
                    "beta0": list(b.beta0),
                    "beta1": list(b.beta1),
                    "V": value,
                    "alpha": alpha,
                    "voxel_m": voxel_m,
                    "compute_s": dt,
                }
            )
        )
        return
    filt = f" (voxel {voxel_m} m: {n_read} -> {b.n_points})" if voxel_m is not None else ""
    click.echo(f"{cloud}: {b.n_points} points{filt}")
    click.echo(f"  {'radius_m':>9} {'beta0':>8} {'beta1':>8}")
    for r, b0, b1 in zip(b.radii_m, b.beta0, b.beta1, strict=True):
        click.echo(f"  {r:>9.4g} {b0:>8d} {b1:>8d}")
    click.echo(f"  V (alpha={alpha:g}) = {value:.4f}    [{dt:.3f} s]")


@click.command("hash")
@click.option(
    "--recordings",
    "recordings",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    multiple=True,
    required=True,
    help="Recordings directory (repeatable); the view store is built or refreshed from it.",
)
@click.option(
    "--db", "db_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
    help="The hash table (SQLite) to fill; created if absent.",
)
@click.option(
    "--objects",
    "--object",
    "objects",
    multiple=True,
    help="Objects (repeatable or comma-separated) [default: all in the recordings].",
)
@click.option(
    "--workers",
    type=click.IntRange(1, 1024),
    default=None,
    help="Local worker processes [default: every core].",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Dask scheduler (tcp://HOST:PORT): compute on that cluster instead of locally.",
)
@radii_option
@click.option("--pairs-per-task", type=click.IntRange(min=1), default=8, show_default=True,
              help="Unions evaluated per task (tasks share the first view).")
@click.option("--commit-every", type=click.IntRange(min=1), default=200, show_default=True,
              help="Commit after this many entries (a kill loses at most one batch).")
@click.option("--replace-stale", is_flag=True,
              help="Drop an object's entries computed from other views and recompute them.")
@click.option("--max-entries", type=click.IntRange(min=0), default=None,
              help="Stop after computing this many entries (resume later).")
@click.option("--view-cache-mb", type=click.IntRange(min=0), default=2048, show_default=True,
              help="Memory per worker for the views' own edges (an object's 200 views at "
              "1280x720 take 0.6-1.2 GB); an object whose views do not fit is computed "
              "from the concatenated clouds, more slowly. 0: never cache.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@view_store_options
def hash_command(
    *,
    recordings: tuple[Path, ...],
    db_path: Path,
    objects: tuple[str, ...],
    workers: int | None,
    scheduler: str | None,
    radii: tuple[float, ...],
    pairs_per_task: int,
    commit_every: int,
    replace_stale: bool,
    max_entries: int | None,
    view_cache_mb: int,
    no_progress: bool,
    **store_opts: Any,
) -> None:
    """Fill the Betti hash table: beta0/beta1 of every view and every unordered pair of
    views of each object (20,100 entries for 200 buckets). Resumable: computes only what
    is missing; refuses a table made with other settings or views.
    """
    from trainer.hashtable import HashConfig, StoreSource, run
    from trainer.views.build import build_views

    names = tuple(n for item in objects for n in item.split(",") if n) or None
    store_cfg = view_store_config(recordings, names, progress=not no_progress, **store_opts)
    with user_errors():
        report = build_views(store_cfg)
        for b in report.objects:
            if b.status != "current":
                click.echo(f"view store: {b.summary()}", err=True)
        cfg = HashConfig(
            source=StoreSource(report.store.path),
            db_path=db_path,
            objects=names,
            radii_m=radii,
            workers=workers,
            scheduler=scheduler,
            pairs_per_task=pairs_per_task,
            commit_every=commit_every,
            replace_stale=replace_stale,
            max_entries=max_entries,
            progress=not no_progress,
            view_cache_mb=view_cache_mb,
        )
        summary = run(cfg)
    click.echo(summary.text())


def register(group: click.Group) -> None:
    """Add this module's commands to ``group``."""
    group.add_command(betti_command)
    group.add_command(hash_command)

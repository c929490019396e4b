"""``nbv-rec import``: the original release's ``{yaw}_{pitch}.pcd`` files as recordings.

A click command object, registered on the ``nbv-rec`` group by ``recordings.cli``; the
work is done by :mod:`recordings.importer`.

Exit status: 0 every file imported (or already there); 2 bad input: some files were
reported and skipped (the others are imported), or the source holds no PCD files or
an unusable object name; 1 writing failed (disk full, permission denied).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from recordings.cliutil import EXIT_BAD_INPUT, cli_errors


def _doc(res: Any) -> dict[str, Any]:
    return {
        "source": str(res.source),
        "out": str(res.out_root),
        "ok": res.ok,
        "imported": res.imported,
        "objects": [
            {"object": o.object_name, "source_dir": str(o.source_dir),
             "session_dir": str(o.session_dir), "imported": o.imported, "empty": o.empty,
             "already": o.already, "total_captures": o.total_captures,
             "bad": [{"path": str(b.path), "reason": b.reason} for b in o.bad],
             "ignored": [str(p) for p in o.ignored],
             "repaired": [str(p) for p in o.repaired]}
            for o in res.objects
        ],
    }


@click.command("import")
@click.argument("source", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("-o", "--out", "out_root", type=click.Path(file_okay=False, path_type=Path),
              required=True, help="Recording root; each object goes to OUT/OBJECT/release.")
@click.option("--object", "object_name", default=None, metavar="NAME",
              help="Object name (a single object directory only; default: its name).")
@click.option("--frame", type=click.Choice(["rig", "camera"]), default="rig",
              show_default=True,
              help="Frame of the PCD files' points: 'rig' (the release's: camera cloud "
                   "turned by pi about Y, shifted by (0.011, 0, 0.58) m) or 'camera'.")
@click.option("--fsync/--no-fsync", default=True, show_default=True,
              help="fsync every capture (an interrupted import loses at most one file, "
                   "which a rerun adds).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar on stderr (default: when stderr is a terminal).")
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
def import_cmd(*, source: Path, out_root: Path, object_name: str | None, frame: str,
               fsync: bool, progress: bool | None, as_json: bool) -> None:
    """Import the paper's released data: SOURCE is a directory of {yaw}_{pitch}.pcd
    files (ascii or binary PCD v0.7, the pose in encoder ticks in the name), or a
    directory of such directories, one per object.

    Each object becomes one session OUT/OBJECT/release of the recording format, one
    capture per file, which `nbv-rec verify` checks and `nbv-train views build` reads.
    Bad files (malformed PCD, a name that is not a pose, a cloud outside the crop box)
    are reported by name and skipped. Rerunning adds only what is missing.

    \b
    Example:  nbv-rec import release/bunny --out recordings
              nbv-rec import release/ --out recordings   (every object directory)
    """
    from tqdm import tqdm

    from recordings.errors import RecordingError, WriterError
    from recordings.importer import import_release

    show = sys.stderr.isatty() if progress is None else progress
    bars: list[Any] = []

    def on_start(name: str, n: int) -> None:
        for b in bars:
            b.close()
        bars.clear()
        bars.append(tqdm(total=n, desc=f"import {name}", unit="file", file=sys.stderr,
                         disable=not show, leave=False))

    def on_file(path: Path, outcome: str) -> None:
        del path, outcome
        if bars:
            bars[0].update(1)

    def bad_input(exc: BaseException) -> bool:
        return isinstance(exc, RecordingError) and not isinstance(exc, WriterError)

    try:
        with cli_errors((RecordingError,), bad_input):
            res = import_release(source, out_root, object_name=object_name, frame=frame,
                                 fsync=fsync, on_start=on_start, on_file=on_file)
    finally:
        for b in bars:
            b.close()
    if as_json:
        click.echo(json.dumps(_doc(res), indent=2))
    else:
        for o in res.objects:
            parts = [f"{o.imported} imported"]
            if o.empty:
                parts.append(f"{o.empty} of them empty (recorded FAILED)")
            if o.already:
                parts.append(f"{o.already} already in the session")
            if o.bad:
                parts.append(f"{len(o.bad)} bad (skipped)")
            if o.ignored:
                parts.append(f"{len(o.ignored)} non-PCD file(s) ignored")
            click.echo(f"{o.object_name}: {', '.join(parts)}; {o.total_captures} capture(s) "
                       f"in {o.session_dir}")
            for p in o.repaired:
                click.echo(f"  rebuilt unfinished segment {p.name} (original kept as .torn)")
            for b in o.bad:
                click.echo(f"  bad: {b.describe()}", err=True)
    if not res.ok:
        sys.exit(EXIT_BAD_INPUT)

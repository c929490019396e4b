"""``nbv-rec``: inspect, verify and recover recordings.

A thin click layer: the work is done by :mod:`recordings.listing`, :mod:`recordings.survey`,
:mod:`recordings.verify`, :mod:`recordings.recover`, :mod:`recordings.export`,
:mod:`recordings.leftovers` and :mod:`recordings.plot`; this module only formats their
typed results (text or ``--json``).

Exit status: 0 success; 1 ``verify`` found damage, ``clean`` kept a leftover whose
check failed, or writing failed (disk full, output exists); 2 bad input (a bad
argument, a path that is not MCAP, not a recording, or holds no recordings).
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

import click

from recordings.cli_import import import_cmd
from recordings.cliutil import cli_errors, verbose_option
from recordings.errors import RecordingError, WriterError

__version__ = "0.1.0"

P = ParamSpec("P")
R = TypeVar("R")

EXIT_DAMAGED = 1


def _is_bad_input(exc: BaseException) -> bool:
    return isinstance(exc, RecordingError) and not isinstance(exc, WriterError)


def _user_errors(func: Callable[P, R]) -> Callable[P, R]:
    """Turn recording and OS errors into click errors (message, no traceback)."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with cli_errors((RecordingError,), _is_bad_input):
            return func(*args, **kwargs)

    return wrapper


def _emit_json(doc: Any) -> None:
    click.echo(json.dumps(doc, indent=2, sort_keys=False, default=str))


def _size(n: int) -> str:
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{n} B"


def _time(ns: int | None) -> str:
    if ns is None:
        return "-"
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.UTC)
    return t.strftime("%Y-%m-%d %H:%M:%S")


def _span(start: int | None, end: int | None) -> str:
    if start is None or end is None:
        return "-"
    secs = (end - start) / 1e9
    return f"{_time(start)} +{secs:.0f}s"


def _objects_doc(rows: list[tuple[str, str, int]]) -> dict[str, Any]:
    """{object: {"captures": n, "sessions": {session_id: n}}} from (obj, sid, n) rows."""
    out: dict[str, Any] = {}
    for obj, sid, n in rows:
        entry = out.setdefault(obj, {"captures": 0, "sessions": {}})
        entry["captures"] += n
        entry["sessions"][sid] = entry["sessions"].get(sid, 0) + n
    return dict(sorted(out.items()))


def _targets(path: Path) -> list[Path]:
    """A file, or every session directory under a directory."""
    from recordings.reader import find_sessions

    if path.is_file():
        return [path]
    refs = find_sessions(path)
    if not refs:
        raise RecordingError(f"{path}: no recordings found (no segment-NNNNN.mcap files)")
    return [r.session_dir for r in refs]


def _progress(items: list[Path], label: str) -> Any:
    from tqdm import tqdm

    return tqdm(items, desc=label, unit="session", file=sys.stderr, disable=None,
                leave=False)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="nbv-rec")
@verbose_option
def main() -> None:
    """Inspect topo-nbv recordings (MCAP with ROS 2 schemas).

    A recording root holds ROOT/OBJECT/SESSION/segment-NNNNN.mcap files; every command
    that takes DIR accepts the root, an object directory or a session directory.
    """


# --------------------------------------------------------------------------- ls
@main.command("ls")
@click.argument("directory", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
@_user_errors
def ls_cmd(directory: Path, as_json: bool) -> None:
    """Table of objects, sessions, segments, captures, size and time span under DIR."""
    from recordings.listing import list_recordings

    listing = list_recordings(directory)
    if as_json:
        _emit_json({
            "root": str(directory),
            "objects": _objects_doc([(s.object_name, s.session_id, s.captures)
                                     for s in listing.sessions]),
            "sessions": [
                {
                    "object": s.object_name,
                    "session_id": s.session_id,
                    "dir": str(s.session_dir),
                    "planned_poses": s.planned_poses,
                    "captures": s.captures,
                    "size_bytes": s.size_bytes,
                    "start_ns": s.start_ns,
                    "end_ns": s.end_ns,
                    "finalized": s.finalized,
                    "leftovers": [
                        {"path": str(x.path), "kind": x.kind.value, "size_bytes": x.size_bytes}
                        for x in s.leftovers
                    ],
                    "leftover_bytes": s.leftover_bytes,
                    "segments": [
                        {"path": str(g.path), "size_bytes": g.size_bytes,
                         "captures": g.captures, "finalized": g.finalized,
                         "start_ns": g.start_ns, "end_ns": g.end_ns, "error": g.error}
                        for g in s.segments
                    ],
                }
                for s in listing.sessions
            ],
            "totals": {
                "sessions": len(listing.sessions),
                "captures": sum(s.captures for s in listing.sessions),
                "size_bytes": sum(s.size_bytes for s in listing.sessions),
                "leftover_bytes": sum(s.leftover_bytes for s in listing.sessions),
            },
        })
        return
    if not listing.sessions:
        click.echo(f"{directory}: no recordings")
        return
    header = f"{'OBJECT':<16} {'SESSION':<26} {'SEGS':>4} {'CAPTURES':>10} {'SIZE':>10}  SPAN"
    click.echo(header)
    for s in listing.sessions:
        planned = f"/{s.planned_poses}" if s.planned_poses is not None else ""
        flag = "" if s.finalized else "  (unfinished/damaged: see verify)"
        click.echo(f"{s.object_name:<16} {s.session_id:<26} {len(s.segments):>4} "
                   f"{str(s.captures) + planned:>10} {_size(s.size_bytes):>10}  "
                   f"{_span(s.start_ns, s.end_ns)}{flag}")
        for g in s.segments:
            if g.error:
                click.echo(f"  ! {g.path.name}: {g.error}")
        if s.leftovers:
            click.echo(f"  leftovers: {len(s.leftovers)} file(s), {_size(s.leftover_bytes)} "
                       f"({100 * s.leftover_bytes / max(s.size_bytes, 1):.0f} % on top of the "
                       "segments; `nbv-rec clean` removes the checked ones)")
            for x in s.leftovers:
                click.echo(f"    {x.path.name}: {x.kind.value}, {_size(x.size_bytes)}")
    per_obj = listing.captures_per_object()
    extra = sum(s.leftover_bytes for s in listing.sessions)
    click.echo(f"{len(per_obj)} object(s), {len(listing.sessions)} session(s), "
               f"{sum(per_obj.values())} capture(s)"
               + (f", {_size(extra)} in leftover files" if extra else ""))


# --------------------------------------------------------------------------- info
def _info_doc(s: Any) -> dict[str, Any]:
    from dataclasses import asdict

    caps = s.captures
    yaw = [c.yaw_ticks for c in caps]
    pitch = [c.pitch_ticks for c in caps]
    meta = s.meta
    ranges: dict[str, Any] = {}
    if caps:
        ranges = {"yaw_ticks": [min(yaw), max(yaw)], "pitch_ticks": [min(pitch), max(pitch)]}
        if meta is not None:
            ranges["yaw_rad"] = [meta.rig.yaw.angle_rad(v) for v in ranges["yaw_ticks"]]
            ranges["pitch_rad"] = [meta.rig.pitch.angle_rad(v) for v in ranges["pitch_ticks"]]
    return {
        "path": str(s.path),
        "object": meta.object_name if meta else None,
        "session_id": meta.session_id if meta else None,
        "meta": None if meta is None else {
            "object_name": meta.object_name, "session_id": meta.session_id,
            "seed": meta.seed, "planned_poses": meta.planned_poses,
            "schedule": meta.schedule, "software_version": meta.software_version,
            "format_version": meta.format_version, "started_ns": meta.started_ns,
            "rig": asdict(meta.rig),
            "intrinsics": None if meta.intrinsics is None else asdict(meta.intrinsics),
            "extra": meta.extra,
        },
        "metadata": s.metadata,
        "attachments": [asdict(a) for a in s.attachments],
        "size_bytes": s.size_bytes,
        "segments": [
            {"path": str(g.path), "size_bytes": g.size_bytes, "finalized": g.finalized,
             "captures": g.captures, "failed": g.failed, "chunks": g.chunks,
             "compression": g.compressions, "start_ns": g.first_stamp_ns,
             "end_ns": g.last_stamp_ns}
            for g in s.segments
        ],
        "topics": [{"topic": t, "schema": s.topic_schemas.get(t), "messages": n}
                   for t, n in s.topic_counts.items()],
        "captures": {"complete": len(caps), "ok": s.n_ok, "failed": s.n_failed,
                     "incomplete": len(s.incomplete),
                     "first_index": min((c.index for c in caps), default=None),
                     "last_index": max((c.index for c in caps), default=None),
                     "reached_tolerance": sum(1 for c in caps if c.reached_tolerance)},
        "pose_ranges": ranges,
        "time": {"start_ns": s.first_stamp_ns, "end_ns": s.last_stamp_ns},
        "incomplete": [{"path": str(i.path), "index": i.index, "offset": i.offset,
                        "topics": list(i.topics), "reason": i.reason} for i in s.incomplete],
        "damage": [{"path": str(d.path), "offset": d.offset, "kind": d.kind.value,
                    "detail": d.detail} for d in s.damage],
        "duplicates": {str(k): [str(p) for p in v] for k, v in s.duplicates().items()},
        "missing": s.missing(),
    }


def _print_info(doc: dict[str, Any]) -> None:
    meta = doc["meta"]
    click.echo(f"== {doc['path']}")
    if meta:
        click.echo(f"object {meta['object_name']}  session {meta['session_id']}  "
                   f"seed {meta['seed']}  schedule {meta['schedule']}  "
                   f"planned {meta['planned_poses']}  format v{meta['format_version']}  "
                   f"software {meta['software_version']}")
        rig = meta["rig"]
        click.echo(f"rig: yaw motor {rig['yaw']['motor_id']} ({rig['yaw']['sign']:+d}"
                   f"{rig['yaw']['rotation_axis']}), pitch motor {rig['pitch']['motor_id']} "
                   f"({rig['pitch']['sign']:+d}{rig['pitch']['rotation_axis']}), "
                   f"{rig['yaw']['ticks_per_rev']} ticks/rev, camera->rig t="
                   f"{tuple(rig['camera_to_rig_translation_m'])} m")
        intr = meta["intrinsics"]
        if intr:
            click.echo(f"intrinsics: {intr['width']}x{intr['height']} fx={intr['fx']:.2f} "
                       f"fy={intr['fy']:.2f} ppx={intr['ppx']:.2f} ppy={intr['ppy']:.2f} "
                       f"depth scale {intr['depth_scale_m']} m")
    c = doc["captures"]
    click.echo(f"captures: {c['complete']} complete ({c['ok']} ok, {c['failed']} failed), "
               f"{c['incomplete']} incomplete; indices {c['first_index']}..{c['last_index']}; "
               f"{c['reached_tolerance']} reached tolerance")
    r = doc["pose_ranges"]
    if r:
        click.echo(f"poses: yaw ticks {r['yaw_ticks'][0]}..{r['yaw_ticks'][1]}, "
                   f"pitch ticks {r['pitch_ticks'][0]}..{r['pitch_ticks'][1]}")
    click.echo(f"time: {_span(doc['time']['start_ns'], doc['time']['end_ns'])}   "
               f"size {_size(doc['size_bytes'])} in {len(doc['segments'])} segment(s)")
    click.echo("topics:")
    for t in doc["topics"]:
        click.echo(f"  {t['topic']:<32} {t['schema'] or '?':<30} {t['messages']:>8}")
    if doc["attachments"]:
        click.echo("attachments: " + ", ".join(f"{a['name']} ({a['size_bytes']} B)"
                                               for a in doc["attachments"]))
    click.echo("metadata records: " + ", ".join(doc["metadata"]))
    for g in doc["segments"]:
        state = "finalized" if g["finalized"] else "NOT finalized"
        click.echo(f"  {Path(g['path']).name}: {g['captures']} captures, "
                   f"{_size(g['size_bytes'])}, {state}, {','.join(g['compression']) or '-'}")
    for i in doc["incomplete"]:
        which = "?" if i["index"] is None else i["index"]
        click.echo(f"  incomplete capture {which} in {Path(i['path']).name} at byte "
                   f"{i['offset']}: {i['reason']}")
    for d in doc["damage"]:
        click.echo(f"  damage in {Path(d['path']).name}: {d['kind']} at byte {d['offset']}: "
                   f"{d['detail']}")
    if doc["duplicates"]:
        click.echo(f"  duplicated indices: {', '.join(doc['duplicates'])}")
    if doc["missing"]:
        click.echo(f"  missing indices: {doc['missing'][:20]}")


@main.command("info")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
@_user_errors
def info_cmd(path: Path, as_json: bool) -> None:
    """Topics, schemas, message counts, metadata, pose ranges, incomplete captures.

    PATH is a segment file or a directory (every session under it is shown).
    """
    from recordings.survey import survey

    docs = [_info_doc(survey(t)) for t in _progress(_targets(path), "info")]
    if as_json:
        _emit_json({
            "path": str(path),
            "sessions": docs,
            "objects": _objects_doc([(d["object"] or "?", d["session_id"] or "?",
                                      d["captures"]["complete"]) for d in docs]),
        })
        return
    for d in docs:
        _print_info(d)


# --------------------------------------------------------------------------- verify
@main.command("verify")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
@_user_errors
def verify_cmd(path: Path, as_json: bool) -> None:
    """Check CRCs, completeness, duplicate and missing capture indices.

    Exits with status 1 if anything is damaged (footerless or torn segments, CRC
    mismatches, incomplete or duplicated captures, gaps in the indices), 0 otherwise.
    Fewer captures than planned and FAILED captures are reported but are not damage.
    """
    from recordings.verify import verify

    results = [verify(t) for t in _progress(_targets(path), "verify")]
    ok = all(r.ok for r in results)
    if as_json:
        sessions: list[dict[str, Any]] = []
        for r in results:
            m = r.survey.meta
            sessions.append({
                "path": str(r.path), "ok": r.ok,
                "object": m.object_name if m else None,
                "session_id": m.session_id if m else None,
                "segments": len(r.survey.segments),
                "captures": len(r.survey.captures), "failed": r.survey.n_failed,
                "incomplete": len(r.survey.incomplete),
                "duplicates": sorted(r.survey.duplicates()),
                "missing": r.survey.missing(),
                "problems": r.problems, "notes": r.notes,
            })
        _emit_json({
            "path": str(path), "ok": ok, "sessions": sessions,
            "objects": _objects_doc([(s["object"] or "?", s["session_id"] or "?",
                                      s["captures"]) for s in sessions]),
        })
    else:
        for r in results:
            verdict = "OK" if r.ok else "DAMAGED"
            click.echo(f"{verdict}  {r.path}: {len(r.survey.captures)} complete capture(s) "
                       f"in {len(r.survey.segments)} segment(s)")
            for p in r.problems:
                click.echo(f"  problem: {p}")
            for n in r.notes:
                click.echo(f"  note: {n}")
    if not ok:
        sys.exit(1)


# --------------------------------------------------------------------------- recover
@main.command("recover")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="New file to write (never overwritten).")
@click.option("--compression", type=click.Choice(["zstd", "lz4", "none"]), default="zstd",
              show_default=True)
@_user_errors
def recover_cmd(file: Path, output: Path, compression: str) -> None:
    """Rebuild a complete, indexed file from a damaged segment FILE."""
    from recordings.recover import recover_file

    res = recover_file(file, output, compression=compression)
    click.echo(f"{res.output}: saved {res.saved} capture(s), {res.describe_dropped()}")
    for d in res.damage:
        click.echo(f"  source damage: {d.kind.value} at byte {d.offset}: {d.detail}")


# --------------------------------------------------------------------------- clean
@main.command("clean")
@click.argument("directory", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--dry-run", is_flag=True, help="Only say what would be removed.")
@click.option("--json", "as_json", is_flag=True, help="One JSON document on stdout.")
@_user_errors
def clean_cmd(directory: Path, dry_run: bool, as_json: bool) -> None:
    """Remove the .torn originals and .recovering copies the resume repair leaves.

    A segment-NNNNN.mcap.torn goes only once the recovered segment-NNNNN.mcap is read
    (CRCs checked) and holds every complete capture of it byte for byte; a .recovering
    copy only when it is older than 10 minutes. Other files are listed, never removed.
    Exits with status 1 if a .torn or .recovering file was kept because a check failed.
    """
    from recordings.leftovers import clean

    results = clean(directory, dry_run=dry_run)
    verb = "would remove" if dry_run else "removed"
    refused = [r for res in results for r in res.refused]
    if as_json:
        _emit_json({
            "path": str(directory), "dry_run": dry_run,
            "sessions": [
                {"dir": str(r.session_dir),
                 "removed": [str(x.path) for x in r.removed],
                 "kept": [{"path": str(x.path), "kind": x.kind.value, "reason": why}
                          for x, why in r.kept],
                 "freed_bytes": r.freed_bytes}
                for r in results
            ],
            "freed_bytes": sum(r.freed_bytes for r in results),
        })
    else:
        for r in results:
            for x in r.removed:
                click.echo(f"{verb} {x.path} ({_size(x.size_bytes)})")
            for x, why in r.kept:
                click.echo(f"kept {x.path}: {why}")
        n = sum(len(r.removed) for r in results)
        click.echo(f"{verb} {n} file(s), {_size(sum(r.freed_bytes for r in results))}"
                   + (f"; {len(refused)} kept because a check failed" if refused else ""))
    if refused:
        sys.exit(EXIT_DAMAGED)


# --------------------------------------------------------------------------- export
@main.command("export")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--capture", "index", type=int, required=True, help="Capture index.")
@click.option("--format", "fmt", type=click.Choice(["ply", "pcd"]), required=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              required=True)
@click.option("--frame", type=click.Choice(["camera", "object"]), default="camera",
              show_default=True, help="Frame of the exported points.")
@click.option("--ascii", "ascii_", is_flag=True, help="Write text instead of binary.")
@click.option("--force", is_flag=True, help="Replace OUTPUT if it exists.")
@_user_errors
def export_cmd(*, path: Path, index: int, fmt: str, output: Path, frame: str, ascii_: bool,
               force: bool) -> None:
    """Write the cloud of capture N of a segment FILE or session DIR as PLY or PCD."""
    from recordings.export import export_capture

    res = export_capture(path, index, output, fmt=fmt, frame=frame, ascii_=ascii_,
                         overwrite=force)
    click.echo(f"{res.output}: capture {res.index}, {res.points} points ({res.frame} frame)")


# --------------------------------------------------------------------------- plot
@main.command("plot")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("poses.png"), show_default=True)
@_user_errors
def plot_cmd(path: Path, output: Path) -> None:
    """Plot the sampled poses over yaw x pitch with the 20 x 10 bucket grid and counts."""
    from recordings.plot import plot_poses

    res = plot_poses(path, output)
    click.echo(f"{res.output}: {res.captures} pose(s) from {res.sessions} session(s), "
               f"{res.failed} failed; {res.buckets.empty_buckets} of "
               f"{res.buckets.counts.size} buckets empty")


# --------------------------------------------------------------------------- synth
@main.command("synth")
@click.argument("root", type=click.Path(file_okay=False, path_type=Path))
@click.option("--object", "object_name", default="demo", show_default=True)
@click.option("--captures", type=click.IntRange(0, 100_000), default=20, show_default=True)
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True)
@click.option("--size", type=(click.IntRange(1, 4096), click.IntRange(1, 4096)),
              default=(64, 48), show_default=True, help="Depth frame width and height.")
@click.option("--points", type=click.IntRange(0, 1_000_000), default=500, show_default=True)
@click.option("--failed-every", type=click.IntRange(min=0), default=0, show_default=True,
              help="Record every k-th capture as FAILED (0: none).")
@click.option("--per-segment", type=click.IntRange(min=1), default=500, show_default=True)
@_user_errors
def synth_cmd(*, root: Path, object_name: str, captures: int, seed: int,
              size: tuple[int, int], points: int, failed_every: int, per_segment: int) -> None:
    """Write a synthetic session under ROOT (demos and tests; no hardware needed).

    Prints the new session directory.
    """
    from recordings.synthetic import write_demo_session

    d = write_demo_session(root, object_name, n_captures=captures, seed=seed, width=size[0],
                           height=size[1], n_points=points, failed_every=failed_every,
                           captures_per_segment=per_segment)
    click.echo(str(d))


main.add_command(import_cmd)

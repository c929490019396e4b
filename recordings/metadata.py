"""Session and rig metadata: :class:`SessionMeta` <-> MCAP Metadata records.

MCAP metadata records are string -> string maps. Every segment of a session starts
with the same three records (before any schema, channel or chunk):

* ``topo_nbv.session``: object, seed, planned pose count, schedule, session id,
  software and format version, start time, free-form ``extra`` (JSON object);
* ``topo_nbv.rig``: ``rig_geometry`` (:meth:`RigGeometry.to_json`), ``intrinsics``
  (JSON or empty) plus flat copies (motor IDs, ticks per revolution, axis conventions,
  depth scale) for people reading the file with generic tools;
* ``topo_nbv.segment``: this segment's number and creation time.

The JSON values are the source of truth when reading back; the flat copies are checked
for nothing. Each of these records carries a ``crc32`` key (:func:`seal`): the CRC32 of
its name and its other keys and values, so that a flipped byte inside a record is
detected where it
is read, not only by the data-section CRC at the end of a finalized file. Records
without the key (files written before it existed) are accepted as they are.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from recordings.errors import FormatError, MetadataError
from recordings.rig import RigGeometry, RigGeometryError
from recordings.types import CameraIntrinsics, SessionMeta

FORMAT_VERSION = 1
"""Version of the recording format this package writes (and the newest it reads)."""

PROFILE = "ros2"
LIBRARY_PREFIX = "topo-nbv"

META_SESSION = "topo_nbv.session"
META_RIG = "topo_nbv.rig"
META_SEGMENT = "topo_nbv.segment"
META_RECOVERED = "topo_nbv.recovered"

SEAL_KEY = "crc32"


def _seal_crc(name: str, record: Mapping[str, str]) -> str:
    items = sorted([k, v] for k, v in record.items() if k != SEAL_KEY)
    text = json.dumps([name, items], separators=(",", ":"), ensure_ascii=False)
    return f"{zlib.crc32(text.encode('utf-8')):08x}"


def seal(name: str, record: Mapping[str, str]) -> dict[str, str]:
    """``record`` plus its ``crc32`` key: CRC32 of the JSON of the record's name and its
    other items as a sorted list of pairs."""
    out = {k: v for k, v in record.items() if k != SEAL_KEY}
    out[SEAL_KEY] = _seal_crc(name, out)
    return out


def seal_mismatch(name: str, record: Mapping[str, str]) -> str | None:
    """Why a sealed record's name and content do not match its ``crc32``; None if they
    do or the record carries no seal (older files)."""
    stored = record.get(SEAL_KEY)
    if stored is None:
        return None
    actual = _seal_crc(name, record)
    return None if stored == actual else f"record CRC {actual} != stored {stored}"


@dataclass(frozen=True)
class SegmentInfo:
    """Contents of the ``topo_nbv.segment`` record."""

    segment_index: int
    created_ns: int


def intrinsics_to_json(intr: CameraIntrinsics | None) -> str:
    return "" if intr is None else json.dumps(asdict(intr), sort_keys=True)


def intrinsics_from_json(text: str) -> CameraIntrinsics | None:
    if not text:
        return None
    data = json.loads(text)
    return CameraIntrinsics(
        width=int(data["width"]),
        height=int(data["height"]),
        fx=float(data["fx"]),
        fy=float(data["fy"]),
        ppx=float(data["ppx"]),
        ppy=float(data["ppy"]),
        distortion_model=str(data["distortion_model"]),
        coeffs=tuple(float(c) for c in data["coeffs"]),
        depth_scale_m=float(data["depth_scale_m"]),
    )


def session_records(meta: SessionMeta) -> dict[str, dict[str, str]]:
    """The ``topo_nbv.session`` and ``topo_nbv.rig`` records of a session."""
    rig = meta.rig
    session = {
        "format_version": str(meta.format_version),
        "object_name": meta.object_name,
        "session_id": meta.session_id,
        "seed": str(meta.seed),
        "planned_poses": str(meta.planned_poses),
        "schedule": meta.schedule,
        "software_version": meta.software_version,
        "started_ns": str(meta.started_ns),
        "extra": json.dumps(meta.extra, sort_keys=True),
    }
    rig_rec = {
        "rig_geometry": rig.to_json(),
        "intrinsics": intrinsics_to_json(meta.intrinsics),
        "yaw_motor_id": str(rig.yaw.motor_id),
        "pitch_motor_id": str(rig.pitch.motor_id),
        "yaw_ticks_per_rev": str(rig.yaw.ticks_per_rev),
        "pitch_ticks_per_rev": str(rig.pitch.ticks_per_rev),
        "yaw_axis": f"{rig.yaw.sign:+d}{rig.yaw.rotation_axis}",
        "pitch_axis": f"{rig.pitch.sign:+d}{rig.pitch.rotation_axis}",
        "camera_to_rig_translation_m": json.dumps(list(rig.camera_to_rig_translation_m)),
        "depth_scale_m": ""
        if meta.intrinsics is None
        else repr(meta.intrinsics.depth_scale_m),
    }
    return {META_SESSION: seal(META_SESSION, session), META_RIG: seal(META_RIG, rig_rec)}


def segment_record(info: SegmentInfo) -> dict[str, str]:
    return seal(META_SEGMENT, {"segment_index": str(info.segment_index),
                               "created_ns": str(info.created_ns)})


def parse_segment_record(data: dict[str, str]) -> SegmentInfo | None:
    try:
        return SegmentInfo(int(data["segment_index"]), int(data["created_ns"]))
    except (KeyError, ValueError):
        return None


def parse_session_meta(
    source: str, session: dict[str, str], rig: dict[str, str] | None
) -> SessionMeta:
    """Rebuild :class:`SessionMeta` from the two records; ``source`` names the file."""
    try:
        version = int(session["format_version"])
    except (KeyError, ValueError) as exc:
        raise MetadataError(f"{source}: session metadata has no valid format_version") from exc
    if version > FORMAT_VERSION or version < 1:
        raise FormatError(
            f"{source}: format version {version} is not supported "
            f"(this reader reads versions 1..{FORMAT_VERSION}; upgrade topo-nbv)"
        )
    if rig is None:
        raise MetadataError(f"{source}: no '{META_RIG}' metadata record")
    try:
        geometry = RigGeometry.from_json(rig["rig_geometry"])
        intrinsics = intrinsics_from_json(rig.get("intrinsics", ""))
        extra_any: Any = json.loads(session.get("extra", "{}") or "{}")
        extra = {str(k): str(v) for k, v in dict(extra_any).items()}
        return SessionMeta(
            object_name=session["object_name"],
            seed=int(session["seed"]),
            planned_poses=int(session["planned_poses"]),
            software_version=session["software_version"],
            format_version=version,
            rig=geometry,
            intrinsics=intrinsics,
            schedule=session.get("schedule", "uniform"),
            session_id=session.get("session_id", ""),
            started_ns=int(session.get("started_ns", "0")),
            extra=extra,
        )
    except (KeyError, ValueError, TypeError, RigGeometryError) as exc:
        raise MetadataError(f"{source}: malformed session/rig metadata: {exc}") from exc

"""``export``: one capture's cloud as a PLY or PCD file (open3d, imported lazily)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recordings.errors import RecordingError
from recordings.reader import open_session
from recordings.rig import transform_points

FORMATS = ("ply", "pcd")
FRAMES = ("camera", "object")


class ExportError(RecordingError):
    """The requested capture cannot be exported."""


@dataclass(frozen=True)
class ExportResult:
    output: Path
    index: int
    points: int
    frame: str


def export_capture(path: Path, index: int, output: Path, *, fmt: str = "ply",
                   frame: str = "camera", ascii_: bool = False,
                   overwrite: bool = False) -> ExportResult:
    """Write capture ``index`` of a segment file or session directory to ``output``.

    ``frame="object"`` transforms the cloud with ``RigGeometry.object_from_camera`` at
    the capture's read-back pose.
    """
    if fmt not in FORMATS:
        raise ExportError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if frame not in FRAMES:
        raise ExportError(f"unknown frame {frame!r}; choose one of {', '.join(FRAMES)}")
    output = Path(output)
    if output.suffix.lower() != f".{fmt}":
        raise ExportError(f"{output}: the file name must end in .{fmt} for format {fmt} "
                          "(open3d picks the format from the extension)")
    if output.exists() and not overwrite:
        raise ExportError(f"{output} already exists (use --force to replace it)")
    reader = open_session(Path(path))
    found = None
    indices: list[int] = []
    for c in reader.captures(dedupe=True):
        if c.index == index:
            found = c
            break
        indices.append(c.index)
    if found is None:
        span = f"{min(indices)}..{max(indices)}" if indices else "none"
        raise ExportError(f"{path}: no complete capture {index} (indices present: {span})")
    if not found.ok:
        raise ExportError(f"{path}: capture {index} has status FAILED "
                          f"({found.failure_reason or 'no reason given'}): it has no cloud")
    pts = np.asarray(found.points_m, dtype=np.float64)
    if frame == "object":
        pts = transform_points(reader.meta.rig.object_from_camera(found.yaw_ticks,
                                                                  found.pitch_ticks), pts)
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(pts)
    if not o3d.io.write_point_cloud(output, pcd, write_ascii=ascii_):
        raise ExportError(f"open3d could not write {output}")
    return ExportResult(output, index, int(pts.shape[0]), frame)

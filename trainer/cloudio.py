"""Reading one point cloud from a file (.npy, .ply, .pcd), with errors that say what is wrong.

Used by every command that takes a cloud file (``nbv-train betti``, ``nbv-train predict``).
Every problem (missing file, unknown extension, unreadable, empty or malformed content, a
shape other than (N, 3), non-finite coordinates) is a :class:`trainer.errors.DataError`
naming the file; CLIs turn it into a one-line message.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trainer.errors import DataError

log = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")


def read_cloud(path: Path) -> NDArray[np.float64]:
    """The (N, 3) float64 cloud stored in ``path`` (metres, as stored, no filtering).

    .npy is read with numpy (no pickles), .ply and .pcd with open3d. Raises
    :class:`DataError` unless the file holds at least one finite point of three coordinates.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"cloud file {path} does not exist")
    if not path.is_file():
        raise DataError(f"cloud file {path} is not a file")
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise DataError(
            f"{path}: unknown cloud format {suffix!r} (use {', '.join(CLOUD_SUFFIXES)})"
        )
    if path.stat().st_size == 0:
        raise DataError(f"{path}: the file is empty")
    raw = _read_npy(path) if suffix == ".npy" else _read_open3d(path)
    try:
        pts = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: not a numeric cloud ({exc})") from exc
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DataError(f"{path}: expected a cloud of shape (N, 3), got shape {pts.shape}")
    if pts.shape[0] == 0:
        raise DataError(f"{path}: the cloud has no points")
    if not np.isfinite(pts).all():
        raise DataError(f"{path}: the cloud has non-finite coordinates")
    return pts


def _read_npy(path: Path) -> NDArray[np.generic]:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        log.debug("np.load(%s) failed", path, exc_info=True)
        raise DataError(f"{path}: not a readable .npy array ({exc})") from exc
    if not isinstance(arr, np.ndarray):  # an .npz archive saved under a .npy name
        raise DataError(f"{path}: holds an .npz archive, not one (N, 3) array")
    return arr


def _read_open3d(path: Path) -> NDArray[np.float64]:
    import open3d as o3d

    try:
        pcd = o3d.io.read_point_cloud(path)
    except (RuntimeError, ValueError, OSError) as exc:
        log.debug("open3d failed to read %s", path, exc_info=True)
        raise DataError(f"{path}: cannot read a point cloud ({exc})") from exc
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.shape[0] == 0:
        # open3d reports unreadable files as an empty cloud (with a warning on stderr).
        if _declares_no_points(path):
            raise DataError(f"{path}: the cloud has no points")
        raise DataError(f"{path}: cannot read a point cloud (malformed {path.suffix} file)")
    return pts


def _declares_no_points(path: Path) -> bool:
    head = path.read_bytes()[:2048].decode("ascii", errors="replace")
    return "element vertex 0\n" in head or "POINTS 0\n" in head

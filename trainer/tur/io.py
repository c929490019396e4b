"""Writing unions for people to look at: PLY / PCD / NPY clouds and a PNG preview."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.errors import ConfigError, DataError

CLOUD_SUFFIXES = (".ply", ".pcd", ".npy")
PREVIEW_MAX_POINTS = 60_000


def write_cloud(path: Path, points: NDArray[np.floating[Any]]) -> Path:
    """Write an (N, 3) cloud; the format follows the suffix (.ply/.pcd binary, .npy)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise ConfigError(
            f"output {path}: unknown cloud format {suffix!r}; use one of "
            f"{', '.join(CLOUD_SUFFIXES)}"
        )
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".npy":
        np.save(path, pts.astype(np.float32))
        return path
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(pts)
    if not o3d.io.write_point_cloud(path, pcd):
        raise DataError(f"could not write {path}")
    return path


def write_preview(
    path: Path,
    clouds: Sequence[NDArray[np.floating[Any]]],
    labels: Sequence[str],
    title: str,
    seed: int = 0,
) -> Path:
    """Three orthographic projections (object frame, mm) of the views, one colour per view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    total = sum(len(c) for c in clouds)
    keep = min(1.0, PREVIEW_MAX_POINTS / total) if total else 1.0
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.4))
    cmap = plt.get_cmap("tab20")
    views = [("x", "y", 0, 1), ("x", "z", 0, 2), ("z", "y", 2, 1)]
    for k, (cloud, label) in enumerate(zip(clouds, labels, strict=True)):
        pts = np.asarray(cloud, dtype=np.float64).reshape(-1, 3) * 1e3
        if keep < 1.0 and len(pts):
            pts = pts[rng.random(len(pts)) < keep]
        for ax, (_, _, i, j) in zip(axes, views, strict=True):
            ax.scatter(
                pts[:, i], pts[:, j], s=0.3, color=cmap(k % 20), label=label, rasterized=True
            )
    for ax, (a, b, _, _) in zip(axes, views, strict=True):
        ax.set_xlabel(f"{a} (mm)")
        ax.set_ylabel(f"{b} (mm)")
        ax.set_aspect("equal")
        ax.grid(True, linewidth=0.3)
    if 0 < len(clouds) <= 20:
        axes[2].legend(loc="upper right", fontsize=7, markerscale=15)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

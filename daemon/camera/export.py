"""Writing one capture for people: the cloud as PLY, the depth frame as a PNG preview."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray


def write_ply(path: Path, points_m: NDArray[np.float32],
              comments: Mapping[str, str] | None = None) -> Path:
    """Binary little-endian PLY of float32 x, y, z (metres), with ``key: value`` comments."""
    pts = np.ascontiguousarray(points_m, dtype="<f4").reshape(-1, 3)
    lines = ["ply", "format binary_little_endian 1.0"]
    for key, value in (comments or {}).items():
        lines.append(f"comment {key}: {value}".replace("\n", " "))
    lines += [f"element vertex {len(pts)}", "property float x", "property float y",
              "property float z", "end_header"]
    header = ("\n".join(lines) + "\n").encode("ascii")
    path = Path(path)
    with path.open("wb") as fh:
        fh.write(header)
        fh.write(pts.tobytes())
    return path


def read_ply_points(path: Path) -> NDArray[np.float32]:
    """Read back a PLY written by :func:`write_ply` (for tests and tools)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    return np.frombuffer(data[end:end + 12 * n], dtype="<f4").reshape(n, 3).copy()


def write_depth_png(path: Path, depth: NDArray[np.uint16], depth_scale_m: float, *,
                    title: str = "", near_m: float | None = None,
                    far_m: float | None = None) -> Path:
    """False-colour preview of a z16 frame (black = no depth), with a colour bar in m."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    z = depth.astype(np.float32) * np.float32(depth_scale_m)
    valid = depth > 0
    lo = near_m if near_m is not None else (float(np.percentile(z[valid], 1)) if valid.any()
                                            else 0.0)
    hi = far_m if far_m is not None else (float(np.percentile(z[valid], 99)) if valid.any()
                                          else 1.0)
    shown = np.ma.masked_where(~valid, z)
    cmap = matplotlib.colormaps["turbo"].with_extremes(bad="black")
    h, w = depth.shape
    fig, ax = plt.subplots(figsize=(w / 160 + 1.4, h / 160 + 0.5), dpi=100)
    im = ax.imshow(shown, cmap=cmap, vmin=lo, vmax=max(hi, lo + 1e-3), interpolation="nearest")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01, label="depth [m]")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path

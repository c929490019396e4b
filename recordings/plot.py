"""``plot``: sampled poses over the yaw x pitch plane with the bucket grid and counts."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from recordings.errors import RecordingError
from recordings.poses import BucketCounts, PoseGrid
from recordings.reader import find_sessions
from recordings.survey import CaptureSummary, survey


@dataclass(frozen=True)
class PlotResult:
    output: Path
    sessions: int
    captures: int
    failed: int
    buckets: BucketCounts


def plot_poses(path: Path, output: Path, *, n_yaw: int = 20, n_pitch: int = 10) -> PlotResult:
    """Plot every capture under ``path`` (a root, object or session directory, or a file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    dirs = [path] if path.is_file() else [r.session_dir for r in find_sessions(path)]
    if not dirs:
        raise RecordingError(f"{path}: no recordings found")
    caps: list[CaptureSummary] = []
    rig = None
    names: set[str] = set()
    for d in dirs:
        s = survey(d)
        caps += s.captures
        if s.meta is not None:
            rig = rig or s.meta.rig
            names.add(s.meta.object_name)
    grid = PoseGrid(rig=rig, n_yaw=n_yaw, n_pitch=n_pitch) if rig else PoseGrid(
        n_yaw=n_yaw, n_pitch=n_pitch)
    ok = [c for c in caps if c.ok]
    failed = [c for c in caps if not c.ok]
    buckets = grid.count((c.yaw_ticks, c.pitch_ticks) for c in ok)

    fig, ax = plt.subplots(figsize=(12, 6.5), dpi=100)
    deg = 180.0 / math.pi
    ye, pe = grid.yaw_edges_rad() * deg, grid.pitch_edges_rad() * deg
    for x in ye:
        ax.axvline(x, color="0.8", lw=0.8, zorder=0)
    for y in pe:
        ax.axhline(y, color="0.8", lw=0.8, zorder=0)
    ax.scatter([grid.yaw_rad_unwrapped(c.yaw_ticks) * deg for c in ok],
               [grid.rig.pitch.angle_rad(c.pitch_ticks) * deg for c in ok],
               s=6, color="tab:blue", label=f"OK ({len(ok)})", zorder=2)
    if failed:
        ax.scatter([grid.yaw_rad_unwrapped(c.goal_yaw_ticks) * deg for c in failed],
                   [grid.rig.pitch.angle_rad(c.goal_pitch_ticks) * deg for c in failed],
                   s=18, marker="x", color="tab:red", label=f"FAILED, goal ({len(failed)})",
                   zorder=3)
    for i in range(grid.n_yaw):
        for j in range(grid.n_pitch):
            n = int(buckets.counts[i, j])
            ax.text((ye[i] + ye[i + 1]) / 2, (pe[j] + pe[j + 1]) / 2, str(n), ha="center",
                    va="center", fontsize=7, zorder=4,
                    color="tab:red" if n == 0 else "0.15")
    ax.set_xlim(ye[0], ye[-1])
    ax.set_ylim(pe[0], pe[-1])
    ax.set_xlabel("yaw angle (deg, read back)")
    ax.set_ylabel("pitch angle (deg, read back)")
    title = ", ".join(sorted(names)) or path.name
    ax.set_title(f"{title}: {len(ok)} poses in {len(dirs)} session(s); "
                 f"{buckets.empty_buckets} of {grid.n_yaw * grid.n_pitch} buckets empty")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    try:
        fig.savefig(output)
    except OSError as exc:
        raise RecordingError(f"cannot write {output}: {exc.strerror or exc}") from exc
    finally:
        plt.close(fig)
    return PlotResult(Path(output), len(dirs), len(ok), len(failed), buckets)

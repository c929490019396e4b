"""TUR benchmark: registration, union and view-store build times (and accuracy) on
simulated 20k-point views; with ``--betti``, the voxel filter's effect on Betti numbers.

    .venv/bin/python bench/tur_bench.py            # 200 views of one object
    .venv/bin/python bench/tur_bench.py --quick    # 24 views of 5k points, seconds
    .venv/bin/python bench/tur_bench.py --betti    # + voxel sizes vs beta0/beta1 at 2-4 mm

Target: the registered view store of one object (200 views) in under 60 s.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.testing.rig import SyntheticRig, block_with_hole, pose_error
from trainer.tur.config import TurConfig
from trainer.tur.multiview import MultiviewConfig
from trainer.tur.registration import RegistrationConfig, prepare, register
from trainer.tur.transform import (
    camera_position_object_m,
    invert,
    rotation_angle_deg,
    to_object_frame,
    translation_m,
)
from trainer.tur.union import filter_cloud, union
from trainer.views.build import ViewStoreConfig, build_views
from trainer.views.store import StoreSettings

ERROR_DEG = 3.0  # injected pose errors: up to this rotation ...
ERROR_M = 0.003  # ... and translation


def timed(fn: Callable[[], Any], reps: int) -> tuple[float, Any]:
    """Median wall time of ``reps`` calls (s), and the last result."""
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


class SubsampledRig:
    """A SyntheticRig whose views are randomly thinned to at most ``n_points``."""

    def __init__(self, scene: SyntheticRig, n_points: int) -> None:
        self.scene, self.rig, self.n_points = scene, scene.rig, n_points

    def render(
        self,
        yaw: float,
        pitch: float,
        rng: np.random.Generator,
        error: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float32]:
        pts = self.scene.render(yaw, pitch, rng, error)
        if len(pts) > self.n_points:
            pts = pts[np.sort(rng.choice(len(pts), self.n_points, replace=False))]
        return pts


def write_recording(
    root: Path, scene: SubsampledRig, grid: ActionGrid, n_views: int, rng: np.random.Generator
) -> list[NDArray[np.float64]]:
    """One capture near the centre of each of ``n_views`` buckets, with pose errors."""
    import dataclasses

    from recordings.metadata import FORMAT_VERSION
    from recordings.segment import software_version
    from recordings.types import Capture, CaptureStatus, SessionMeta
    from recordings.writer import SessionWriter

    actions = np.linspace(0, grid.n_actions - 1, n_views).round().astype(int)
    meta = SessionMeta(
        object_name="block",
        seed=0,
        planned_poses=n_views,
        software_version=software_version(),
        format_version=FORMAT_VERSION,
        rig=scene.rig,
        session_id="bench",
    )
    errors = []
    with SessionWriter(root / "block" / "bench", meta, captures_per_segment=100, fsync=False) as w:
        for i, a in enumerate(actions):
            y, p = grid.centre_ticks(int(a))
            y, p = int(y + rng.integers(-40, 41)), int(p + rng.integers(-40, 41))
            E = pose_error(rng.uniform(0, ERROR_DEG), rng.uniform(0, ERROR_M), rng)
            errors.append(E)
            c = Capture(
                index=i,
                object_name="block",
                status=CaptureStatus.OK,
                goal_yaw_ticks=y,
                goal_pitch_ticks=p,
                yaw_ticks=y,
                pitch_ticks=p,
                reached_tolerance=True,
                move_duration_s=1.0,
                stamp_ns=time.time_ns(),
                points_m=scene.render(y, p, rng, E),
            )
            w.write_capture(dataclasses.replace(c))
    return errors


def alignment_errors(
    corrections: Sequence[NDArray[np.float64]],
    errors: Sequence[NDArray[np.float64]],
    grid_pairs: list[tuple[int, int]],
) -> tuple[list[float], list[float]]:
    rot, trans = [], []
    for i, j in grid_pairs:
        D = (corrections[i] @ errors[i]) @ invert(corrections[j] @ errors[j])
        rot.append(rotation_angle_deg(D))
        trans.append(translation_m(D) * 1e3)
    return rot, trans


def pct(values: Sequence[float]) -> str:
    v = np.asarray(values)
    return f"median {np.median(v):.2f}, p95 {np.percentile(v, 95):.2f}, max {v.max():.2f}"


# ---------------------------------------------------------------------------- betti
def betti_at_radii(
    points: NDArray[np.floating[Any]], radii: Sequence[float]
) -> list[tuple[int, int]]:
    """(beta0, beta1) of the Vietoris-Rips complex at each radius (edge in when its
    length <= r). Edge lengths are snapped up to the next radius (the complexes at the
    radii are unchanged), edge-collapsed, then gudhi's persistence."""
    import gudhi
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    radii = sorted(radii)
    pairs = cKDTree(pts).query_pairs(radii[-1], output_type="ndarray")
    lengths = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1)
    snapped = np.asarray(radii)[np.searchsorted(radii, lengths)]
    st = gudhi.SimplexTree()
    st.insert_batch(np.arange(len(pts))[None, :], np.zeros(len(pts)))
    st.insert_batch(pairs.T, snapped)
    st.collapse_edges(-1)
    st.expansion(2)
    st.compute_persistence(persistence_dim_max=False)
    out = []
    for r in radii:
        b = []
        for dim in (0, 1):
            iv = st.persistence_intervals_in_dimension(dim)
            b.append(int(np.sum((iv[:, 0] <= r) & (iv[:, 1] > r))) if len(iv) else 0)
        out.append((b[0], b[1]))
    return out


def betti_section(
    clouds: dict[str, NDArray[np.float32]], voxels_mm: Sequence[float], radii_m: Sequence[float]
) -> None:
    print(
        "\n== voxel filter vs Betti numbers (beta0/beta1 at radii "
        + ", ".join(f"{r * 1e3:g}" for r in radii_m)
        + " mm)"
    )
    for name, cloud in clouds.items():
        print(f"-- {name}")
        for v in voxels_mm:
            pts = cloud if v == 0 else filter_cloud(cloud, TurConfig().with_voxel(v * 1e-3).union)
            t0 = time.perf_counter()
            b = betti_at_radii(pts, radii_m)
            dt = time.perf_counter() - t0
            cells = "  ".join(f"{b0:5d}/{b1:<5d}" for b0, b1 in b)
            print(f"   voxel {v:4.2f} mm: {len(pts):6d} pts  {cells}  ({dt:.1f} s)")


# ---------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small version (seconds)")
    ap.add_argument("--betti", action="store_true", help="voxel size vs Betti numbers")
    ap.add_argument("--views", type=int, default=None, help="views in the store (200)")
    ap.add_argument("--points", type=int, default=None, help="points per view (20000)")
    ap.add_argument(
        "--modes", default="posegraph", help="comma list of posegraph, reference, pairwise to build"
    )
    ap.add_argument(
        "--patch-m", type=float, default=0.025, help="--betti: radius of the measured patch (m)"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    n_views = args.views or (24 if args.quick else 200)
    n_points = args.points or (5000 if args.quick else 20000)
    reps = 3 if args.quick else 10
    rng = np.random.default_rng(args.seed)
    grid = ActionGrid()
    scene = SubsampledRig(SyntheticRig(block_with_hole()), n_points)
    reg = RegistrationConfig()
    print(f"(load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(
        f"TUR bench: {n_views} views of ~{n_points} points, pose errors up to "
        f"{ERROR_DEG} deg / {ERROR_M * 1e3:g} mm"
    )

    # -- one registration between neighbouring views
    a, b = grid.index(5, 4), grid.index(6, 4)
    ya, pa = grid.centre_ticks(a)
    yb, pb = grid.centre_ticks(b)
    raw_a = scene.render(ya, pa, rng)
    E = pose_error(ERROR_DEG, ERROR_M, rng)
    raw_b = scene.render(yb, pb, rng, E)
    axis = scene.rig.yaw.rotation_axis
    obj_a = to_object_frame(raw_a, scene.rig, ya, pa)
    obj_b = to_object_frame(raw_b, scene.rig, yb, pb)
    t_prep, target = timed(
        lambda: prepare(obj_a, reg, camera_position_object_m(scene.rig, ya, pa), axis), reps
    )
    source = prepare(obj_b, reg, camera_position_object_m(scene.rig, yb, pb), axis)
    t_icp, out = timed(lambda: register(source, target, reg), reps)
    resid = out.transformation @ E
    print(
        f"\nview of {len(raw_a)} points; registration cloud {len(target)} points "
        f"(icp_voxel {reg.icp_voxel_m * 1e3 if reg.icp_voxel_m else 0:g} mm)"
    )
    print(f"prepare (voxel + normals, once per view): {t_prep * 1e3:.1f} ms")
    print(
        f"registration (ICP point-to-plane + check): {t_icp * 1e3:.1f} ms; "
        f"accepted={out.accepted}, fitness {out.fitness:.3f}, rmse "
        f"{out.inlier_rmse_m * 1e3:.2f} mm; residual {rotation_angle_deg(resid):.3f} deg / "
        f"{translation_m(resid) * 1e3:.3f} mm (injected {ERROR_DEG} deg / "
        f"{ERROR_M * 1e3:g} mm)"
    )
    # -- unions
    t_cat, u = timed(lambda: union([obj_a, obj_b]), reps * 10)
    ucfg = TurConfig().union
    t_vox, uv = timed(lambda: union([obj_a, obj_b], ucfg), reps)
    print(f"union of two views (concatenation): {t_cat * 1e6:.0f} us, {len(u)} points")
    print(
        f"union + voxel filter {ucfg.voxel_size_m * 1e3 if ucfg.voxel_size_m else 0:g} mm: "
        f"{t_vox * 1e3:.1f} ms, {len(uv)} points"
    )

    # -- the view store of one object
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "rec"
        t0 = time.perf_counter()
        errors = write_recording(root, scene, grid, n_views, rng)
        print(f"\n(recording of {n_views} captures written in {time.perf_counter() - t0:.1f} s)")
        modes = {
            "posegraph": MultiviewConfig(),
            "reference": MultiviewConfig(global_method="reference"),
            "pairwise": MultiviewConfig(mode="pairwise"),
        }
        for name in args.modes.split(","):
            tur = TurConfig(multiview=modes[name.strip()])
            cfg = ViewStoreConfig(
                recordings=(root,),
                store_dir=Path(tmp) / f"store-{name}",
                settings=StoreSettings(tur=tur),
            )
            t0, c0 = time.perf_counter(), time.process_time()
            report = build_views(cfg)
            t_build, c_build = time.perf_counter() - t0, time.process_time() - c0
            (ob,) = report.objects
            t1 = time.perf_counter()
            views = report.store.views("block")
            t_load = time.perf_counter() - t1
            t1 = time.perf_counter()
            again = build_views(cfg).objects[0]
            t_current = time.perf_counter() - t1
            acts = sorted(views.clouds)
            infos = [views.info[x][0] for x in acts]
            errs = [errors[i.capture_index] for i in infos]
            pairs = [
                (i, j)
                for i in range(len(acts))
                for j in range(i + 1, len(acts))
                if grid.angular_difference_deg(acts[i], acts[j]) < 45
            ]
            kin_r, kin_t = alignment_errors([np.eye(4)] * len(acts), errs, pairs)
            reg_r, reg_t = alignment_errors([i.correction for i in infos], errs, pairs)
            print(
                f"\n== view store, {name}: {ob.n_views} views in {t_build:.1f} s "
                f"(target < 60 s; CPU {c_build:.1f} s); {ob.registration.summary()}"
            )
            print(f"   load {t_load:.2f} s; second build ({again.status}) {t_current:.2f} s")
            print(
                f"   relative error of {len(pairs)} view pairs < 45 deg apart, deg: "
                f"kinematic {pct(kin_r)} -> registered {pct(reg_r)}"
            )
            print(
                f"   relative error, mm (at the object centre): kinematic {pct(kin_t)} "
                f"-> registered {pct(reg_t)}"
            )
    if args.betti:
        # exact Betti numbers of dense unions are slow (neighbours within 4 mm grow with
        # density): measure on a patch of the object, the points within 30 mm of a
        # surface point, which keeps the local density (and so the voxel's effect)
        both = union([obj_a, apply_t(out.transformation, obj_b)])
        centre = obj_a[len(obj_a) // 2].astype(np.float64)

        def patch(pts: NDArray[np.float32]) -> NDArray[np.float32]:
            return pts[np.linalg.norm(pts - centre, axis=1) < args.patch_m]

        raw = {
            "patch of one view": patch(obj_a),
            "patch of the union of two registered views": patch(both),
        }
        voxels = (0.0, 0.5, 1.0, 2.0) if args.quick else (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
        betti_section(raw, voxels, (0.002, 0.003, 0.004))
    print(f"\n(load average at the end: {os.getloadavg()[0]:.1f})")
    return 0


def apply_t(T: NDArray[np.float64], pts: NDArray[np.float32]) -> NDArray[np.float32]:
    return (pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)


if __name__ == "__main__":
    raise SystemExit(main())

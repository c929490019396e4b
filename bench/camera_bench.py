"""Simulated D415 throughput and cloud sizes.

Measures, on this machine:
* simulated frames per second at the configured stream size (1280x720 by default), one
  frame per capture: render + noise + rs.software_device + filters + rs.pointcloud +
  crop, i.e. ``SimCamera.capture()``; target >= 10 frames/s;
* the time of each stage (median over the frames);
* points per cropped cloud for every catalogue object over random poses.

Run:  .venv/bin/python bench/camera_bench.py [--quick] [--frames N] [--object NAME]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from daemon.camera.config import load_camera_config
from daemon.sim.camera import SimCamera
from daemon.sim.objects import catalogue
from recordings.rig import RigGeometry

TARGET_FPS = 10.0


class RandomPoses:
    """Uniform poses over the motor ranges, seeded (as the capture daemon draws them)."""

    def __init__(self, rig: RigGeometry, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.rig = rig
        self.current = (2048, 2048)

    def next(self) -> None:
        yaw, pitch = self.rig.yaw, self.rig.pitch
        self.current = (int(self.rng.integers(yaw.min_ticks, yaw.max_ticks + 1)),
                        int(self.rng.integers(pitch.min_ticks, pitch.max_ticks + 1)))

    def __call__(self) -> tuple[int, int]:
        return self.current


@contextmanager
def _timed(times: dict[str, list[float]], key: str) -> Iterator[None]:
    t0 = time.perf_counter()
    yield
    times.setdefault(key, []).append(time.perf_counter() - t0)


def bench_fps(object_name: str, frames: int, seed: int) -> float:
    cfg = load_camera_config()
    rig = RigGeometry()
    poses = RandomPoses(rig, seed)
    cam = SimCamera(cfg, rig, object_name, poses, seed=seed)
    t0 = time.perf_counter()
    cam.connect()
    setup_s = time.perf_counter() - t0
    poses.next()
    cam.capture()  # first capture warms caches
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(frames):
        poses.next()
        cam.capture()
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    fps = frames / total
    st = cfg.stream
    print(f"simulated D415, {st.width}x{st.height} z16, object {object_name}, {frames} frames "
          f"at random poses")
    print(f"  setup (scene build, static render, noise bank): {setup_s:.2f} s")
    print(f"  capture(): {1000 * total / frames:.1f} ms/frame = {fps:.1f} frames/s "
          f"(target >= {TARGET_FPS:g}: {'met' if fps >= TARGET_FPS else 'NOT met'}); "
          f"CPU {1000 * cpu / frames:.1f} ms/frame, all threads (load average now "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")

    # stage breakdown with the camera's own parts
    times: dict[str, list[float]] = {}
    scene, synth, sensor, proc = cam.scene, cam._synth, cam._sensor, cam._processor
    assert proc is not None
    rng = np.random.default_rng(seed)
    for _ in range(max(3, frames // 2)):
        poses.next()
        yaw, pitch = poses()
        with _timed(times, "render (RaycastingScene)"):
            r = scene.render(yaw, pitch)
        with _timed(times, "D415 noise model"):
            z16 = synth.frame(r.depth_m, r.cos_incidence, r.dynamic_box, rng)
        with _timed(times, "rs.software_device push + queue"):
            sensor.push(z16)
            frame = sensor.wait(1000)
        with _timed(times, "filters + rs.pointcloud + crop"):
            proc.cloud([frame])
    for key, vals in times.items():
        print(f"    {key:<34s} {1000 * statistics.median(vals):6.1f} ms")
    cam.close()
    return fps


def bench_points(poses_per_object: int, seed: int) -> None:
    cfg = load_camera_config()
    rig = RigGeometry()
    print(f"points per cropped cloud, {poses_per_object} random poses per object:")
    print(f"  {'object':<16s} {'held-out':>8s} {'mean':>7s} {'min':>7s} {'max':>7s}")
    for spec in catalogue():
        poses = RandomPoses(rig, seed)
        with SimCamera(cfg, rig, spec.name, poses, seed=seed) as cam:
            counts = []
            for _ in range(poses_per_object):
                poses.next()
                counts.append(len(cam.capture().points_m))
        print(f"  {spec.name:<16s} {'yes' if spec.held_out else '':>8s} "
              f"{statistics.mean(counts):7.0f} {min(counts):7d} {max(counts):7d}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--quick", action="store_true", help="a small run in seconds")
    parser.add_argument("--frames", type=int, default=None, help="frames for the fps run")
    parser.add_argument("--poses", type=int, default=None, help="poses per object")
    parser.add_argument("--object", default="bunny", help="object of the fps run")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    frames = args.frames or (10 if args.quick else 100)
    poses = args.poses or (2 if args.quick else 20)
    fps = bench_fps(args.object, frames, args.seed)
    bench_points(poses, args.seed)
    return 0 if fps >= TARGET_FPS or args.quick else 1


if __name__ == "__main__":
    sys.exit(main())

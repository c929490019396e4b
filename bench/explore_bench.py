"""Benchmark of the live NBV loop on the emulated rig (issue #18's targets).

Runs ``nbv-train explore``'s loop (:func:`trainer.explore.loop.run`) against an emulated
rig server (``nbv-capture serve --sim``) at the D415's 848x480 mode and reports

* the decision time per step: register (TUR) + Betti numbers of the union + predict,
  excluding the move and the grab (target: median < 1 s on 2 cores);
* the protocol's round-trip overhead: ``status`` requests on the open connection
  (target: median < 2 ms);

with the machine and the load average before and after. A model (``--model``, e.g. the
demo's ``demo-out/report/models/paper-final.pt``) makes the policy the network and the
grid and radii the model's; without one the ``fixed`` baseline is used.

    python bench/explore_bench.py --model demo-out/report/models/paper-final.pt
    python bench/explore_bench.py --episodes 2 --views 6 --object torus_knot
    python bench/explore_bench.py --model MODEL --compare   # and the baselines' V, points
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.machine import describe_machine  # noqa: E402

CAMERA_848 = REPO / "firmware_config" / "camera" / "d415-848x480.toml"


def _load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f}"


def _median_ms(xs: list[float]) -> str:
    return f"median {1e3 * statistics.median(xs):.2f} ms, p90 " \
           f"{1e3 * sorted(xs)[int(0.9 * (len(xs) - 1))]:.2f} ms (n={len(xs)})"


def _warm_up() -> None:
    """Pay the one-off costs outside the figures: open3d's import (the first ICP) and the
    JIT compilation of the Betti kernels (the first Betti numbers)."""
    t0 = time.perf_counter()
    import numpy as np
    import open3d  # noqa: F401

    from trainer.topology import compute_betti

    compute_betti(np.random.default_rng(0).random((500, 3)) * 0.02, (0.002, 0.003, 0.004))
    print(f"warm-up (open3d import, Betti JIT): {time.perf_counter() - t0:.1f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", default="perforated_cube")
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--views", type=int, default=6)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--status-requests", type=int, default=2000)
    ap.add_argument("--sim-speed", type=float, default=50.0)
    ap.add_argument("--camera-config", type=Path, default=CAMERA_848)
    ap.add_argument("-o", "--out", type=Path, default=None,
                    help="Keep the episodes here (default: a temporary directory).")
    ap.add_argument("--compare", action="store_true",
                    help="Also run one episode per baseline (random, new-surface, fixed) "
                         "from the same start and print V and points per policy.")
    args = ap.parse_args(argv)

    from trainer.explore.client import RigClient, SimServer
    from trainer.explore.loop import ExploreConfig, run

    print(describe_machine())
    _warm_up()
    print(f"before: {_load()}")
    root = args.out or Path(tempfile.mkdtemp(prefix="explore-bench-"))
    sock_dir = Path(tempfile.mkdtemp(prefix="nbv-bench-"))
    sim_args = ["--camera-config", str(args.camera_config), "--sim-speed", f"{args.sim_speed:g}"]
    decision: list[float] = []
    stages: dict[str, list[float]] = {"register_s": [], "betti_s": [], "predict_s": [],
                                      "move_s": [], "grab_s": [], "write_s": [],
                                      "capture_s": []}
    points: list[int] = []
    try:
        with SimServer(args.object, root / "recordings", sock_dir / "rig.sock",
                       extra_args=sim_args, log_path=root / "server.log") as server:
            for e in range(args.episodes):
                cfg = ExploreConfig(
                    out=root / f"episode-{e}", rig_url=server.url, model=args.model,
                    policy="model" if args.model else "fixed", views=args.views,
                    patience=args.views, start_yaw_ticks=(2048 + 300 * e) % 4096,
                    start_pitch_ticks=2048, echo=lambda text: print("  " + text))
                t0 = time.perf_counter()
                result = run(cfg)
                print(f"episode {e}: {len(result.steps)} views in "
                      f"{time.perf_counter() - t0:.1f} s ({result.reason})")
                for s in result.steps:
                    decision.append(s.timing_s["decision_s"])
                    for k, xs in stages.items():
                        xs.append(s.timing_s.get(k, 0.0))
                    points.append(s.points)
            compared = []
            if args.compare:
                names = (["model"] if args.model else []) + ["random", "new-surface", "fixed"]
                grid = None
                if args.model:  # the baselines on the model's grid: the same first view
                    from trainer.policy.checkpoint import Checkpoint

                    g = Checkpoint.load(args.model).config.grid
                    grid = (g.n_yaw, g.n_pitch)
                for name in names:
                    cfg = ExploreConfig(
                        out=root / f"compare-{name}", rig_url=server.url,
                        model=args.model if name == "model" else None, policy=name,
                        views=args.views, patience=args.views, start_yaw_ticks=2048,
                        start_pitch_ticks=2048, grid=None if name == "model" else grid,
                        echo=lambda text: None)
                    res = run(cfg)
                    compared.append((name, res.steps))
            with RigClient(server.url) as client:
                for _ in range(50):
                    client.request("status")
                rtt = []
                for _ in range(args.status_requests):
                    t = time.perf_counter()
                    client.request("status")
                    rtt.append(time.perf_counter() - t)
    finally:
        shutil.rmtree(sock_dir, ignore_errors=True)
        if args.out is None:
            shutil.rmtree(root, ignore_errors=True)
    print()
    print(f"camera {args.camera_config.name}, object {args.object}, "
          f"policy {'model ' + str(args.model) if args.model else 'fixed'}, "
          f"{args.episodes} episode(s) x {args.views} views; union up to {max(points)} points")
    dec_med = statistics.median(decision)
    print(f"decision per step (register + Betti + predict, no move): median "
          f"{dec_med:.3f} s, max {max(decision):.3f} s (n={len(decision)}) "
          f"[target < 1 s: {'met' if dec_med < 1.0 else 'MISSED'}]")
    for k, xs in stages.items():
        print(f"  {k:<11} median {statistics.median(xs):.3f} s  max {max(xs):.3f} s")
    rtt_med = statistics.median(rtt)
    print(f"status round trip: {_median_ms(rtt)} "
          f"[target < 2 ms: {'met' if rtt_med < 0.002 else 'MISSED'}]")
    if compared:
        print(f"\npolicies from the same first view ({args.views} views each; V = "
              "alpha * sum beta1 - (1 - alpha) * sum beta0 of the union):")
        print(f"  {'policy':<12} {'V per step':<48} {'points':>7}")
        for name, steps in compared:
            vs = " ".join(f"{s.value:.0f}" for s in steps)
            print(f"  {name:<12} {vs:<48} {steps[-1].points:>7}")
    print(f"after: {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: one train/test cycle of the paper protocol, extrapolated to the full run.

The paper's protocol is 1,000 cycles of 512 training batches then 512 test batches of
64 states. Target: the full protocol in under 15 minutes on this machine. The tables are
synthetic (:mod:`trainer.testing.tables`) with the paper's shape: 7 objects x 200
actions x 3 radii. Wall time depends on what else runs on the machine, so the load
average and the process CPU time are printed too (CPU time ~ wall time on an idle core).

    .venv/bin/python bench/train_bench.py            # 3 timed paper cycles + 1 online
    .venv/bin/python bench/train_bench.py --quick    # 64 + 64 batches, extrapolated
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch

from trainer.actions import ActionGrid
from trainer.policy.config import Mode, TrainConfig
from trainer.policy.train import TrainingLoop, prepare
from trainer.testing.tables import synthetic_tables

PAPER_CYCLES = 1000
PAPER_BATCHES = 512
TARGET_S = 15 * 60


def _time_cycles(loop: TrainingLoop, n: int, test_samples: int) -> tuple[
    list[float], list[float], list[float]
]:
    """Wall and CPU time of ``n`` full cycles, and wall time of the test part alone."""
    wall: list[float] = []
    cpu: list[float] = []
    test: list[float] = []
    for i in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        loop.cycle(i + 2)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        t0 = time.perf_counter()
        loop.test(test_samples)
        test.append(time.perf_counter() - t0)
    return wall, cpu, test


def _minutes(cycle_s: float, scale: float) -> str:
    total = cycle_s * scale * PAPER_CYCLES
    verdict = "meets" if total < TARGET_S else "MISSES"
    return f"{total:.0f} s = {total / 60:.1f} min ({verdict} the {TARGET_S / 60:.0f} min target)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="64 + 64 batches per cycle, 2 cycles")
    ap.add_argument("--cycles", type=int, default=None, help="timed cycles [3; quick: 2]")
    ap.add_argument("--threads", type=int, default=1, help="torch threads [1]")
    ap.add_argument("--objects", type=int, default=7, help="synthetic objects [7]")
    args = ap.parse_args()

    batches = 64 if args.quick else PAPER_BATCHES
    scale = PAPER_BATCHES / batches
    n_cycles = args.cycles or (2 if args.quick else 3)
    grid = ActionGrid()
    t0 = time.perf_counter()
    tables = synthetic_tables(grid, args.objects, seed=0)
    t_tables = time.perf_counter() - t0
    print(f"load average before: {', '.join(f'{v:.2f}' for v in os.getloadavg())} "
          f"on {os.cpu_count()} CPUs; torch {torch.__version__}, {args.threads} thread(s)")

    with tempfile.TemporaryDirectory() as tmp:
        modes: tuple[Mode, ...] = ("paper", "online")
        for mode in modes:
            cfg = TrainConfig(
                db=Path(tmp) / "t.npz", out=Path(tmp) / f"{mode}.pt", mode=mode,
                cycles=PAPER_CYCLES, train_batches=batches, test_batches=batches,
                num_threads=args.threads, show_progress=False,
            )
            torch.set_num_threads(cfg.num_threads)
            t0 = time.perf_counter()
            data = prepare(cfg, tables)
            loop = TrainingLoop(cfg, data)
            t_prep = time.perf_counter() - t0
            loop.cycle(1)  # warm-up
            runs = 1 if mode == "online" else n_cycles
            wall, cpu, test = _time_cycles(loop, runs, batches * cfg.batch_size)
            w, c, te = statistics.median(wall), statistics.median(cpu), statistics.median(test)
            print(f"[{mode}] {data.train_idx.size} training states, "
                  f"{data.heldout_idx.size} test states, {data.observations.shape[1]} inputs, "
                  f"{data.states.n_actions} actions; precompute {t_prep:.2f} s "
                  f"(tables {t_tables:.2f} s)")
            print(f"[{mode}] cycle of {batches}+{batches} batches of {cfg.batch_size}: wall "
                  f"median {w:.3f} s over {runs} ({', '.join(f'{s:.3f}' for s in wall)}), "
                  f"CPU {c:.3f} s; test part {te:.3f} s wall; "
                  f"{1e3 * (w - te) / batches:.3f} ms wall per training batch")
            print(f"[{mode}] paper protocol ({PAPER_CYCLES} cycles of {PAPER_BATCHES}+"
                  f"{PAPER_BATCHES}), extrapolated: wall {_minutes(w, scale)}; "
                  f"CPU {_minutes(c, scale)}")
    print(f"load average after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()

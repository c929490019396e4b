"""Start-up of the CLIs, timed as whole processes: ``nbv-train betti`` on a 20k-point
``.npy`` cold and warm, and ``--help`` of every CLI and every subcommand.

* cold: numba's cache is an empty directory (``NUMBA_CACHE_DIR`` set to a new temporary
  directory), so the command compiles the kernels it needs: a first run with no set-up.
* after set-up: the same fresh directory, then the set-up step
  (``python -m trainer.topology.warmup``, timed too), then the command: a user's first
  run after ``scripts/bootstrap.sh``.
* warm: the environment's own numba cache, after one untimed set-up step (so it holds
  every kernel): any later run.

Each figure is the wall time (and CPU time, user + sys) of the whole process, from
before it is started until it has been reaped, as min / median / max over the runs
(the median is the one to quote: a shared machine is noisy), with the machine and the
load average before and after. ``compute`` is the engine's own time inside ``betti``
(its ``--json`` ``compute_s``). The ``--help`` commands are found by walking the click
groups of the three CLIs.

    .venv/bin/python bench/startup_bench.py [--quick] [--runs N] [--cold-runs N]
        [--points N] [--no-help] [--no-betti]

``--quick``: 3 runs, one cold run, the top-level ``--help`` of each CLI only.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for bench.machine

from bench.machine import describe_machine

CLIS = {"nbv-capture": "daemon.cli", "nbv-rec": "recordings.cli", "nbv-train": "trainer.cli"}
SETUP = [sys.executable, "-m", "trainer.topology.warmup", "--quiet"]
TARGET_BETTI_S = 1.0  # warm, end to end
TARGET_HELP_S = 0.5


@dataclass
class Runs:
    """Wall and CPU seconds of each run of one command."""

    label: str
    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)

    def row(self, target: str = "") -> str:
        def mmm(xs: list[float]) -> str:
            if not xs:
                return f"{'-':>20}"
            return f"{min(xs):6.3f} {statistics.median(xs):6.3f} {max(xs):6.3f}"

        extra = f"  compute {statistics.median(self.compute):.3f}" if self.compute else ""
        return (f"  {self.label:<44} {len(self.wall):>2}  {mmm(self.wall)}   {mmm(self.cpu)}"
                f"{extra}{'  ' + target if target else ''}")


def _executable(name: str) -> str:
    """The CLI next to this interpreter (the venv's), else on PATH."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    found = shutil.which(name)
    if found is None:
        raise SystemExit(f"startup_bench: {name} not found next to {sys.executable} or on PATH")
    return found


def time_process(argv: Sequence[str], env: Mapping[str, str]) -> tuple[float, float, str]:
    """(wall s, CPU s of the child, its stdout) of one whole process; raises on failure."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=dict(env), capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(argv)} exited with {proc.returncode}: {proc.stderr.strip()[-500:]}"
        )
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def _record(runs: Runs, argv: Sequence[str], env: Mapping[str, str]) -> None:
    wall, cpu, out = time_process(argv, env)
    runs.wall.append(wall)
    runs.cpu.append(cpu)
    if "--json" in argv:
        runs.compute.append(float(json.loads(out)["compute_s"]))


def help_commands() -> list[list[str]]:
    """``[cli, *subcommand path, '--help']`` for every CLI and every (nested) subcommand."""
    import importlib

    import click

    out: list[list[str]] = []

    def walk(cmd: click.Command, path: list[str]) -> None:
        out.append([*path, "--help"])
        if isinstance(cmd, click.Group):
            for name in sorted(cmd.list_commands(click.Context(cmd))):
                sub = cmd.get_command(click.Context(cmd), name)
                if sub is not None and not sub.hidden:
                    walk(sub, [*path, name])

    for cli, module in CLIS.items():
        walk(importlib.import_module(module).main, [cli])
    return out


def _cloud(path: Path, n: int) -> None:
    import numpy as np

    from trainer.testing.surfaces import torus_cloud

    np.save(path, torus_cloud(n, np.random.default_rng(0)))


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f}"


def bench_betti(cloud: Path, runs: int, cold_runs: int) -> list[tuple[Runs, str]]:
    betti = [_executable("nbv-train"), "betti", str(cloud), "--json"]
    base = dict(os.environ)
    rows: list[tuple[Runs, str]] = []
    if cold_runs:
        cold = Runs("nbv-train betti (cold: empty numba cache)")
        setup = Runs("set-up: python -m trainer.topology.warmup")
        first = Runs("nbv-train betti (first run after set-up)")
        for _ in range(cold_runs):
            with tempfile.TemporaryDirectory(prefix="startup-bench-numba-") as d:
                env = {**base, "NUMBA_CACHE_DIR": d}
                _record(cold, betti, env)
            with tempfile.TemporaryDirectory(prefix="startup-bench-numba-") as d:
                env = {**base, "NUMBA_CACHE_DIR": d}
                _record(setup, SETUP, env)
                _record(first, betti, env)
        rows += [(cold, ""), (setup, ""), (first, f"target < {TARGET_BETTI_S:g} s")]
    time_process(SETUP, base)  # the environment's own cache, filled and stamped
    warm = Runs("nbv-train betti (warm)")
    for _ in range(runs):
        _record(warm, betti, base)
    rows.append((warm, f"target < {TARGET_BETTI_S:g} s"))
    return rows


def bench_help(commands: list[list[str]], runs: int) -> list[tuple[Runs, str]]:
    env = dict(os.environ)
    exe = {cli: _executable(cli) for cli in CLIS}
    time_process([exe[commands[0][0]], "--help"], env)  # page cache: the first is not counted
    rows: list[tuple[Runs, str]] = []
    for argv in commands:
        r = Runs(" ".join(argv))
        for _ in range(runs):
            _record(r, [exe[argv[0]], *argv[1:]], env)
        rows.append((r, f"target < {TARGET_HELP_S:g} s"))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="3 runs, 1 cold run, top-level --help only")
    parser.add_argument("--runs", type=int, default=None, help="warm runs per command [5]")
    parser.add_argument("--cold-runs", type=int, default=None,
                        help="cold runs of betti, each with a new numba cache [2]; 0: none")
    parser.add_argument("--points", type=int, default=20_000, help="points of the cloud")
    parser.add_argument("--no-help", action="store_true", help="skip the --help commands")
    parser.add_argument("--no-betti", action="store_true", help="skip betti")
    args = parser.parse_args()
    runs = args.runs if args.runs is not None else (3 if args.quick else 5)
    cold_runs = args.cold_runs if args.cold_runs is not None else (1 if args.quick else 2)

    print(describe_machine())
    print(f"load average at start: {_load()}")
    t0 = time.perf_counter()
    rows: list[tuple[Runs, str]] = []
    with tempfile.TemporaryDirectory(prefix="startup-bench-") as tmp:
        if not args.no_betti:
            cloud = Path(tmp) / f"torus{args.points}.npy"
            _cloud(cloud, args.points)
            rows += bench_betti(cloud, runs, cold_runs)
        if not args.no_help:
            commands = help_commands()
            if args.quick:
                commands = [c for c in commands if len(c) == 2]
            rows += bench_help(commands, runs)
    print("whole processes, seconds: runs, wall min/median/max, CPU (user+sys) min/median/max")
    for r, target in rows:
        print(r.row(target))
    helps = [statistics.median(r.wall) for r, _ in rows if r.label.endswith("--help")]
    if helps:
        print(f"  --help: slowest median {max(helps):.3f} s over {len(helps)} commands")
    print(f"load average at end: {_load()}  ({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

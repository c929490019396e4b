"""The machine line the benchmarks print (figures are only comparable on one machine)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

from bench.machine import cpu_model, describe_machine


def test_cpu_model_is_read_from_cpuinfo(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\n"
                    "processor\t: 1\nmodel name\t: AMD EPYC 7B13\n")
    assert cpu_model(info) == "AMD EPYC 7B13"


def test_without_a_model_name_the_platform_answers(tmp_path: Path) -> None:
    expected = platform.processor() or platform.machine() or "unknown CPU"
    assert cpu_model(tmp_path / "missing") == expected
    arm = tmp_path / "cpuinfo"  # e.g. some ARM kernels: no "model name" line
    arm.write_text("processor\t: 0\nBogoMIPS\t: 50.00\nCPU implementer\t: 0x41\n")
    assert cpu_model(arm) == expected
    line = describe_machine()
    assert line.startswith("machine: ") and f"{os.cpu_count()} CPUs" in line
    assert platform.python_version() in line

"""One line describing the machine a benchmark ran on (figures differ between machines:
the same commit measured 1.5-1.7x slower hash tables on one 2-core host than on another)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name from ``/proc/cpuinfo``, else what :mod:`platform` knows."""
    try:
        for line in cpuinfo.read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def describe_machine() -> str:
    """'machine: <CPU model>, <n> CPUs, Python <version>'."""
    return (f"machine: {cpu_model()}, {os.cpu_count()} CPUs, "
            f"Python {platform.python_version()}")

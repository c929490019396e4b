"""The daemon's fault matrix in quick mode (bench/fault_matrix_daemon.py --quick).

One or two cases of every fault class against the emulated rig: SIGKILL + resume, SIGTERM
mid-move and mid-write, the emulator's serial faults, camera faults, disk full, read-only
directories, bad configs. Every case must be clean: no traceback, no hang, nothing lost,
duplicated or wrong.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench" / "fault_matrix_daemon.py"
CLASSES = {"bad configs", "SIGKILL + resume", "SIGTERM mid-move / mid-write",
           "serial faults (emulator)", "camera faults", "disk full"}


def test_quick_fault_matrix_is_clean(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(BENCH), "--quick", "--json", "--work",
                           str(tmp_path)], capture_output=True, text=True, timeout=600,
                          check=False)
    doc = json.loads(proc.stdout)
    cases = doc["cases"]
    bad = [c for c in cases if c["verdict"] != "clean"]
    assert not bad, bad
    assert proc.returncode == 0, proc.stderr[-2000:]
    seen = {c["fault_class"] for c in cases}
    assert seen >= CLASSES, seen
    assert sum(c["fault_class"] == "bad configs" for c in cases) >= 50
    assert sum(c["fault_class"] == "serial faults (emulator)" for c in cases) >= 7

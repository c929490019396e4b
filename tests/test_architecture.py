"""The architecture's import-linter contracts (pyproject.toml) hold, and break on a
deliberate violation of each kind: run on a copy of the packages with one import added."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")
pytestmark = pytest.mark.skipif(not LINT.exists(), reason="import-linter not installed")


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(LINT), "--config", str(root / "pyproject.toml"), "--no-cache"],
                          cwd=root, env=env, capture_output=True, text=True, timeout=300,
                          check=False)


@pytest.fixture(scope="module")
def copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("arch")
    for pkg in ("daemon", "recordings", "trainer", "firmware_config"):
        shutil.copytree(ROOT / pkg, root / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "*.npz", "*.mcap", "*.png"))
    shutil.copy2(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


def test_the_contracts_hold(copy: Path) -> None:
    res = _lint(copy)
    assert res.returncode == 0, res.stdout + res.stderr
    assert " broken" not in res.stdout.lower().replace("0 broken", "")


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("trainer/actions.py", "import daemon.errors", "never import each other"),
    ("recordings/layout.py", "import trainer.errors", "imports neither the daemon nor"),
    ("trainer/tur/union.py", "import trainer.views.store", "registration library below"),
    ("daemon/camera/driver.py", "import daemon.sim.camera", "daemon"),
    ("trainer/policy/results.py", "import trainer.policy.evaluate", "no import circles"),
    ("trainer/policy/train.py", "import trainer.testing.tables", "synthetic test data"),
])
def test_a_deliberate_violation_breaks_its_contract(copy: Path, module: str, line: str,
                                                    contract: str) -> None:
    path = copy / module
    original = path.read_text()
    path.write_text(original + f"\n{line}  # deliberate violation\n")
    try:
        res = _lint(copy)
    finally:
        path.write_text(original)
    assert res.returncode != 0, res.stdout
    broken = res.stdout.split("Broken contracts", 1)[-1]
    assert contract in broken, res.stdout
    # the report names the offending import (by its module's last part, at least)
    assert Path(module).stem in broken, res.stdout

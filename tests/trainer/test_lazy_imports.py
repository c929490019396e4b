"""Start-up stays light: what a command imports before it needs it (#21 item 5)."""

from __future__ import annotations

import subprocess
import sys


def _modules_after(code: str) -> set[str]:
    script = code + "\nimport sys\nprint(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True)
    return set(out.stdout.split())


def test_loading_a_hash_table_does_not_import_the_engine() -> None:
    mods = _modules_after("import trainer.hashtable.db")
    assert "numba" not in mods
    assert "trainer.topology.engine" not in mods


def test_the_trainer_cli_imports_no_numpy_for_its_help() -> None:
    mods = _modules_after("import trainer.cli")
    assert "numpy" not in mods and "numba" not in mods and "torch" not in mods


def test_hashtable_run_is_the_function_whatever_was_imported_first() -> None:
    code = ("import importlib\nm = importlib.import_module('trainer.hashtable.run')\n"
            "from trainer.hashtable import HashConfig, run\n"
            "assert run is m.run and HashConfig is m.HashConfig, run")
    subprocess.run([sys.executable, "-c", code], check=True)

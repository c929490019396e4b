"""The README's commands on the shipped sample recording run as written (on a copy of
nothing: they read the sample and write into a temporary directory)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _sample_block() -> list[str]:
    text = (ROOT / "README.md").read_text()
    start = text.index("A sample recording ships with the repository")
    block = re.search(r"```sh\n(.*?)```", text[start:], re.S)
    assert block is not None
    lines = [ln.split("  #")[0].strip() for ln in block.group(1).splitlines()]
    return [ln for ln in lines if ln and not ln.startswith("#")]


def test_the_readme_sample_commands_run(tmp_path: Path) -> None:
    commands = _sample_block()
    assert any(c.startswith("nbv-train predict") for c in commands)
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("NBV_DEFAULT_MODEL", None)  # the shipped model itself
    choices = []
    for cmd in commands:
        argv = [a.replace("recordings/samples", str(ROOT / "recordings" / "samples"))
                .replace("/tmp/views", str(tmp_path / "views")) for a in shlex.split(cmd)]
        res = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=300, check=False)
        assert res.returncode == 0, f"{cmd}\n{res.stdout}\n{res.stderr}"
        if argv[:2] == ["nbv-train", "predict"]:
            assert "using the shipped model" in res.stderr
            assert "next best view: bucket" in res.stdout
            choices.append(next(ln for ln in res.stdout.splitlines()
                                if ln.startswith("next best view")))
    # from the recording, and from the exported cloud with its read-back pose: one choice
    assert len(choices) == 2 and choices[0] == choices[1], choices

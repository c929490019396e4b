"""Every console script is a click group with --help, --version and -v."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from daemon.cli import main as capture_main
from recordings.cli import main as rec_main
from trainer.cli import main as train_main


@pytest.mark.parametrize(
    ("group", "name"),
    [(capture_main, "nbv-capture"), (rec_main, "nbv-rec"), (train_main, "nbv-train")],
)
def test_help_and_version(group: click.Group, name: str) -> None:
    runner = CliRunner()
    res = runner.invoke(group, ["--help"])
    assert res.exit_code == 0, res.output
    assert "--verbose" in res.output
    res = runner.invoke(group, ["--version"])
    assert res.exit_code == 0
    assert name in res.output and "0.1.0" in res.output

"""The one error wrapper every CLI uses (recordings.cliutil.cli_errors)."""

from __future__ import annotations

import errno

import click
import pytest
from click.testing import CliRunner

from recordings.cliutil import EXIT_BAD_INPUT, EXIT_FAILED, cli_errors


class _BadError(Exception):
    pass


class _BrokenError(Exception):
    pass


def _command(exc: BaseException) -> click.Command:
    @click.command()
    def cmd() -> None:
        with cli_errors((_BadError, _BrokenError), lambda e: isinstance(e, _BadError),
                        prefix="cmd: "):
            raise exc

    return cmd


@pytest.mark.parametrize(
    ("exc", "code", "message"),
    [
        (_BadError("no such object 'mug'"), EXIT_BAD_INPUT, "Error: cmd: no such object 'mug'"),
        (_BrokenError("the writer died"), EXIT_FAILED, "Error: cmd: the writer died"),
        (OSError(errno.ENOSPC, "No space left on device", "/x/seg.mcap"), EXIT_FAILED,
         "Error: cmd: /x/seg.mcap: No space left on device"),
        (click.BadParameter("--poses must be > 0"), 2, "--poses must be > 0"),
    ],
)
def test_errors_become_one_line_with_their_exit_status(exc: BaseException, code: int,
                                                       message: str) -> None:
    res = CliRunner().invoke(_command(exc))
    assert res.exit_code == code
    assert message in res.output
    assert "Traceback" not in res.output


def test_other_exceptions_are_not_swallowed() -> None:
    res = CliRunner().invoke(_command(KeyError("bug")))
    assert res.exit_code == 1 and isinstance(res.exception, KeyError)

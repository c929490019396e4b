"""How the trainer's commands end on an error: a one-line message, no traceback.

Exit status 2 for bad input (a bad argument, a missing, unreadable or malformed file,
recordings or a table that are not what they should be: :class:`ConfigError`,
:class:`DataError` and the recordings' format errors), 1 for anything else that failed
(e.g. disk full while writing). The README documents these.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import click

from recordings import cliutil
from recordings.cliutil import EXIT_BAD_INPUT, EXIT_FAILED
from recordings.cliutil import BadInput as InputError
from recordings.errors import RecordingError, WriterError
from trainer.errors import ConfigError, DataError, TrainerError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "FiniteFloat", "InputError", "as_click",
           "is_bad_input", "user_errors"]


def is_bad_input(exc: BaseException) -> bool:
    if isinstance(exc, (ConfigError, DataError)):
        return True
    return isinstance(exc, RecordingError) and not isinstance(exc, WriterError)


def as_click(
    exc: TrainerError | RecordingError | OSError, prefix: str = ""
) -> click.ClickException:
    """The click exception (message and exit status) for ``exc``."""
    return cliutil.as_click(exc, is_bad_input, prefix)


@contextmanager
def user_errors(prefix: str = "") -> Iterator[None]:
    """Trainer and recording errors (and OS errors) become one-line CLI errors."""
    with cliutil.cli_errors((TrainerError, RecordingError), is_bad_input, prefix):
        yield


class FiniteFloat(click.ParamType):
    """A float that is neither NaN nor infinite, optionally within [lo, hi] / > lo."""

    name = "float"

    def __init__(self, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False) -> None:
        self.lo, self.hi, self.lo_open = lo, hi, lo_open

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> float:
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.lo is not None and (x < self.lo or (self.lo_open and x == self.lo)):
            self.fail(f"{value} must be {'>' if self.lo_open else '>='} {self.lo:g}", param, ctx)
        if self.hi is not None and x > self.hi:
            self.fail(f"{value} must be <= {self.hi:g}", param, ctx)
        return x

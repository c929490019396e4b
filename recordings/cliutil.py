"""Shared bits of the three command-line tools (logging set-up, error reporting).

Every CLI ends on an error the same way: one line on stderr, no traceback, exit status
2 for bad input (a bad argument or file, a configuration that restarting will not mend)
and 1 for anything else that failed (e.g. disk full while writing). Each program says
which of its errors are bad input; :func:`cli_errors` does the rest.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Callable, Iterator

import click

EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


class BadInput(click.ClickException):
    """A message for bad input: exit status 2."""

    exit_code = EXIT_BAD_INPUT


def os_error_message(exc: OSError) -> str:
    """``PATH: reason`` (or the reason) of an OS error."""
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{exc.strerror or exc}"


def as_click(exc: BaseException, is_bad_input: Callable[[BaseException], bool],
             prefix: str = "") -> click.ClickException:
    """The click exception (message and exit status) for ``exc``."""
    if isinstance(exc, OSError) and not is_bad_input(exc):
        return click.ClickException(f"{prefix}{os_error_message(exc)}")
    cls = BadInput if is_bad_input(exc) else click.ClickException
    return cls(f"{prefix}{exc}")


@contextlib.contextmanager
def cli_errors(handled: tuple[type[BaseException], ...],
               is_bad_input: Callable[[BaseException], bool],
               prefix: str = "") -> Iterator[None]:
    """``handled`` errors and OS errors raised inside become one-line click errors (a
    click exception passes through); ``is_bad_input`` decides exit status 2 or 1."""
    caught: tuple[type[BaseException], ...] = (*handled, OSError)
    try:
        yield
    except click.ClickException:
        raise
    except caught as exc:
        raise as_click(exc, is_bad_input, prefix) from exc


def configure_logging(verbosity: int) -> None:
    """-v: INFO, -vv: DEBUG; default WARNING. Logs go to stderr (journald-friendly)."""
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        force=True,
    )


def verbose_option(func: click.decorators.FC) -> click.decorators.FC:
    """Add ``-v/--verbose`` (repeatable) that configures logging before the command."""

    def callback(ctx: click.Context, param: click.Parameter, value: int) -> int:
        configure_logging(value)
        return value

    return click.option(
        "-v",
        "--verbose",
        count=True,
        expose_value=False,
        is_eager=True,
        callback=callback,
        help="More log output (-v info, -vv debug), to stderr.",
    )(func)

"""Shared bits of the three command-line tools (logging set-up, error reporting)."""

from __future__ import annotations

import logging
import sys

import click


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

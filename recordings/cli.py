"""``nbv-rec``: inspect, verify and recover recordings."""

from __future__ import annotations

import click

from recordings.cliutil import verbose_option

__version__ = "0.1.0"


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="nbv-rec")
@verbose_option
def main() -> None:
    """Inspect topo-nbv recordings (MCAP with ROS 2 schemas)."""

"""``nbv-train``: the offline trainer.

Each stage (TUR, hashing, training, evaluation, prediction) is a module with a typed
config and a ``run(cfg)``; its click layer lives in a ``cli_*`` module registered here.
"""

from __future__ import annotations

import click

from recordings.cliutil import verbose_option
from trainer import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="nbv-train")
@verbose_option
def main() -> None:
    """Offline trainer of topo-nbv: ingests recordings, registers views (TUR), tabulates
    Betti numbers of every view and view pair, trains and evaluates the bandit policy,
    and predicts next best views.
    """


def _register() -> None:
    from trainer import cli_explore, cli_policy, cli_topology, cli_tur

    for module in (cli_tur, cli_topology, cli_policy, cli_explore):
        module.register(main)


_register()

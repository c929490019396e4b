"""``nbv-capture``: the capture daemon and its rig tools.

Subcommands live in one module per concept (motors, camera, capture) and register
themselves here.
"""

from __future__ import annotations

import click

from daemon import __version__
from recordings.cliutil import verbose_option


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="nbv-capture")
@verbose_option
def main() -> None:
    """Capture daemon of topo-nbv: moves the object with two Dynamixel servos, grabs
    RealSense D415 depth frames, and records every view to MCAP.

    Use --sim on any command that touches hardware to run against the emulated rig
    (a Protocol 2.0 motor emulator on a pseudo-terminal and a simulated D415).
    """


def _register() -> None:
    from daemon import cli_camera, cli_capture, cli_motors
    from daemon.serve.cli import serve_cmd

    for module in (cli_motors, cli_camera, cli_capture):
        module.register(main)
    main.add_command(serve_cmd)


_register()

if __name__ == "__main__":
    main()

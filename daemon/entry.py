"""``nbv-capture``'s entry point: refuses to start, naming the extra, when a module of
the ``daemon`` extra is missing (:func:`recordings.entry.require`: ``find_spec`` only, no
import), then runs :func:`daemon.cli.main`.

``REQUIRES`` is the one list of what the daemon needs beyond the base, the emulated rig
(``--sim``) included: requirement name as in ``pyproject.toml`` -> top-level module
(``tests/test_extras.py`` checks it against the ``daemon`` extra and the daemon's
imports).
"""

from __future__ import annotations

from collections.abc import Mapping

from recordings.entry import require

PROGRAM = "nbv-capture"
EXTRA = "daemon"
REQUIRES: Mapping[str, str] = {
    "pyserial": "serial",
    "dynamixel-sdk": "dynamixel_sdk",
    "pyrealsense2": "pyrealsense2",
    "scipy": "scipy",
    "open3d": "open3d",
    "trimesh": "trimesh",
    "networkx": "networkx",  # imported by trimesh (split, fill_holes), not by the daemon
    "manifold3d": "manifold3d",
    "pymeshfix": "pymeshfix",
    "foxglove-sdk": "foxglove",
}


def main() -> None:
    """``nbv-capture``."""
    require(PROGRAM, EXTRA, REQUIRES)
    from daemon.cli import main as cli

    cli()


if __name__ == "__main__":
    main()

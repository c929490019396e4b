"""``nbv-train``'s entry point: refuses to start, naming the extra, when a module of
the ``trainer`` extra is missing (:func:`recordings.entry.require`: ``find_spec`` only,
no import), then runs :func:`trainer.cli.main`.

``REQUIRES`` is the one list of what the trainer needs beyond the base: requirement
name as in ``pyproject.toml`` -> top-level module (``tests/test_extras.py`` checks it
against the ``trainer`` extra and the trainer's imports).
"""

from __future__ import annotations

from collections.abc import Mapping

from recordings.entry import require

PROGRAM = "nbv-train"
EXTRA = "trainer"
REQUIRES: Mapping[str, str] = {
    "scipy": "scipy",
    "open3d": "open3d",
    "torch": "torch",
    "numba": "numba",
    "scikit-learn": "sklearn",
    "dask": "distributed",  # dask[distributed]: the distributed package
}


def main() -> None:
    """``nbv-train``."""
    require(PROGRAM, EXTRA, REQUIRES)
    from trainer.cli import main as cli

    cli()


if __name__ == "__main__":
    main()

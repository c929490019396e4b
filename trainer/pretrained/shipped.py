"""The model file that ships with the package (``trainer/pretrained/default.npz``).

It is exported from a benchmark run (``nbv-train export-model``) and used by
``nbv-train predict`` when no ``--model`` is given. ``NBV_DEFAULT_MODEL`` (a path)
replaces it, e.g. to try another export without reinstalling.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from trainer.errors import DataError

SHIPPED_NAME = "default.npz"
ENV_VAR = "NBV_DEFAULT_MODEL"


def shipped_model_path() -> Path:
    """Where the shipped model is (whether or not the file exists)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    try:
        ref = resources.files("trainer.pretrained") / SHIPPED_NAME
        with resources.as_file(ref) as p:  # a plain file for an installed package
            return Path(p)
    except (ModuleNotFoundError, FileNotFoundError, TypeError):
        return Path(__file__).with_name(SHIPPED_NAME)


def require_shipped_model() -> Path:
    """The shipped model's path; :class:`DataError` saying so when there is none."""
    path = shipped_model_path()
    if not path.is_file():
        how = (f"${ENV_VAR} names {path}, which does not exist" if os.environ.get(ENV_VAR)
               else f"no shipped model at {path}")
        raise DataError(f"{how}: give --model FILE (a .pt from `nbv-train train` or a .npz "
                        "from `nbv-train export-model`), or export one with `nbv-train "
                        f"export-model BENCH/report/models/bundle.pkl -o {path}`")
    return path

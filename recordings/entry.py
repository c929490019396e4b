"""``nbv-rec``'s entry point, and the extra check every program's entry point runs first.

topo-nbv is one distribution with three programs; a machine installs the extra of the
program it runs (``pyproject.toml``: ``[daemon]`` for ``nbv-capture``, ``[trainer]`` for
``nbv-train``; the base is what this package, the recording format and ``nbv-rec``,
needs). An entry point looks up its program's modules with
:func:`importlib.util.find_spec` (which finds a module without importing it, so
``--help`` stays instant) and, when one is missing, says which extra to install and
exits 2 (bad input or configuration, the README's exit codes) instead of failing later
with an ``ImportError`` traceback. Then it runs the program's click group.

Each program's list is one constant of its entry module (``REQUIRES`` here, in
:mod:`daemon.entry` and :mod:`trainer.entry`): requirement name as in ``pyproject.toml``
-> top-level module. ``tests/test_extras.py`` checks the constants against
``pyproject.toml`` and against the imports of the code.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Mapping, Sequence

DISTRIBUTION = "topo-nbv"
EXIT_MISSING_EXTRA = 2  # bad input or configuration (README, exit codes)

# The base dependencies ([project].dependencies), which every install has.
REQUIRES: Mapping[str, str] = {
    "numpy": "numpy",
    "click": "click",
    "mcap": "mcap",
    "mcap-ros2-support": "mcap_ros2",
    "tqdm": "tqdm",
    "matplotlib": "matplotlib",
}

# nbv-rec commands that need more than the base: open3d writes the exported cloud. Both
# extras have it (nbv-rec runs on the rig computer and on the training machines).
COMMAND_REQUIRES: Mapping[str, Mapping[str, str]] = {"export": {"open3d": "open3d"}}
COMMAND_EXTRAS: tuple[str, ...] = ("daemon", "trainer")


def _found(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ValueError:  # imported already, without a __spec__ (e.g. a test's stand-in)
        return True
    except ImportError:
        return False


def missing(requires: Mapping[str, str]) -> list[str]:
    """The requirements of ``requires`` (name -> module) whose module is not found,
    each as ``name`` or ``name (module)`` when the import name differs."""
    return [name if name == module else f"{name} ({module})"
            for name, module in requires.items() if not _found(module)]


def missing_extra_message(program: str, extras: Sequence[str], gone: Sequence[str]) -> str:
    """``nbv-train needs the 'trainer' extra: pip install 'topo-nbv[trainer]' (missing:
    torch, numba)``; with more than one extra, any of them will do."""
    which = " or ".join(f"'{e}'" for e in extras)
    how = " or ".join(f"'{DISTRIBUTION}[{e}]'" for e in extras)
    noun = "extra" if len(extras) == 1 else "extras"
    return (f"{program} needs the {which} {noun}: pip install {how} "
            f"(missing: {', '.join(gone)})")


def require(program: str, extras: str | Sequence[str], requires: Mapping[str, str]) -> None:
    """Exit 2 with :func:`missing_extra_message` on stderr when a module of ``requires``
    is not installed; return quietly otherwise."""
    gone = missing(requires)
    if gone:
        names = (extras,) if isinstance(extras, str) else tuple(extras)
        print(missing_extra_message(program, names, gone), file=sys.stderr)
        raise SystemExit(EXIT_MISSING_EXTRA)


def _command(args: Sequence[str]) -> str | None:
    """The subcommand of an ``nbv-rec`` command line (its group options take no value),
    or None for ``--help``/``--version`` or no command."""
    for arg in args:
        if arg in ("-h", "--help", "--version"):
            return None
        if not arg.startswith("-"):
            return None if {"-h", "--help"} & set(args) else arg
    return None


def main() -> None:
    """``nbv-rec``: check what the command needs, then run :func:`recordings.cli.main`."""
    command = _command(sys.argv[1:])
    needs = COMMAND_REQUIRES.get(command) if command is not None else None
    if needs is not None:
        require(f"nbv-rec {command}", COMMAND_EXTRAS, needs)
    from recordings.cli import main as cli

    cli()


if __name__ == "__main__":
    main()

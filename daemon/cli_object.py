"""What ``nbv-capture run`` and ``snapshot`` put on the rig: the object options shared
by both commands (``--object``, ``--mesh``, ``--mesh-units``, ``--fit``, ``--mounting``),
the name-derived seed, and the mounted object of ``--sim``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from daemon.sim.mounting import MountedObject

MESH_UNITS = ("mm", "cm", "m", "in")  # = daemon.sim.user_mesh.UNITS_M (a test checks)
MOUNTINGS = ("random", "canonical")

SEED_HELP = ("Default: derived from the object name (the first 4 bytes of SHA-256 of the "
             "name, below 2**31), so every object has its own; an explicit value wins.")


def object_source_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--mesh``, ``--mesh-units``, ``--fit`` and ``--mounting``."""
    options = [
        click.option("--mesh", "mesh_path", type=click.Path(exists=True, dir_okay=False,
                     path_type=Path), default=None, metavar="FILE",
                     help="--sim: put this mesh (.stl, .ply, .obj, ...) on the rig instead "
                          "of a catalogue object; needs --mesh-units. The object name "
                          "defaults to the file stem (--object overrides)."),
        click.option("--mesh-units", type=click.Choice(MESH_UNITS), default=None,
                     help="Units of the --mesh file's coordinates (required with --mesh)."),
        click.option("--fit", is_flag=True,
                     help="--mesh: scale a mesh that does not fit the working volume (the "
                          "ball inside the camera's crop cube) down until it does."),
        click.option("--mounting", type=click.Choice(MOUNTINGS), default=None,
                     help="--sim: how the object is fixed to the rod: 'random' (default) "
                          "turns it by a uniformly random rotation derived from its name "
                          "(re-centred on its bounding box); 'canonical' keeps the "
                          "catalogue orientation."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def resolve_seed(seed: int | None, object_name: str) -> tuple[int, str]:
    """(seed, ``object_seed_source``): the explicit seed, else the one of the name."""
    from daemon.seeds import capture_seed

    if seed is not None:
        return seed, "explicit"
    return capture_seed(object_name), "name"


@dataclass(frozen=True)
class ObjectChoice:
    """The object options after validation (before anything is loaded)."""

    name: str
    mesh_path: Path | None
    mesh_units: str | None
    fit: bool
    mounting: str  # random | canonical


def check_sim_only(mesh_path: Path | None, mesh_units: str | None, fit: bool,
                   mounting: str | None) -> None:
    """The object options that only the simulated rig knows."""
    for given, opt in ((mesh_path, "--mesh"), (mesh_units, "--mesh-units"),
                       (fit or None, "--fit"), (mounting, "--mounting")):
        if given is not None:
            raise click.UsageError(f"{opt} needs --sim (a real rig has the real object on "
                                   "it, fixed as it is)")


def choose_object(object_name: str | None, mesh_path: Path | None, mesh_units: str | None,
                  fit: bool, mounting: str | None, *, sim: bool) -> ObjectChoice:
    """Check the combination of the object options (click errors naming the option)."""
    from recordings.layout import is_valid_name

    if not sim:
        check_sim_only(mesh_path, mesh_units, fit, mounting)
    if mesh_path is None:
        if mesh_units is not None or fit:
            raise click.UsageError("--mesh-units and --fit go with --mesh FILE")
        if object_name is None:
            raise click.UsageError("give --object NAME (with --sim a catalogue object, see "
                                   "`nbv-capture objects`) or --sim --mesh FILE")
        name = object_name
    else:
        if mesh_units is None:
            raise click.UsageError(f"--mesh needs --mesh-units ({'|'.join(MESH_UNITS)}): "
                                   "mesh files carry no units")
        name = object_name if object_name is not None else mesh_path.stem
    if not is_valid_name(name):
        hint = " (pass --object NAME)" if object_name is None else ""
        raise click.BadParameter(f"{name!r} is not usable as a directory name (letters, "
                                 f"digits, '.', '_', '-'){hint}", param_hint="--object")
    if mesh_path is not None:
        from daemon.sim.catalogue import object_names

        if name in object_names():
            raise click.BadParameter(f"{name!r} is a catalogue object; name your mesh "
                                     "otherwise", param_hint="--object")
    return ObjectChoice(name, mesh_path, mesh_units, fit, mounting or "random")


def mount_object(choice: ObjectChoice, crop_half_extent_m: float) -> MountedObject:
    """The mounted object of ``--sim`` (raises ConfigError: unknown object, unreadable
    mesh, does not fit the working volume)."""
    from daemon.sim.mounting import MountingMode, mount_catalogue_object, mount_user_mesh

    mode = MountingMode(choice.mounting)
    if choice.mesh_path is not None:
        assert choice.mesh_units is not None
        return mount_user_mesh(choice.mesh_path, choice.mesh_units, choice.name, mode,
                               crop_half_extent_m=crop_half_extent_m, fit=choice.fit)
    obj = mount_catalogue_object(choice.name, mode)
    obj.check_fits(crop_half_extent_m)
    return obj

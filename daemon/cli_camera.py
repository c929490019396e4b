"""``nbv-capture`` subcommands: camera (``objects``, ``snapshot``)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from daemon.cli_object import (
    SEED_HELP,
    check_sim_only,
    choose_object,
    mount_object,
    object_source_options,
    resolve_seed,
)
from daemon.errors import DaemonError
from daemon.seeds import SEED_LIMIT


def register(group: click.Group) -> None:
    """Add this module's commands to ``group``."""
    group.add_command(objects_cmd)
    group.add_command(snapshot_cmd)


@click.command("objects")
@click.option("--json", "as_json", is_flag=True, help="Print JSON (for scripts).")
def objects_cmd(as_json: bool) -> None:
    """List the simulated rig's object catalogue: name, shape family, description."""
    from daemon.seeds import capture_seed
    from daemon.sim.catalogue import catalogue, families

    specs = catalogue()
    if as_json:
        click.echo(json.dumps([{"name": s.name, "family": s.family,
                                "description": s.description, "seed": capture_seed(s.name),
                                "held_out": s.held_out} for s in specs], indent=2))
        return
    width = max(len(s.name) for s in specs)
    fam_width = max(len(s.family) for s in specs)
    for s in specs:
        click.echo(f"{s.name:<{width}}  {s.family:<{fam_width}}  {s.description}")
    click.echo(f"{len(specs)} objects in {len(families())} families")


def _pose_ticks(value: int | None, lo: int, hi: int, option: str) -> int:
    """``value`` (default 2048, else the middle of the range) within ``lo..hi``."""
    if value is None:
        return 2048 if lo <= 2048 <= hi else (lo + hi) // 2
    if not lo <= value <= hi:
        raise click.BadParameter(f"{value} is outside the configured limits {lo}..{hi} "
                                 "(motor config)", param_hint=option)
    return value


@click.command("snapshot")
@click.option("--sim", is_flag=True,
              help="Use the simulated D415 and rig (otherwise the real camera; there is "
                   "never a silent fallback).")
@click.option("--object", "object_name", metavar="NAME",
              help="Catalogue object to render (--sim; see `nbv-capture objects`) or the "
                   "name of the --mesh; with the real camera only a label in the PLY header.")
@object_source_options
@click.option("--yaw", type=int, default=None, metavar="TICKS",
              help="Yaw encoder ticks within the configured limits (--sim; default 2048).")
@click.option("--pitch", type=int, default=None, metavar="TICKS",
              help="Pitch encoder ticks within the configured limits (--sim; default 2048).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="Cloud to write (.ply, camera frame, metres).")
@click.option("--preview", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="PNG preview of the depth frame (default: OUTPUT with .png).")
@click.option("--config", "config_path", type=click.Path(exists=True, dir_okay=False,
              path_type=Path), default=None, help="Camera TOML (default: shipped d415.toml).")
@click.option("--motor-config", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, envvar="NBV_CAPTURE_MOTOR_CONFIG", show_envvar=True,
              help="Motor rig TOML: motor IDs and position limits of the geometry "
                   "(default: the shipped firmware_config/motors/rig.toml).")
@click.option("--seed", type=click.IntRange(min=0, max=SEED_LIMIT - 1), default=None,
              help=f"Seed of the simulated noise and pose error. {SEED_HELP}")
@click.option("--serial", default=None, help="Real camera serial number (default: first).")
@click.option("--playback", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Play a recorded .db3 file through the real camera driver.")
def snapshot_cmd(  # noqa: PLR0917 - one parameter per click option
        sim: bool, object_name: str | None, mesh_path: Path | None, mesh_units: str | None,
        fit: bool, mounting: str | None, yaw: int | None, pitch: int | None, output: Path,
        preview: Path | None, config_path: Path | None, motor_config: Path | None,
        seed: int | None, serial: str | None, playback: Path | None) -> None:
    """Grab one depth frame and write its cropped cloud (PLY) and a depth preview (PNG).

    With --sim the object is mounted as by `nbv-capture run --sim` (--mounting).

    \b
    Simulated:  nbv-capture snapshot --sim --object bunny --yaw 1024 --pitch 2300 -o c.ply
    Own mesh:   nbv-capture snapshot --sim --mesh part.obj --mesh-units mm -o c.ply
    Real D415:  nbv-capture snapshot -o c.ply   (the rig is not moved)
    """
    from daemon.camera.config import load_camera_config
    from daemon.camera.driver import CameraDriver
    from daemon.camera.export import write_depth_png, write_ply
    from daemon.motors.config import load_rig_config
    from daemon.rig import geometry_from_motor_config

    choice = None
    if sim:
        if object_name is None and mesh_path is None:
            raise click.UsageError("--sim needs --object NAME (see `nbv-capture objects`) "
                                   "or --mesh FILE")
        choice = choose_object(object_name, mesh_path, mesh_units, fit, mounting, sim=True)
        object_name = choice.name
        if serial is not None or playback is not None:
            raise click.UsageError("--serial and --playback are for the real camera, not --sim")
    else:
        check_sim_only(mesh_path, mesh_units, fit, mounting)
    if not sim and (yaw is not None or pitch is not None):
        raise click.UsageError("--yaw/--pitch need --sim: the real camera does not move the "
                               "rig (use the motor commands first)")
    if output.suffix.lower() != ".ply":
        raise click.BadParameter(f"{output} must end in .ply", param_hint="-o/--output")
    preview = preview or output.with_suffix(".png")
    camera: CameraDriver
    mounted = None
    try:
        rig = geometry_from_motor_config(load_rig_config(motor_config))
        yaw_t = _pose_ticks(yaw, rig.yaw.min_ticks, rig.yaw.max_ticks, "--yaw")
        pitch_t = _pose_ticks(pitch, rig.pitch.min_ticks, rig.pitch.max_ticks, "--pitch")
        config = load_camera_config(config_path)
        if sim:
            from daemon.sim.camera import SimCamera

            assert choice is not None
            mounted = mount_object(choice, config.crop_half_extent(rig.crop_half_extent_m))
            if mounted.note:
                click.echo(f"note: {mounted.note}", err=True)
            seed, _ = resolve_seed(seed, choice.name)
            camera = SimCamera(config, rig, choice.name, lambda: (yaw_t, pitch_t),
                               seed=seed, mesh=mounted.mesh)
            source = f"simulated D415, object {object_name}, yaw {yaw_t}, pitch {pitch_t}"
        else:
            from daemon.camera.realsense import RealSenseCamera

            camera = RealSenseCamera(config, rig, serial, playback_file=playback)
            source = f"recorded file {playback}" if playback else "RealSense D415"
        with camera:
            frame = camera.capture()
            source = source if sim else f"{source} {camera.serial}"
    except DaemonError as exc:
        raise click.ClickException(str(exc)) from exc
    half = config.crop_half_extent(rig.crop_half_extent_m)
    centre = tuple(float(c) for c in rig.object_centre_camera_m().round(4))
    comments = {"source": source, "frame": "camera optical (x right, y down, z forward), m",
                "crop": f"+-{half:g} m around the object centre {centre}"}
    if mounted is not None:
        comments.update(object=str(object_name), yaw_ticks=str(yaw_t), pitch_ticks=str(pitch_t),
                        seed=str(seed), object_family=mounted.family,
                        object_source=mounted.source, object_mounting=mounted.mounting.to_json())
    elif object_name:
        comments["object"] = object_name  # a label only: the real camera sees what is there
    write_ply(output, frame.points_m, comments)
    write_depth_png(preview, frame.depth, frame.intrinsics.depth_scale_m, title=source)
    click.echo(f"wrote {output} ({len(frame.points_m):,} points, camera frame, cropped "
               f"+-{half:g} m) and {preview} ({frame.intrinsics.width}x"
               f"{frame.intrinsics.height} depth)")

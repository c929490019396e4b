"""``nbv-train explore``: the closed next-best-view loop on a rig server.

Exit codes: 0 the episode ended (views taken, no more improvement, every bucket taken);
1 a fault stopped it (rig server gone, failed move or capture: every step is kept,
``--resume`` continues); 2 bad input; 130 interrupted (resumable).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from trainer.explore.config import POLICY_NAMES, ExploreConfig

_DEFAULTS = ExploreConfig(out=Path(), rig_url="unix:///x", policy="random")


class _BadInput(click.ClickException):
    exit_code = 2


def register(group: click.Group) -> None:
    group.add_command(explore_cmd)


def _ticks_pair(text: str | None, option: str) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{text!r} is not YAW,PITCH in ticks", param_hint=option) \
            from None
    return a, b


@click.command("explore")
@click.option("--rig", "rig_url", default=None, metavar="URL", envvar="NBV_RIG", show_envvar=True,
              help="The rig server: unix:///run/nbv-capture/rig.sock or tcp://HOST:PORT.")
@click.option("--sim", is_flag=True, help="Start an emulated rig server (nbv-capture serve "
              "--sim) for --object and record into OUT/recordings.")
@click.option("--object", "object_name", default=None, metavar="NAME",
              help="--sim: the catalogue object on the emulated rig.")
@click.option("--model", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Model file: a .pt checkpoint (nbv-train train) or a .npz "
              "tree model (nbv-train export-model); the default policy.")
@click.option("--policy", type=click.Choice(POLICY_NAMES), default=None,
              help="model (default with --model; without --model: the model shipped with "
                   "the package), or a baseline: random, new-surface, fixed.")
@click.option("--views", type=click.IntRange(1, 10_000), default=_DEFAULTS.views,
              show_default=True, help="Stop after this many views.")
@click.option("--patience", type=click.IntRange(min=1), default=_DEFAULTS.patience,
              show_default=True, help="Stop after this many steps without V or the point "
              "count improving.")
@click.option("-o", "--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Episode directory (steps, union.ply, summary.md).")
@click.option("--resume", is_flag=True, help="Continue the episode in OUT.")
@click.option("--episode-id", default=None, help="Episode id (default: a new sortable id).")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=_DEFAULTS.seed,
              show_default=True, help="Seed of the random and new-surface baselines.")
@click.option("--start", default=None, metavar="YAW,PITCH",
              help="First view's pose in ticks (default: the bucket at the axes' zero).")
@click.option("--voxel", "voxel_m", type=float, default=None,
              help="Voxel filter of the union in metres (default: the model's, else 0.0005).")
@click.option("--grid", default=None, metavar="NYAW,NPITCH",
              help="Action grid without a model (default 20,10).")
@click.option("--no-icp", is_flag=True, help="Kinematic registration only.")
@click.option("--token-file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Token for a tcp:// server.")
@click.option("--sim-arg", "sim_args", multiple=True, metavar="ARG",
              help="--sim: one more argument for nbv-capture serve (repeatable), e.g. "
                   "--sim-arg=--camera-config=firmware_config/camera/d415-848x480.toml.")
def explore_cmd(  # noqa: PLR0917 - one parameter per click option
    rig_url: str | None, sim: bool, object_name: str | None, model: Path | None,
    policy: str | None, views: int, patience: int, out: Path, resume: bool,
    episode_id: str | None, seed: int, start: str | None, voxel_m: float | None,
    grid: str | None, no_icp: bool, token_file: Path | None, sim_args: tuple[str, ...],
) -> None:
    """Explore an object on the rig: capture, register (TUR), Betti numbers and V of the
    union, predict the next view (masking views taken), move, capture again; until
    --views or --patience. One line per step; writes union.ply, summary.md and
    progress.png into OUT; the captures are recorded by the server under the episode id.

    \b
    nbv-train explore --rig unix:///run/nbv-capture/rig.sock --model model.pt --views 6 -o ep/
    nbv-train explore --sim --object perforated_cube --policy model --views 4 -o ep/
    nbv-train explore --sim --object perforated_cube --policy fixed --views 4 -o ep/
    nbv-train explore --sim --object perforated_cube --policy fixed --views 4 -o ep/ --resume
    """
    from trainer.errors import ConfigError, TrainerError
    from trainer.explore.loop import ExploreError, run

    if sim and rig_url:
        from click.core import ParameterSource

        source = click.get_current_context().get_parameter_source("rig_url")
        if source is not ParameterSource.ENVIRONMENT:
            raise click.UsageError("--sim starts its own rig server; drop --rig")
        rig_url = None  # $NBV_RIG names the real rig; --sim does without it
    if sim and not object_name:
        raise click.UsageError("--sim needs --object NAME")
    if object_name and not sim:
        raise click.UsageError("--object goes with --sim (a real rig has its object on it)")
    if not sim and not rig_url:
        raise click.UsageError("give --rig URL (the server of nbv-capture serve) or --sim")
    chosen = policy or ("model" if model is not None else None)
    if chosen is None:
        raise click.UsageError("give --model FILE or --policy random|new-surface|fixed")
    if chosen != "model" and model is not None:
        raise click.UsageError(f"--model is not used by --policy {chosen}")
    if chosen == "model" and model is None:
        from trainer.errors import DataError
        from trainer.pretrained.format import read_model
        from trainer.pretrained.shipped import require_shipped_model

        try:
            model = require_shipped_model()
            summary = read_model(model).metadata.summary()
        except DataError as exc:
            raise _BadInput(str(exc)) from exc
        click.echo(f"no --model: using the shipped model {model} ({summary})", err=True)
    start_ticks = _ticks_pair(start, "--start")
    grid_pair = _ticks_pair(grid, "--grid")
    token = None
    if token_file is not None:
        try:
            token = token_file.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise click.BadParameter(f"cannot read {token_file}: {exc}",
                                     param_hint="--token-file") from exc
    try:
        cfg = ExploreConfig(
            out=out, rig_url=rig_url, sim_object=object_name if sim else None, model=model,
            policy=chosen, views=views, patience=patience, seed=seed, resume=resume,
            episode_id=episode_id,
            start_yaw_ticks=start_ticks[0] if start_ticks else None,
            start_pitch_ticks=start_ticks[1] if start_ticks else None,
            voxel_m=voxel_m, grid=grid_pair, icp=not no_icp, token=token,
            sim_args=sim_args, echo=lambda text: click.echo(text, err=True))
        run(cfg)
    except ConfigError as exc:
        raise _BadInput(str(exc)) from exc
    except ExploreError as exc:
        raise click.ClickException(str(exc)) from exc
    except KeyboardInterrupt:
        click.echo("interrupted; every step so far is kept (continue with --resume)", err=True)
        sys.exit(130)
    except TrainerError as exc:
        raise click.ClickException(str(exc)) from exc

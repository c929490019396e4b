"""``nbv-train`` subcommands: policy (``train``, ``eval``, ``predict``) and model files
(``info``, ``export-model``).

A thin click layer over :mod:`trainer.policy.train`, :mod:`trainer.policy.evaluate`,
:mod:`trainer.policy.predict` and :mod:`trainer.pretrained`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from trainer.cli_errors import FiniteFloat, user_errors

_T = TypeVar("_T")


_user_errors = user_errors  # trainer/recording errors: one line, exit 2 for bad input

MAX_COUNT = 10**7  # cycles, batches: more would run for months
SEED = click.IntRange(0, 2**63 - 1)  # what torch.manual_seed takes


def _config_default(config: str, path: str) -> Any:
    """The default of ``TrainConfig``'s or ``EvalConfig``'s field ``path`` (``a.b`` for
    nested configs), read from the dataclass itself."""
    from trainer.policy import config as module

    obj: Any = getattr(module, config)
    for part in path.split("."):
        f = {x.name: x for x in dataclasses.fields(obj)}[part]
        if f.default is not dataclasses.MISSING:
            obj = f.default
        elif f.default_factory is not dataclasses.MISSING:
            obj = f.default_factory()
        else:  # pragma: no cover - only fields with defaults are named
            raise KeyError(path)
    return obj


def _show(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, tuple):
        return ",".join(map(str, value)) if value else "all"
    return f"{value:g}" if isinstance(value, float) else str(value)


class ConfigOption(click.Option):
    """An option whose default is a field of the stage's config dataclass: the command
    passes None on (the config keeps its own default) and ``--help`` shows that default,
    read from the dataclass when the help is printed, so each default is written once."""

    def __init__(self, *args: Any, config: str, field: str, **kwargs: Any) -> None:
        self.config_field = (config, field)
        super().__init__(*args, **kwargs)

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        rec = super().get_help_record(ctx)
        if rec is None:
            return None
        names, text = rec
        return names, f"{text} [default: {_show(_config_default(*self.config_field))}]"


def _train(field: str) -> dict[str, Any]:
    return {"cls": ConfigOption, "config": "TrainConfig", "field": field, "default": None}


def _eval(field: str) -> dict[str, Any]:
    return {"cls": ConfigOption, "config": "EvalConfig", "field": field, "default": None}


def _csv(value: str | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    return tuple(v.strip() for v in value.split(",") if v.strip())


def _apply(obj: _T, overrides: dict[str, Any]) -> _T:
    """Replace fields of a (nested) frozen dataclass; keys like ``network.dropout``."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if value is None:
            continue
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            top[head] = value
    for head, sub in nested.items():
        top[head] = _apply(getattr(obj, head), sub)
    return dataclasses.replace(obj, **top) if top else obj  # type: ignore[type-var]


# ------------------------------------------------------------------------------ train
def _train_options(f: Callable[..., Any]) -> Callable[..., Any]:
    opts = [
        click.option("--db", type=click.Path(path_type=Path), default=None,
                     help="Betti hash table (SQLite from `nbv-train hash`, or a synthetic "
                          ".npz). Required unless --resume."),
        click.option("-o", "--out", type=click.Path(path_type=Path), required=True,
                     help="Checkpoint file to write (or to continue with --resume)."),
        click.option("--mode", type=click.Choice(["paper", "online"]),
                     help="paper: the paper's protocol, trained on the rewards of all "
                          "actions. online: a true bandit, only the reward of "
                          "the action taken, epsilon-greedy.", **_train("mode")),
        click.option("--cycles", type=click.IntRange(1, MAX_COUNT),
                     help="Train/test cycles.", **_train("cycles")),
        click.option("--train-batches", type=click.IntRange(1, MAX_COUNT),
                     help="Training batches per cycle.", **_train("train_batches")),
        click.option("--test-batches", type=click.IntRange(1, MAX_COUNT),
                     help="Test batches per cycle, epsilon = 0.", **_train("test_batches")),
        click.option("--batch-size", type=click.IntRange(1, MAX_COUNT),
                     help="States per batch.", **_train("batch_size")),
        click.option("--lr", "learning_rate", type=FiniteFloat(),
                     help="Adam learning rate.", **_train("learning_rate")),
        click.option("--weight-decay", type=FiniteFloat(),
                     help="L2 regularisation (Adam weight decay).", **_train("weight_decay")),
        click.option("--hidden", type=str,
                     help="Hidden layer sizes, comma-separated.",
                     **_train("network.hidden_sizes")),
        click.option("--dropout", type=FiniteFloat(), help="Dropout rate.",
                     **_train("network.dropout")),
        click.option("--alpha", type=FiniteFloat(),
                     help="Weight of beta1 against beta0 in the value V.", **_train("alpha")),
        click.option("--seed", type=SEED, help="Seed of every RNG.", **_train("seed")),
        click.option("--threads", "num_threads", type=click.IntRange(1, 1024),
                     help="torch CPU threads (1 is the fastest for this small network).",
                     **_train("num_threads")),
        click.option("--objects", type=str, default=None,
                     help="Comma-separated objects to train on [all but held-out]."),
        click.option("--heldout-objects", type=str, default=None,
                     help="Comma-separated objects kept out of training (evaluated as "
                          "held-out objects)."),
        click.option("--heldout-view-fraction", type=FiniteFloat(),
                     help="Fraction of each training object's initial views held out.",
                     **_train("split.heldout_view_fraction")),
        click.option("--test-on", type=click.Choice(["heldout_views", "train"]),
                     help="States of the per-cycle test batches.", **_train("test_on")),
        click.option("--epsilon-start", type=FiniteFloat(),
                     help="Online mode: initial epsilon.", **_train("epsilon.start")),
        click.option("--epsilon-end", type=FiniteFloat(),
                     help="Online mode: final epsilon.", **_train("epsilon.end")),
        click.option("--epsilon-decay-fraction", type=FiniteFloat(),
                     help="Online mode: share of all training batches over which epsilon "
                          "decays.", **_train("epsilon.decay_fraction")),
        click.option("--epsilon-schedule", type=click.Choice(["linear", "exponential"]),
                     help="Online mode: shape of the decay.", **_train("epsilon.kind")),
        click.option("--allow-same-view/--no-same-view",
                     help="Whether the initial bucket itself may be chosen.",
                     **_train("allow_same_view")),
        click.option("--checkpoint-every", type=click.IntRange(1, MAX_COUNT),
                     help="Save the checkpoint every N cycles.", **_train("checkpoint_every")),
        click.option("--resume", is_flag=True,
                     help="Continue the run saved in --out with its configuration; "
                          "--cycles may extend it (online mode: the epsilon schedule then "
                          "spans the new total)."),
        click.option("--overwrite", is_flag=True, help="Replace an existing --out."),
        click.option("-q", "--quiet", is_flag=True, help="No progress bar."),
    ]
    for opt in reversed(opts):
        f = opt(f)
    return f


@click.command("train")
@_train_options
def train_cmd(**kw: Any) -> None:
    """Train the bandit policy on the Betti hash table.

    Example: nbv-train train --db betti.sqlite -o model.pt --heldout-objects mug
    """
    from trainer.policy.checkpoint import Checkpoint
    from trainer.policy.config import TrainConfig
    from trainer.policy.train import run

    out: Path = kw["out"]
    with _user_errors():
        hidden = _csv(kw["hidden"])
        if hidden is not None and not all(h.isdigit() for h in hidden):
            raise click.BadParameter(f"expected comma-separated layer sizes, got "
                                     f"{kw['hidden']!r}", param_hint="--hidden")
        overrides: dict[str, Any] = {
            "db": kw["db"],
            "mode": kw["mode"],
            "cycles": kw["cycles"],
            "train_batches": kw["train_batches"],
            "test_batches": kw["test_batches"],
            "batch_size": kw["batch_size"],
            "learning_rate": kw["learning_rate"],
            "weight_decay": kw["weight_decay"],
            "alpha": kw["alpha"],
            "seed": kw["seed"],
            "num_threads": kw["num_threads"],
            "objects": _csv(kw["objects"]),
            "test_on": kw["test_on"],
            "allow_same_view": kw["allow_same_view"],
            "checkpoint_every": kw["checkpoint_every"],
            "network.hidden_sizes": None if hidden is None else tuple(int(h) for h in hidden),
            "network.dropout": kw["dropout"],
            "split.heldout_objects": _csv(kw["heldout_objects"]),
            "split.heldout_view_fraction": kw["heldout_view_fraction"],
            "epsilon.start": kw["epsilon_start"],
            "epsilon.end": kw["epsilon_end"],
            "epsilon.decay_fraction": kw["epsilon_decay_fraction"],
            "epsilon.kind": kw["epsilon_schedule"],
        }
        if kw["resume"]:
            base = Checkpoint.load(out).config
            if kw["db"] is not None:
                overrides["db"] = kw["db"]
        else:
            if kw["db"] is None:
                raise click.UsageError("--db is required (unless --resume)")
            base = TrainConfig(db=kw["db"], out=out)
        cfg = _apply(base, overrides)
        cfg = dataclasses.replace(
            cfg, out=out, resume=kw["resume"], overwrite=kw["overwrite"],
            show_progress=not kw["quiet"],
        )
        res = run(cfg)
    last = res.history[-1] if res.history else None
    click.echo(f"checkpoint: {res.checkpoint} ({res.mode} mode, {res.cycles_done} cycles, "
               f"{res.seconds:.1f} s)")
    click.echo(f"training objects: {', '.join(res.training_objects)}; "
               f"{res.n_train_states} training states; test on {res.n_test_states} "
               f"{res.test_states_source} states")
    if last is not None:
        click.echo(
            f"last cycle: loss {last.train_loss:.4f}, test reward {last.test_reward:.3f} "
            f"(oracle {last.test_oracle_reward:.3f}, random {last.test_random_reward:.3f})"
        )


# ------------------------------------------------------------------------------ eval
@click.command("eval")
@click.option("--model", type=click.Path(path_type=Path), required=True,
              help="Checkpoint from `nbv-train train`.")
@click.option("--db", type=click.Path(path_type=Path), default=None,
              help="Tables to evaluate on [the ones the model was trained on]; objects the "
                   "model was not trained on are the held-out-object split.")
@click.option("--view-store", type=click.Path(path_type=Path), default=None,
              help="TUR view store: enables the new-surface baseline and coverage gain.")
@click.option("-o", "--out", type=click.Path(path_type=Path), default=None,
              help="Directory for report.md, metrics.json and the plots.")
@click.option("--splits", type=str,
              help="Comma-separated, of train, heldout_views, heldout_objects.",
              **_eval("splits"))
@click.option("--baselines", type=str,
              help="Comma-separated, of random, best_fixed, offset, new_surface.",
              **_eval("baselines"))
@click.option("--offset-yaw-deg", type=FiniteFloat(),
              help="Offset baseline: yaw offset from the initial view.",
              **_eval("offset_yaw_deg"))
@click.option("--offset-pitch-deg", type=FiniteFloat(),
              help="Offset baseline: pitch offset from the initial view.",
              **_eval("offset_pitch_deg"))
@click.option("--new-surface-distance", "new_surface_distance_m", type=FiniteFloat(),
              help="New-surface baseline: a point is new farther than this, m.",
              **_eval("new_surface_distance_m"))
@click.option("--coverage-voxel", "coverage_voxel_m", type=FiniteFloat(),
              help="Coverage gain: voxel size of the surface, m.", **_eval("coverage_voxel_m"))
@click.option("--top-k", type=click.IntRange(min=1),
              help="k of the top-k hit rate.", **_eval("top_k"))
@click.option("--max-states", "max_states_per_split", type=click.IntRange(min=1), default=None,
              help="Evaluate at most this many (seeded) states per split [all].")
@click.option("--heatmaps", "n_heatmaps", type=click.IntRange(0, 1000),
              help="Heatmaps of sample states in the report.", **_eval("n_heatmaps"))
@click.option("--seed", type=SEED, help="Seed (random baseline, samples).", **_eval("seed"))
@click.option("--json", "as_json", is_flag=True, help="Print metrics as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def eval_cmd(model: Path, as_json: bool, quiet: bool, **kw: Any) -> None:
    """Evaluate a policy against baselines; with -o, write the Markdown report and plots.

    Example: nbv-train eval --model model.pt --view-store views/ -o report/
    """
    from trainer.policy.evaluate import EvalConfig, run
    from trainer.policy.metrics import fmt

    with _user_errors():
        kw["splits"] = _csv(kw["splits"])
        kw["baselines"] = _csv(kw["baselines"])
        kw["out_dir"] = kw.pop("out")
        cfg = _apply(EvalConfig(model=model, show_progress=not quiet), kw)
        report = run(cfg)
    if as_json:
        click.echo(report.to_json())
        return
    width = max((len(m.method) for s in report.splits for m in s.methods), default=10)
    for s in report.splits:
        click.echo(f"{s.name} ({s.n_states} states of {', '.join(s.objects)}):")
        for m in s.methods:
            click.echo(
                f"  {m.method:<{width}} reward {m.mean_reward:9.3f}  regret {m.regret:8.3f}  "
                f"score {fmt(m.normalised_score):>6}  top-1 {m.top1_hit_rate:.2f}  "
                f"top-{m.top_k} {m.topk_hit_rate:.2f}  angle {m.angular_difference_mean_deg:5.1f}"
                f" +- {m.angular_difference_std_deg:4.1f}"
            )
    for n in report.notes:
        click.echo(f"note: {n}")
    if cfg.out_dir is not None:
        click.echo(f"report: {cfg.out_dir / 'report.md'}")


# ------------------------------------------------------------------------------ predict
MODEL_HELP = ("Model file: a .npz from `nbv-train export-model` (the benchmark's default "
              "policy) or a .pt checkpoint from `nbv-train train` (the paper's network). "
              "Default: the model shipped with the package (trainer/pretrained/default.npz).")


def _load_predictor(model: Path | None) -> tuple[Any, str]:
    """(predictor, what to tell the user) for ``--model`` (None: the shipped model)."""
    from trainer.pretrained.info import is_portable

    if model is None:
        from trainer.pretrained.predictor import TreePredictor
        from trainer.pretrained.shipped import require_shipped_model

        path = require_shipped_model()
        p = TreePredictor.load(path)
        return p, (f"no --model: using the shipped model {path} "
                   f"({p.model.metadata.summary()})")
    if is_portable(model):
        from trainer.pretrained.predictor import TreePredictor

        p = TreePredictor.load(model)
        return p, f"model {model} ({p.model.metadata.summary()})"
    from trainer.policy.predict import NbvPredictor

    return NbvPredictor.load(model), ""


@click.command("predict")
@click.option("--model", type=click.Path(path_type=Path), default=None, help=MODEL_HELP)
@click.option("--cloud", type=click.Path(path_type=Path), default=None,
              help="Initial view (.ply, .pcd or .npy, metres; its frame: --frame).")
@click.option("--yaw", "yaw_ticks", type=FiniteFloat(), default=None,
              help="Yaw of the initial view, motor ticks (with --cloud).")
@click.option("--pitch", "pitch_ticks", type=FiniteFloat(), default=None,
              help="Pitch of the initial view, motor ticks (with --cloud).")
@click.option("--recording", type=click.Path(path_type=Path), default=None,
              help="Take the initial view from this recording instead (a session "
                   "directory or one segment file).")
@click.option("--capture", "capture_index", type=click.IntRange(min=0), default=None,
              help="Capture index in --recording.")
@click.option("--frame", type=click.Choice(["camera", "object"]), default="camera",
              show_default=True,
              help="Frame of --cloud: as captured (camera) or already in the object frame.")
@click.option("--top-k", type=click.IntRange(min=1), default=5, show_default=True,
              help="How many ranked views to show.")
@click.option("--explain", is_flag=True,
              help="Also print what the model is (as `nbv-train info`), to stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print the prediction as JSON.")
def predict_cmd(*, model: Path | None, cloud: Path | None, yaw_ticks: float | None,
                pitch_ticks: float | None, recording: Path | None, capture_index: int | None,
                frame: str, top_k: int, explain: bool, as_json: bool) -> None:
    """Predict the next best view of an initial view.

    Prints the next best view as bucket, angles and motor ticks, with the top-k
    alternatives and their values: predicted rewards for the paper network, scores
    (higher is better; only their order means something) for a tree model. Without
    --model, the shipped tree model is used (said on stderr).

    \b
    Examples:
      nbv-train predict --cloud view.ply --yaw 2048 --pitch 1800
      nbv-train predict --model model.pt --cloud view.ply --yaw 2048 --pitch 1800
      nbv-train predict --model model.pt --recording recordings/mug/SESSION --capture 12
    """
    import numpy as np

    from trainer.cloudio import read_cloud
    from trainer.policy.predict import read_capture

    if (cloud is None) == (recording is None):
        raise click.UsageError("give either --cloud (with --yaw and --pitch) or --recording "
                               "(with --capture)")
    with _user_errors():
        predictor, note = _load_predictor(model)
        if note:
            click.echo(note, err=True)
        if explain:
            from trainer.pretrained.info import model_info

            path = model if model is not None else predictor.model.path
            for line in model_info(path).lines:
                click.echo(line, err=True)
        rig = None
        if cloud is not None:
            if yaw_ticks is None or pitch_ticks is None:
                raise click.UsageError("--cloud needs --yaw and --pitch (motor ticks)")
            points = read_cloud(cloud)
        else:
            assert recording is not None
            if capture_index is None:
                raise click.UsageError("--recording needs --capture N")
            cap = read_capture(recording, capture_index)
            if cap.rig != predictor.grid.rig:
                click.echo("warning: the recording's rig geometry differs from the model's; "
                           "its cloud is moved with the recording's, buckets are the model's",
                           err=True)
            points = cap.points_m.astype(np.float64)
            yaw_ticks, pitch_ticks, rig, frame = cap.yaw_ticks, cap.pitch_ticks, cap.rig, "camera"
        pred = predictor.predict(points, yaw_ticks, pitch_ticks, top_k,
                                 frame="object" if frame == "object" else "camera", rig=rig)
    if as_json:
        click.echo(pred.to_json())
        return
    grid = predictor.grid
    yi, pj = grid.split(pred.initial_action)
    click.echo(f"initial view: bucket {pred.initial_action} (yaw {yi}, pitch {pj}), "
               f"{pred.n_points} points; beta0 {list(pred.beta0)}, beta1 {list(pred.beta1)} "
               f"at radii {list(pred.radii_m)} m")
    b = pred.best
    value = (f"predicted reward {b.predicted_value:.3f}" if pred.value_kind == "reward"
             else f"score {b.predicted_value:.3f} (higher is better)")
    click.echo(f"next best view: bucket {b.action} (yaw {b.yaw_bucket}, pitch {b.pitch_bucket})"
               f" at yaw {b.yaw_deg:.1f} deg, pitch {b.pitch_deg:.1f} deg = ticks "
               f"({b.yaw_ticks}, {b.pitch_ticks}); {value}")
    head = "value" if pred.value_kind == "reward" else "score"
    click.echo(f"{'rank':>4} {'bucket':>6} {'yaw,pitch':>9} {'yaw deg':>8} {'pitch deg':>9} "
               f"{'ticks':>12} {head:>9}")
    for i, c in enumerate(pred.ranked, 1):
        ticks = f"{c.yaw_ticks},{c.pitch_ticks}"
        click.echo(f"{i:>4} {c.action:>6} {f'{c.yaw_bucket},{c.pitch_bucket}':>9} "
                   f"{c.yaw_deg:>8.1f} {c.pitch_deg:>9.1f} {ticks:>12} "
                   f"{c.predicted_value:>9.3f}")


# ------------------------------------------------------------------------------ model files
@click.command("info")
@click.argument("model", type=click.Path(path_type=Path), required=False)
@click.option("--json", "as_json", is_flag=True, help="Print the description as JSON.")
def info_cmd(model: Path | None, as_json: bool) -> None:
    """Describe a model file: a .npz tree model (its training config, data version,
    validation figures and provenance) or a .pt paper-network checkpoint. Without MODEL,
    the shipped model (the one predict and explore use without --model).

    \b
    Examples:
      nbv-train info
      nbv-train info model.pt --json
    """
    from trainer.pretrained.info import model_info
    from trainer.pretrained.shipped import require_shipped_model

    with _user_errors():
        info = model_info(model if model is not None else require_shipped_model())
    if as_json:
        click.echo(info.to_json())
        return
    for line in info.lines:
        click.echo(line)


@click.command("export-model")
@click.argument("bundle", type=click.Path(path_type=Path))
@click.option("-o", "--out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The model file to write (.npz).")
@click.option("--results", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The bench run's results.json, for the validation figures and the "
                   "objects' families [BENCH/report/results.json beside the bundle].")
@click.option("--size", "bench_size", default=None,
              help="The bench size the run had [its nbv-bench-size stamp].")
@click.option("--view-voxel", "view_voxel_m", type=FiniteFloat(0.0, 0.05, lo_open=True),
              default=None, help="Voxel size of the view store's views, m [the one the "
              "bundle's paper network checkpoint records].")
@click.option("--overwrite", is_flag=True, help="Replace an existing --out.")
def export_model_cmd(*, bundle: Path, out: Path, results: Path | None, bench_size: str | None,
                     view_voxel_m: float | None, overwrite: bool) -> None:
    """Write the portable model file (no pickle) of a benchmark run's default policy.

    BUNDLE is the run's report/models/bundle.pkl (or that directory). The file holds the
    trees (checked against sklearn's predictions), the grid, the feature settings, the
    training objects and families, the validation figures and the git commit.

    \b
    Example:
      nbv-train export-model bench-out/report/models/bundle.pkl -o model.npz
    """
    from trainer.pretrained.export import export_bundle

    if out.exists() and not overwrite:
        raise click.BadParameter(f"{out} exists (give --overwrite to replace it)",
                                 param_hint="-o/--out")
    with _user_errors():
        res = export_bundle(bundle, out, results=results, bench_size=bench_size,
                            view_voxel_m=view_voxel_m)
    m = res.metadata
    click.echo(f"wrote {res.path} ({res.size_bytes / 1e6:.2f} MB): {m.summary()}; "
               f"{sum(c.n_trees for c in m.members)} trees; max |trees - sklearn| "
               f"{res.max_abs_diff:.1e} on the check rows")
    if m.validation is None:
        click.echo("note: no results.json: the file has no validation figures", err=True)


def register(group: click.Group) -> None:
    """Add ``train``, ``eval``, ``predict``, ``info`` and ``export-model`` to ``group``."""
    group.add_command(train_cmd)
    group.add_command(eval_cmd)
    group.add_command(predict_cmd)
    group.add_command(info_cmd)
    group.add_command(export_model_cmd)

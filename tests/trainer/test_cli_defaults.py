"""Each default of nbv-train train/eval is written once, in its config dataclass: the
option passes None on and its help shows the dataclass's value."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from trainer.cli_policy import ConfigOption, _apply, _show, eval_cmd, train_cmd
from trainer.policy.config import EvalConfig, TrainConfig


def _field(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def test_every_config_option_shows_the_configs_own_default() -> None:
    for cmd, cfg in ((train_cmd, TrainConfig(db=Path("t.sqlite"), out=Path("m.pt"))),
                     (eval_cmd, EvalConfig(model=Path("m.pt")))):
        ctx = click.Context(cmd)
        opts = [p for p in cmd.params if isinstance(p, ConfigOption)]
        assert len(opts) >= 8, cmd.name
        for p in opts:
            _, path = p.config_field
            assert p.default is None, p.name  # the config decides, not the option
            rec = p.get_help_record(ctx)
            assert rec is not None
            text = rec[1]
            assert text.endswith(f"[default: {_show(_field(cfg, path))}]"), (p.name, text)
            assert text.count("[default:") == 1, text
            # an option not given leaves the config's value
            assert _field(_apply(cfg, {path: None}), path) == _field(cfg, path)


def test_the_help_lists_the_changed_default_of_a_config(monkeypatch: Any) -> None:
    from trainer.policy import config

    monkeypatch.setattr(config.TrainConfig.__dataclass_fields__["cycles"], "default", 77)
    opt = next(p for p in train_cmd.params if p.name == "cycles")
    rec = opt.get_help_record(click.Context(train_cmd))
    assert rec is not None and rec[1].endswith("[default: 77]")

"""End to end on a real (small) Betti hash table: hash -> train -> eval -> predict."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trainer.hashtable import HashConfig, load_tables
from trainer.hashtable import run as hash_run
from trainer.policy.checkpoint import Checkpoint
from trainer.policy.config import SplitConfig, TrainConfig
from trainer.policy.dataset import table_voxel_size_m
from trainer.policy.evaluate import EvalConfig
from trainer.policy.evaluate import run as eval_run
from trainer.policy.predict import NbvPredictor
from trainer.policy.train import run as train_run
from trainer.testing.view_sources import SyntheticSource

SOURCE = SyntheticSource(objects=("torus", "box"), n_yaw=4, n_pitch=2, points_per_view=400)


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hash") / "betti.sqlite"
    hash_run(HashConfig(SOURCE, path, workers=1, progress=False))
    return path


def test_train_eval_predict_from_the_hash_table(db: Path, tmp_path: Path) -> None:
    tables = load_tables(db)
    assert set(tables) == {"torus", "box"} and table_voxel_size_m(db) is None
    model = tmp_path / "m.pt"
    res = train_run(TrainConfig(
        db=db, out=model, n_yaw=4, n_pitch=2, cycles=3, train_batches=8, test_batches=2,
        batch_size=8, show_progress=False, split=SplitConfig(heldout_objects=("box",)),
    ))
    assert res.training_objects == ("torus",) and res.cycles_done == 3
    rep = eval_run(EvalConfig(model=model, show_progress=False, top_k=2))
    held = rep.split("heldout_objects")
    assert held.objects == ("box",) and held.n_states == 8
    assert held.method("oracle").normalised_score == 1.0

    # the engine's Betti numbers of a view equal the table's: same prediction either way
    ck = Checkpoint.load(model)
    p = NbvPredictor(ck)
    views = SOURCE.object_views("box")
    a = 5
    yaw_t, pitch_t = views.grid.centre_ticks(a)
    pred = p.predict(views.clouds[a], yaw_t, pitch_t, top_k=3, frame="object")
    b = tables["box"].observation_betti(a)
    assert pred.beta0 == tuple(b[:, 0]) and pred.beta1 == tuple(b[:, 1])
    ref = p.predict_from_betti(list(b[:, 0]), list(b[:, 1]), yaw_t, pitch_t, top_k=3)
    assert pred.ranked == ref.ranked and pred.initial_action == a
    assert np.all([c.action != a for c in pred.ranked])

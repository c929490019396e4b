"""``nbv-train predict`` without ``--model``: the shipped tree model, end to end on a
capture of the sample recording exported to PLY (``nbv-rec export``), against the
benchmark's policy in memory on the same observation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from recordings.cli import main as rec_main
from recordings.rig import transform_points
from trainer.actions import ActionGrid
from trainer.benchmark.features import (
    action_directions,
    camera_direction,
    cloud_features,
    directional_features,
    view_normals,
)
from trainer.benchmark.methods import EnsemblePolicy, StateObservation
from trainer.cli import main
from trainer.cloudio import read_cloud
from trainer.policy.predict import read_capture
from trainer.pretrained import shipped
from trainer.tur.union import voxel_filter

from .test_pretrained import (
    RADII,
    SAMPLE,
    VOXEL_M,
    betti_fn,
    ensemble,
    export,
    rows_for,
    sample_captures,
    synthetic_observations,
)


@pytest.fixture(autouse=True)
def one_thread() -> object:
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory
          ) -> tuple[Path, Path, int, int, EnsemblePolicy, Path]:
    """A test model (its policy in memory too) and capture 3 of the sample as PLY."""
    tmp = tmp_path_factory.mktemp("predict-default")
    rig, _ = sample_captures(1)
    grid = ActionGrid(8, 4, rig=rig)
    with threadpool_limits(1):
        policy = ensemble(grid, rows_for(grid, synthetic_observations(grid, 20, 3),
                                         "view_only", 2))
    model = export(policy, tmp / "default.npz")
    session = next(p for p in SAMPLE.iterdir() if p.is_dir())
    ply = tmp / "view.ply"
    res = CliRunner().invoke(rec_main, ["export", str(session), "--capture", "3",
                                        "--format", "ply", "-o", str(ply)])
    assert res.exit_code == 0, res.output
    cap = read_capture(session, 3)
    return model, ply, cap.yaw_ticks, cap.pitch_ticks, policy, session


def _expected_scores(policy: EnsemblePolicy, ply: Path, yaw: int, pitch: int
                     ) -> tuple[int, np.ndarray]:
    """The benchmark's observation of the view, built here from the feature functions,
    and the in-memory (sklearn) policy's scores: (initial bucket, scores)."""
    grid = policy.grid
    pts = read_cloud(ply)
    obj = transform_points(grid.rig.object_from_camera(yaw, pitch), pts)
    view = voxel_filter(obj, VOXEL_M).astype(np.float32)
    cam = camera_direction(grid, yaw, pitch)
    normals = view_normals(view, cam)
    b = betti_fn(view.astype(np.float64), RADII)
    cf = cloud_features(view, list(b.beta0), list(b.beta1))
    obs = StateObservation(int(grid.bucket_of(yaw, pitch)), cf,  # type: ignore[arg-type]
                           directional_features(view, normals, action_directions(grid), cam))
    return obs.last_action, policy.score_observations([obs])[0]


def test_predict_without_model_uses_the_shipped_one(
    setup: tuple[Path, Path, int, int, EnsemblePolicy, Path], monkeypatch: pytest.MonkeyPatch,
) -> None:
    model, ply, yaw, pitch, policy, _ = setup
    monkeypatch.setenv(shipped.ENV_VAR, str(model))
    res = CliRunner().invoke(main, ["predict", "--cloud", str(ply), "--yaw", str(yaw),
                                    "--pitch", str(pitch), "--json", "--top-k", "4"])
    assert res.exit_code == 0, res.output
    assert (f"no --model: using the shipped model {model} (custom, trained on 3 objects at "
            "size test, 8 x 4 grid)") in res.stderr
    d = json.loads(res.stdout)
    initial, scores = _expected_scores(policy, ply, yaw, pitch)
    masked = np.where(np.arange(scores.size) == initial, -np.inf, scores)
    assert d["initial_action"] == initial and d["value_kind"] == "score"
    assert d["best"]["action"] == int(np.argmax(masked))
    assert [c["action"] for c in d["ranked"]] == list(np.argsort(-masked, kind="stable")[:4])
    assert np.allclose([c["predicted_value"] for c in d["ranked"]],
                       np.sort(masked)[::-1][:4], atol=1e-9)
    assert d["model"] == str(model) and d["n_points"] > 1000

    # the text form; the same view from the recording itself; --model names the file
    res = CliRunner().invoke(main, ["predict", "--cloud", str(ply), "--yaw", str(yaw),
                                    "--pitch", str(pitch)])
    assert res.exit_code == 0, res.output
    assert f"next best view: bucket {d['best']['action']} " in res.stdout
    assert "score" in res.stdout and "(higher is better)" in res.stdout
    res = CliRunner().invoke(main, ["predict", "--model", str(model), "--recording",
                                    str(setup[5]), "--capture", "3", "--json", "--explain"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["best"]["action"] == d["best"]["action"]
    assert f"model {model} (custom" in res.stderr and "portable tree model" in res.stderr
    assert "no --model" not in res.stderr


def test_predict_without_a_shipped_model_says_so(
    setup: tuple[Path, Path, int, int, EnsemblePolicy, Path], monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    _, ply, yaw, pitch, _, _ = setup
    monkeypatch.delenv(shipped.ENV_VAR, raising=False)
    monkeypatch.setattr(shipped, "SHIPPED_NAME", "absent-for-the-test.npz")
    res = CliRunner().invoke(main, ["predict", "--cloud", str(ply), "--yaw", str(yaw),
                                    "--pitch", str(pitch)])
    assert res.exit_code == 2, res.output
    assert "no shipped model at" in res.output and "absent-for-the-test.npz" in res.output
    assert "give --model FILE" in res.output and "Traceback" not in res.output
    monkeypatch.setenv(shipped.ENV_VAR, str(tmp_path / "gone.npz"))
    res = CliRunner().invoke(main, ["predict", "--cloud", str(ply), "--yaw", str(yaw),
                                    "--pitch", str(pitch)])
    assert res.exit_code == 2 and f"names {tmp_path / 'gone.npz'}, which does not exist" \
        in res.output, res.output


def test_predict_refuses_a_pose_outside_the_pitch_limits(
    setup: tuple[Path, Path, int, int, EnsemblePolicy, Path], monkeypatch: pytest.MonkeyPatch,
) -> None:
    model, ply, _, _, _, _ = setup
    res = CliRunner().invoke(main, ["predict", "--model", str(model), "--cloud", str(ply),
                                    "--yaw", "100", "--pitch", "10"])
    assert res.exit_code == 2 and "outside the pitch limits" in res.output, res.output

"""The NBV benchmark's sizes and object selections (the run itself: test_benchmark_run)."""

from __future__ import annotations

from pathlib import Path

from bench.nbv_bench import SIZES, catalogue_selection, plan
from daemon.sim.objects import catalogue
from trainer.benchmark.split import DEV_FOLDS, TEST_FAMILIES, family_role


def test_sizes_grow_from_demo_to_paper() -> None:
    demo, medium, paper = SIZES["demo"], SIZES["medium"], SIZES["paper"]
    assert (paper.n_yaw, paper.n_pitch, paper.poses) == (20, 10, 5000)
    assert paper.camera_config is None  # the shipped 1280x720 default
    for small, big in ((demo, medium), (medium, paper)):
        assert small.n_yaw * small.n_pitch <= big.n_yaw * big.n_pitch
        assert small.poses <= big.poses
    # enough poses to fill the buckets: at most 5 % of them expected empty
    for size in SIZES.values():
        n = size.n_yaw * size.n_pitch
        assert (1 - 1 / n) ** size.poses < 0.05, size.name


def test_every_catalogue_family_has_a_role_and_demo_takes_one_of_each() -> None:
    families = {s.family for s in catalogue()}
    assert all(family_role(f) != "external" for f in families), families
    assert set(TEST_FAMILIES) | {f for fold in DEV_FOLDS for f in fold} == families
    demo = catalogue_selection(SIZES["demo"])
    by_name = {s.name: s.family for s in catalogue()}
    assert sorted(by_name[n] for n in demo) == sorted(families)
    assert catalogue_selection(SIZES["medium"]) == [s.name for s in catalogue()]


# ------------------------------------------------------------------ arguments -> run
def _flag(cmd: list[str], name: str) -> str:
    return cmd[cmd.index(name) + 1]


def test_plan_of_a_full_run(tmp_path: Path) -> None:
    p = plan(["--size", "medium", "-o", str(tmp_path / "b"), "--workers", "2",
              "--scheduler", "tcp://h:8786", "--no-progress", "--seed", "7", "--jobs", "4"])
    out = (tmp_path / "b").resolve()
    assert p.objects == catalogue_selection(SIZES["medium"]) and p.jobs == 4
    assert [n for n, _ in p.capture] == p.objects
    for _, cmd in p.capture:
        assert cmd[1:3] == ["run", "--sim"] and _flag(cmd, "--poses") == "250"
        assert _flag(cmd, "--seed") == "7" and _flag(cmd, "--out") == str(out / "recordings")
        assert _flag(cmd, "--camera-config").endswith("d415-848x480.toml")
    for cmd in (p.views, p.hash):
        assert (_flag(cmd, "--yaw-buckets"), _flag(cmd, "--pitch-buckets")) == ("10", "5")
        assert _flag(cmd, "--store") == str(out / "viewstore")
    assert _flag(p.hash, "--workers") == "2" and _flag(p.hash, "--scheduler") == "tcp://h:8786"
    assert "--no-progress" in p.hash and not p.cfg.progress
    assert p.cfg.out_dir == out / "report" and p.cfg.objects == tuple(p.objects)
    assert p.cfg.db == out / "betti.sqlite" and not p.cfg.cv_only and p.model is None
    assert (p.cfg.paper.cycles, p.cfg.n_boot, p.cfg.episodes_per_object) == (60, 2000, 6)
    assert not out.exists()  # planning creates nothing


def test_plan_of_a_given_model_on_a_users_mesh(tmp_path: Path) -> None:
    mesh = tmp_path / "bracket_v2.stl"
    p = plan(["-o", str(tmp_path / "b"), "--model", str(tmp_path / "bundle.pkl"),
              "--mesh", str(mesh), "--mesh-units", "in"])
    assert p.objects == []  # no catalogue capture: the mesh only
    assert [n for n, _ in p.capture] == ["bracket_v2"]
    (_, cmd), = p.capture
    assert _flag(cmd, "--mesh") == str(mesh) and _flag(cmd, "--mesh-units") == "in"
    assert "--seed" not in cmd  # each object's own name-derived seed
    assert p.cfg.objects == ("bracket_v2",) and p.model == tmp_path / "bundle.pkl"
    assert p.cfg.out_dir.name == "model-report"
    # a given model without objects: every object of the recordings it was not trained on
    assert plan(["-o", str(tmp_path / "b"), "--model", "m.pkl"]).cfg.objects is None
    assert plan(["-o", str(tmp_path / "b"), "--model", "m.pkl", "--objects", "mug,torus"]
                ).cfg.objects == ("mug", "torus")
    assert plan(["-o", str(tmp_path / "b"), "--cv-only"]).cfg.cv_only

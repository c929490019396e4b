"""The NBV benchmark's sizes and object selections (the run itself: test_benchmark_run)."""

from __future__ import annotations

from bench.nbv_bench import SIZES, catalogue_selection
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

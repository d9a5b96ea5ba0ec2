"""The lane-merge deadlock study (docs/studies/lane_merge_deadlock) stays runnable: every scene and
predictor variant it used runs one short episode through its harness, and the harness's row holds the
fields the study's table reads."""

import importlib.util
import sys
from functools import partial
from pathlib import Path

import pytest

STUDY = Path(__file__).resolve().parents[1] / "docs" / "studies" / "lane_merge_deadlock"


def load(name: str):
    sys.path.insert(0, str(STUDY))
    try:
        spec = importlib.util.spec_from_file_location(name, STUDY / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(STUDY))


@pytest.mark.parametrize("variant", ["zipper", "short_merge", "short_zipper"])
def test_every_scene_variant_runs_one_short_episode(variant):
    harness, variants = load("harness"), load("variants")
    make = partial(getattr(variants, variant), max_time_s=0.5)
    row = harness.run_setting(variant, make, lambdas=(0.0,), seeds=[0])
    assert set(row["lam0"]) == {"deadlock_pct", "collisions", "priority_first_pct", "crossed", "n"}
    assert row["lam0"]["n"] == 1


@pytest.mark.parametrize("predictor", ["CurrentSpeedArrival", "MainSlowsToYield"])
def test_every_predictor_variant_runs_one_short_episode(predictor):
    harness, variants = load("harness"), load("variants")
    from pa_compare.scenarios.road import lane_merge

    row = harness.run_setting(predictor, partial(lane_merge, max_time_s=0.5),
                              variants.predictor_of(getattr(variants, predictor)), lambdas=(5.0,), seeds=[0])
    assert row["lam5"]["n"] == 1

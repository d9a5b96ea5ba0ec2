"""``pa-compare precompile``: the warm-up runs are real runs of real scenarios, and a failure is loud."""

from __future__ import annotations

import tomllib

import pytest

from pa_compare.families import family_of
from pa_compare.families.warm_up import WARM_UPS, WarmUp, precompile


def test_every_warm_up_names_a_scenario_and_parses():
    for warm_up in WARM_UPS:
        family_of(warm_up.scenario)  # raises for an unknown scenario
        tomllib.loads(f"max_time_s = 0.3\n{warm_up.settings}")
    # the code paths with compiled kernels: both noises on both MPPI planners, and the newton game
    assert {"single-agent", "swap-sym", "t-junction"} <= {warm_up.scenario for warm_up in WARM_UPS}
    assert sum('noise = "philox"' in warm_up.settings for warm_up in WARM_UPS) == 2
    assert any('solver = "newton"' in warm_up.settings for warm_up in WARM_UPS)


def test_a_warm_up_runs_its_episode_and_reports_it():
    lines = []
    total = precompile(lines.append, (WarmUp("single agent", "single-agent", (5.0,)),))
    assert len(lines) == 1 and lines[0].startswith("compiled single agent: ")
    assert total > 0


def test_a_warm_up_that_cannot_run_raises_naming_the_setting():
    with pytest.raises(Exception, match="num_samples"):
        precompile(
            lambda _line: None, (WarmUp("bad", "single-agent", (5.0,), "[planner_options.mppi]\nnum_samples = 0\n"),)
        )

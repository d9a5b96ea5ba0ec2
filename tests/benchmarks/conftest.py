"""Fixtures of the benchmark smoke tests, which run a script's ``main`` in the test's own process.

In process rather than in a subprocess: a pytest worker has imported the project already, and a
subprocess would import it again (numpy, numba, casadi, scipy, the kernels' caches; 1-2 s of CPU a
script), while the script's planners and models can then be followed by wrapping them.

- ``bench``: a benchmark script imported as a module;
- ``record_plans``: the problems one planner is asked to plan;
- ``planners_built``: every planner a ``*_planners_step`` script builds, with the problems it planned.
"""

import sys
from pathlib import Path

import numba
import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture
def bench(monkeypatch):
    """Imports a benchmark script as a module; restores the thread counts its ``main`` sets."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    threads = numba.get_num_threads()
    torch = sys.modules.get("torch")
    torch_threads = torch.get_num_threads() if torch is not None else None
    yield __import__
    numba.set_num_threads(threads)
    if torch is not None:
        torch.set_num_threads(torch_threads)


def _record_plans(planner) -> list:
    """Every problem ``planner.plan`` is called with from now on, in order (the planner stays itself:
    its ``plan`` is shadowed on the instance, so type checks and attributes are untouched)."""
    problems, real = [], planner.plan

    def plan(problem):
        problems.append(problem)
        return real(problem)

    planner.plan = plan
    return problems


@pytest.fixture
def record_plans():
    """``record_plans(planner)``: the list of every problem that planner plans from now on."""
    return _record_plans


@pytest.fixture
def planners_built(monkeypatch):
    """``wrap(module)``: records every planner ``module.make_ego_planner`` builds, as
    ``(name, predictability_weight, problems planned)``, and every list ``module.replayed_problems``
    returns; yields ``(built, replays)`` once wrapped."""
    built, replays = [], []

    def wrap(module):
        real_make, real_replayed = module.make_ego_planner, module.replayed_problems

        def make_ego_planner(name, scenario, predictability_weight):
            planner = real_make(name, scenario, predictability_weight)
            built.append((name, predictability_weight, _record_plans(planner)))
            return planner

        def replayed_problems(scenario):
            problems = real_replayed(scenario)
            replays.append(problems)
            return problems

        monkeypatch.setattr(module, "make_ego_planner", make_ego_planner)
        monkeypatch.setattr(module, "replayed_problems", replayed_problems)
        return built, replays

    return wrap

"""The benchmark scripts run end to end and write the JSON their docs promise (no timing assertions).

Beyond the JSON's shape, each test checks what a broken benchmark would get wrong: the timed callables
are the documented planners (their next plan equals that of a planner built here from the documented
settings, called as often), each is timed exactly the requested number of times, the peers' cost-parity
checks ran, passed their tolerance and fail on a problem that differs, and every figure is a positive,
finite number. mppi_step, legibility_step, planner_step and sweep_scaling run in this process
(``main``), so that their timing helpers can be wrapped to count the calls and keep the timed
callables (and so that they do not import the project a second time, in a subprocess).
"""

import json
import math
import os
import re
import statistics
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
BENCHMARK = BENCHMARKS / "mppi_step.py"
WARMUP_CALLS = 5  # the scripts' untimed calls before timing (docstrings: "a few warm-up calls")


def positive_finite(value):
    return isinstance(value, float | int) and math.isfinite(value) and value > 0


# JAX's persistent compilation cache for the mppi_step test: its XLA compilations (about 30, most of
# its CPU time) are then loaded on every later run, as numba's cached kernels are. The cache keys on
# the program, the compile options and the jax version, so a loaded executable is the one a fresh
# compilation would build; nothing timed or asserted depends on it. Outside the repository (like
# numba's and pip's caches, per user); XDG_CACHE_HOME moves it.
JAX_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "pa-compare-tests" / "jax"


@pytest.fixture
def jax_compilation_cache(monkeypatch):
    """Turns on JAX's persistent cache (every compilation, however short) for one test, then turns it off.

    Not by importing jax here: mppi_step sets ``XLA_FLAGS`` before it imports jax, so the settings go
    in through jax's environment variables, read at its import, unless jax is imported already.
    """
    settings = {"jax_compilation_cache_dir": str(JAX_CACHE), "jax_persistent_cache_min_compile_time_secs": 0.0}
    if "jax" in sys.modules:
        for name, value in settings.items():
            sys.modules["jax"].config.update(name, value)
    else:
        for name, value in settings.items():
            monkeypatch.setenv(name.upper(), str(value))
    yield
    jax = sys.modules.get("jax")
    if jax is not None:  # jax's defaults: no persistent cache, compilations of 1 s or more
        jax.config.update("jax_compilation_cache_dir", None)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def counting(module, monkeypatch):
    """Wraps ``module.time_in_rounds``: every call's steps, each as {requested, calls, step}."""
    real, timed = module.time_in_rounds, []

    def time_in_rounds(steps):
        counters, wrapped = {}, {}
        for name, (step, calls) in steps.items():
            counters[name] = counter = {"requested": calls, "calls": 0, "step": step}

            def counted(step=step, counter=counter):
                counter["calls"] += 1
                return step()

            wrapped[name] = (counted, calls)
        timed.append(counters)
        return real(wrapped)

    monkeypatch.setattr(module, "time_in_rounds", time_in_rounds)
    return timed


def documented_planner(samples, horizon, noise="numpy", **cost):
    """The planner of mppi_step's docstring, built from its numbers (not from the script's helpers)."""
    from pa_compare.core.dynamics import ControlBounds
    from pa_compare.costs.unicycle import CostConfig
    from planners.mppi.planner import MPPIConfig, MPPIPlanner

    config = MPPIConfig(
        num_samples=samples,
        horizon_steps=horizon,
        dt_s=0.2,
        temperature=3.0,
        noise_covariance=((0.3, 0.0), (0.0, 0.3)),
        bounds=ControlBounds(),
        warmup_iterations=1,
        seed=0,
        num_threads=1,
        noise=noise,
    )
    settings = {
        "predictability_weight": 10.0,
        "discount": 0.6,
        "planned_position_std_m": 0.1,
        "kl_method": "weighted",
        **cost,
    }
    return MPPIPlanner(config, CostConfig(**settings))


def check_documented_problem(problem, horizon):
    """mppi_step's problem is the docstring's: start, goal B and the two-mode prediction."""
    np.testing.assert_array_equal(problem.state, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(problem.goal, [20.0, -10.0])
    prediction = problem.ego_prediction
    np.testing.assert_array_equal(prediction.weights, np.broadcast_to([0.7, 0.3], (horizon, 2)))
    assert prediction.means.shape == (horizon, 2, 2)
    for mode, goal in enumerate(([20.0, 10.0], [20.0, -10.0])):  # 1.0 m/s * 0.2 s toward A, then B
        direction = np.asarray(goal) / np.linalg.norm(goal)
        np.testing.assert_allclose(prediction.means[0, mode], 0.2 * direction, rtol=1e-12)
    np.testing.assert_allclose(prediction.covariances, np.broadcast_to(0.09 * np.eye(2), (horizon, 2, 2, 2)))


def replay(planner, problem, calls):
    for _ in range(calls):
        plan = planner.plan(problem)
    return plan


def test_mppi_step_benchmark_times_the_documented_planners_and_checks_the_peers_cost(
    tmp_path, bench, monkeypatch, capsys, jax_compilation_cache
):
    mppi_step = bench("mppi_step")
    timed = counting(mppi_step, monkeypatch)
    out, repeats = tmp_path / "bench.json", 3
    assert mppi_step.main(["--repeats", str(repeats), "--json", str(out)]) == 0
    stdout = capsys.readouterr().out
    report = json.loads(out.read_text())
    has_jax, has_torch = mppi_step.JAX_IMPORT_ERROR is None, mppi_step.TORCH_IMPORT_ERROR is None
    assert [(case["samples"], case["horizon"]) for case in report["cases"]] == [(800, 20), (4000, 30)]
    assert len(timed) == len(report["cases"])

    # Every step is timed exactly as often as documented: ours --repeats, JAX half, pytorch_mppi a quarter.
    requested = {"ours": repeats, "ours_philox": repeats}
    requested |= {"jax": max(1, repeats // 2)} if has_jax else {}
    requested |= {"pytorch_mppi": max(1, repeats // 4)} if has_torch else {}
    for counters in timed:
        assert {name: c["requested"] for name, c in counters.items()} == requested
        assert {name: c["calls"] for name, c in counters.items()} == requested

    for case, counters in zip(report["cases"], timed):
        samples, horizon = case["samples"], case["horizon"]
        problem = mppi_step.make_problem(horizon)
        check_documented_problem(problem, horizon)
        zero_cost = mppi_step.plan_cost(problem, np.zeros((horizon, 2)))
        # The timed callables are the documented planners: their next plan is that of a planner built
        # here, called the same number of times (warm-ups, timed calls, this one) on the same problem.
        for name, noise in (("ours", "numpy"), ("ours_philox", "philox")):
            plan = counters[name]["step"]()
            expected = replay(documented_planner(samples, horizon, noise), problem, WARMUP_CALLS + repeats + 1)
            np.testing.assert_array_equal(plan.controls, expected.controls)
            assert mppi_step.plan_cost(problem, plan.controls) < zero_cost  # it plans, not idles
        for name, peer in (("jax", "jax"), ("pytorch_mppi", "pytorch_mppi")):
            if name not in requested:
                assert case[f"{peer}_ms"] is None and case[f"{peer}_p90_ms"] is None
        if has_jax:
            peer_plan = counters["jax"]["step"]()
            assert peer_plan.shape == (horizon, 2) and np.isfinite(peer_plan).all()
            assert mppi_step.plan_cost(problem, peer_plan.astype(float)) < zero_cost
        if has_torch:
            action = counters["pytorch_mppi"]["step"]()
            assert tuple(action.shape) == (2,) and float(action[0]) > 0.0
        # Figures: positive and finite; each ratio is peer / ours, both sides in the record.
        for name in requested:
            assert positive_finite(case[f"{name}_ms"]) and case[f"{name}_ms"] <= case[f"{name}_p90_ms"]
        for peer, ratio, ours in (
            ("pytorch_mppi_ms", "ratio", "ours_ms"),
            ("jax_ms", "jax_ratio", "ours_ms"),
            ("pytorch_mppi_ms", "philox_ratio", "ours_philox_ms"),
            ("jax_ms", "philox_jax_ratio", "ours_philox_ms"),
        ):
            if case[peer] is None:
                assert case[ratio] is None
            else:
                assert case[ratio] == pytest.approx(case[peer] / case[ours], rel=1e-12)

    # The cost-parity checks ran for every case and passed with the script's tolerance (1e-4) ...
    for peer, has in (("JAX batch cost", has_jax), ("pytorch_mppi rollout cost", has_torch)):
        gaps = [
            float(g) for g in re.findall(rf"cost parity: +{peer} vs numpy evaluator, max relative gap (\S+)", stdout)
        ]
        assert len(gaps) == (len(report["cases"]) if has else 0), stdout
        assert all(0 <= gap <= 1e-4 for gap in gaps)
    # ... and they can fail: a peer that costs another problem (goal A instead of B) is caught.
    horizon = 5
    problem = mppi_step.make_problem(horizon)
    wrong = replace(problem, goal=np.array([20.0, 10.0]))
    tables = mppi_step.PredictabilityTables.build(problem.ego_prediction, mppi_step.COST, horizon)
    probe = mppi_step.BOUNDS.clip(np.random.default_rng(0).normal(0.8, 0.6, (16, horizon, 2)))
    if has_jax:
        assert mppi_step.check_jax_same_cost(mppi_step.JaxMPPI(problem, tables, 16, horizon), problem, probe) <= 1e-4
        assert mppi_step.check_jax_same_cost(mppi_step.JaxMPPI(wrong, tables, 16, horizon), problem, probe) > 1e-4
    if has_torch:
        for costed, passes in ((problem, True), (wrong, False)):
            torch_problem = mppi_step.TorchProblem.build(costed, tables)
            controller = mppi_step.make_pytorch_mppi(torch_problem, 16, horizon)
            assert (mppi_step.check_same_cost(controller, problem, probe) <= 1e-4) is passes
    assert report["machine"]["cores"] >= 1


def test_legibility_step_benchmark_times_the_documented_set_ups(tmp_path, bench, monkeypatch):
    legibility_step = bench("legibility_step")
    timed = counting(legibility_step, monkeypatch)
    out, repeats = tmp_path / "legibility.json", 3
    assert legibility_step.main(["--repeats", str(repeats), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    setups = ["predictability", "legibility, numba", "legibility, numpy", "rollout_positions", "term.numpy"]
    assert [case["setup"] for case in report["cases"]] == setups
    assert all(positive_finite(case["median_ms"]) and case["median_ms"] <= case["p90_ms"] for case in report["cases"])
    (counters,) = timed
    assert {name: (c["requested"], c["calls"]) for name, c in counters.items()} == dict.fromkeys(
        setups, (repeats, repeats)
    )
    problem = legibility_step.make_problem(20)
    calls = WARMUP_CALLS + repeats + 1
    # The predictability set-up is the documented planner ...
    plan = counters["predictability"]["step"]()
    expected = replay(documented_planner(800, 20), problem, calls)
    np.testing.assert_array_equal(plan.controls, expected.controls)
    # ... and both legibility set-ups plan the same cost (no KL, the log-odds term) on their backends.
    numba_plan, numpy_plan = (counters[name]["step"]() for name in ("legibility, numba", "legibility, numpy"))
    np.testing.assert_allclose(numba_plan.controls, numpy_plan.controls, rtol=1e-6, atol=1e-9)
    assert not np.array_equal(numba_plan.controls, plan.controls)  # the legibility cost, not the KL one


def test_planner_step_benchmark_times_every_registered_planner(tmp_path, bench, monkeypatch, record_plans):
    from pa_compare.planning.registry import available_planners

    planner_step = bench("planner_step")
    real_make_planner, built = planner_step.make_planner, []

    def make_planner(name, spec, **options):
        planner = real_make_planner(name, spec, **options)
        built.append((name, record_plans(planner)))
        return planner

    monkeypatch.setattr(planner_step, "make_planner", make_planner)
    out, steps = tmp_path / "planner_step.json", 4
    assert planner_step.main(["--steps", str(steps), "--rounds", "1", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    names = sorted(available_planners())
    assert [entry["planner"] for entry in report["planners"]] == names
    # The reference closed loop's mppi first, then one fresh planner per registered name (one round),
    # each planning the closed loop's first problems: its states and the observer's predictions.
    (_, closed_loop), *timed = built
    assert [name for name, _ in timed] == names and report["problems"] == steps
    for _, problems in timed:
        assert len(problems) == steps
        for problem, expected in zip(problems, closed_loop):
            np.testing.assert_array_equal(problem.state, expected.state)
            np.testing.assert_array_equal(problem.goal, expected.goal)
            for field in ("weights", "means", "covariances"):
                np.testing.assert_array_equal(
                    getattr(problem.ego_prediction, field), getattr(expected.ego_prediction, field)
                )
    for entry in report["planners"]:
        assert entry["warm_steps"] == steps - 1
        assert 0 < entry["warm_median_ms"] <= entry["warm_p90_ms"] <= entry["warm_max_ms"]
        assert entry["failed_steps"] == 0


def test_sweep_scaling_benchmark_times_the_same_sweep_on_every_executor(tmp_path, bench, monkeypatch):
    from pa_compare.families.single_agent.metrics import WALL_CLOCK_METRICS

    sweep_scaling = bench("sweep_scaling")
    real_run_sweep, sweeps = sweep_scaling.run_sweep, []

    def run_sweep(episode, runs, path, columns, **options):
        result = real_run_sweep(episode, runs, path, columns, **options)
        sweeps.append((path.stem, episode.args[0].max_time_s, result, options))
        return result

    monkeypatch.setattr(sweep_scaling, "run_sweep", run_sweep)
    # One worker process per executor (each costs its import of the project; one shows the same
    # rows as two would: tests/experiment/test_sweep_executors.py covers a pool of 2).
    out, repeats = tmp_path / "sweep.json", 1
    argv = ["--repeats", str(repeats), "--runs", "1", "--max-time-s", "2", "--workers", "1", "--json", str(out)]
    assert sweep_scaling.main(argv) == 0
    report = json.loads(out.read_text())
    executors = ["in-process", "pool-1", "dask-1"]
    assert [entry["executor"] for entry in report["executors"]] == executors
    assert report["sweep"]["total_runs"] == 4 and report["sweep"]["max_time_s"] == 2.0
    assert report["sweep"]["workers"] == 1
    # What is timed is the real sweep of the same 4 runs, --repeats times per executor, in alternation,
    # on the executor its name says; every executor gives the in-process rows (wall-clock columns
    # aside), all ok.
    assert [name for name, _, _, _ in sweeps] == executors * repeats
    assert {max_time for _, max_time, _, _ in sweeps} == {2.0}
    options = {name: options for name, _, _, options in sweeps}
    assert options["in-process"] == {} and options["pool-1"] == {"workers": 1}
    assert list(options["dask-1"]) == ["dask_address"] and options["dask-1"]["dask_address"].startswith("tcp://")

    def behaviour(result):
        return [
            {key: ("nan" if isinstance(v, float) and math.isnan(v) else v) for key, v in row.items()}
            | dict.fromkeys(WALL_CLOCK_METRICS)
            for row in result.rows
        ]

    reference = behaviour(sweeps[0][2])
    assert len(reference) == 4 and all(row["status"] == "ok" for row in reference)
    assert all(behaviour(result) == reference for _, _, result, _ in sweeps)
    assert positive_finite(report["dask_cluster_start_s"])
    in_process = report["executors"][0]["median_s"]
    for entry in report["executors"]:
        assert len(entry["all_s"]) == repeats and all(positive_finite(value) for value in entry["all_s"])
        assert entry["median_s"] == statistics.median(entry["all_s"])
        assert entry["speedup_vs_in_process"] == pytest.approx(in_process / entry["median_s"], rel=1e-12)


def test_sweep_scaling_refuses_fewer_than_one_worker_before_starting_anything(bench, monkeypatch, capsys):
    sweep_scaling = bench("sweep_scaling")
    monkeypatch.setattr(sweep_scaling, "run_sweep", None)  # nothing may run
    with pytest.raises(SystemExit):
        sweep_scaling.main(["--workers", "0"])
    assert "--workers: expected at least 1, got 0" in capsys.readouterr().err


def test_road_mppi_step_benchmark_quick_writes_its_json(tmp_path):
    out = tmp_path / "road.json"
    script = BENCHMARK.with_name("road_mppi_step.py")
    completed = subprocess.run(
        [sys.executable, str(script), "--quick", "--json", str(out)], capture_output=True, text=True, timeout=600
    )
    assert completed.returncode == 0, completed.stderr
    report = json.loads(out.read_text())
    assert [(case["others"], case["lambda"]) for case in report["cases"]] == [(1, 0.0), (1, 5.0), (2, 0.0), (2, 5.0)]
    steps = report["replayed_steps"]
    for case in report["cases"]:
        assert case["warm_steps"] == steps[str(case["others"] + 1)] - 1
        assert 0 < case["warm_median_ms"] <= case["warm_p90_ms"] <= case["warm_max_ms"]
        assert 0 < case["kernel_median_ms"] and case["cold_ms"] > 0
        assert case["meets_target"] == (case["warm_median_ms"] <= case["target_ms"])
        # Both sides of the ratio to the unicycle 800 x 20 step timed in the same process.
        assert case["unicycle_800x20_ms"] == report["unicycle_800x20_ms"] > 0
        assert positive_finite(case["warm_median_ms"]) and positive_finite(case["unicycle_ratio"])
        assert case["unicycle_ratio"] == pytest.approx(case["warm_median_ms"] / case["unicycle_800x20_ms"], rel=1e-12)
    unicycle = report["unicycle"]
    assert (unicycle["samples"], unicycle["horizon"], unicycle["calls"] > 0) == (800, 20, True)
    target = next(case for case in report["cases"] if (case["others"], case["lambda"]) == (2, 5.0))
    assert unicycle["road_warm_median_ms"] == target["warm_median_ms"]
    assert unicycle["ratio"] == target["unicycle_ratio"]
    assert unicycle["meets_ratio_target"] == (unicycle["ratio"] <= unicycle["ratio_target"] == 1.5)
    assert [entry["vehicles"] for entry in report["predictor"]] == [2, 3]
    assert all(0 < entry["median_ms"] <= entry["max_ms"] for entry in report["predictor"])
    assert report["machine"]["cores"] >= 1 and "load_average_end" in report["machine"]

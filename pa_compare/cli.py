"""``pa-compare``: list what is available and run an experiment end to end.

    pa-compare list
    pa-compare run single-agent [--planners mppi] [--lambdas 0,2,5,10,15,20,40] [--runs N]
                                [--seed S] [--out DIR] [--kl-method weighted] [--config FILE]
                                [--no-record] [--record-all] [--workers N] [--dask ADDRESS] [--fresh]
    pa-compare run swap-sym|swap-unsym|double-cross|circle-N|table-1 [--lambdas 0,2.5,5] [--runs N]
                                [the same options as single-agent]
    pa-compare run t-junction|lane-merge|t-junction-3|table-2|FILE.xml [--lambdas 0,2.5,5] [--runs N] [...]
    pa-compare export t-junction|lane-merge|t-junction-3 FILE.xml      (CommonRoad XML)

``FILE.xml`` is a CommonRoad scenario (lanelets, planning problems), read with the ``commonroad``
extra; settings CommonRoad has no place for (costs, predictor, planner) come from the defaults or
``--config``.

A run writes ``DIR/results.csv`` (one row per run, appended as runs finish; an existing one is
resumed: finished runs are skipped, failed ones retried), ``DIR/summary.md`` (mean +- std per
variant), ``DIR/single-agent.png`` and ``DIR/single-agent.rrd``, and prints the summary table.
Unknown scenario or planner names exit with status 2 and list the valid names.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Sequence

from pa_compare.config import apply_overrides, load_overrides
from pa_compare.kl import MIXTURE_KL_METHODS
from pa_compare.planning import available_planners

SCENARIOS: dict[str, str] = {
    "single-agent": "one unicycle, goals A/B, observer with a wrong prior (paper Sec. 5.3)",
}
# Multi-agent swapping tasks (paper Sec. 5.4.1); "table-1" runs the paper's three tasks together.
MULTI_AGENT_SCENARIOS: dict[str, str] = {
    "swap-sym": "four unicycles on a 15 m square swap with the opposite corner (paper Table 1)",
    "swap-unsym": "four unicycles, two crossing swaps of unequal length (paper Table 1)",
    "double-cross": "four unicycles, two horizontal and two vertical crossings (paper Table 1)",
    "circle-N": "N = 2..8 unicycles on a circle swap with the antipode (scaling), e.g. circle-6",
    "table-1": "swap-sym, swap-unsym and double-cross together: the paper's Table 1",
}
# Road scenarios (paper Sec. 5.4.2); "table-2" runs both together.
ROAD_SCENARIOS: dict[str, str] = {
    "t-junction": "a minor-road vehicle turns left across a main-road vehicle's lane (paper Table 2)",
    "lane-merge": "a vehicle in an ending lane merges next to a main-lane vehicle (paper Table 2)",
    "t-junction-3": "the T-junction with oncoming traffic: the turning vehicle crosses one lane, merges into the other",
    "table-2": "t-junction and lane-merge together: the paper's Table 2",
}
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

#: What a run reports as a usage error (exit 2) instead of a traceback: bad names, numbers or files,
#: and ImportError for ``--dask`` without the Dask extra.
USAGE_ERRORS = (ValueError, OSError, KeyError, ImportError)


def _float_list(text: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def _name_list(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pa-compare", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="name the scenarios and planners")
    export = commands.add_parser("export", help="write a built-in road scenario as CommonRoad XML")
    export.add_argument("scenario", help="t-junction, lane-merge or t-junction-3")
    export.add_argument("path", type=Path, help="the .xml file to write")
    run = commands.add_parser("run", help="run an experiment and write its table, figure and recording")
    run.add_argument("scenario", help=f"one of: {', '.join([*SCENARIOS, *MULTI_AGENT_SCENARIOS, *ROAD_SCENARIOS])}")
    run.add_argument("--planners", type=_name_list, default=["mppi"], help="comma-separated planner names")
    run.add_argument("--lambdas", type=_float_list, default=None,
                     help="comma-separated predictability weights (default 0,2,5,10,15,20,40)")
    run.add_argument("--runs", type=int, default=1, help="runs per (planner, lambda); run i uses seed S+i")
    run.add_argument("--seed", type=int, default=0, help="base seed")
    run.add_argument("--out", type=Path, default=None, help="output folder (default recordings/SCENARIO)")
    run.add_argument("--kl-method", choices=MIXTURE_KL_METHODS, default=None,
                     help="mixture KL surrogate (default: the scenario's, 'weighted' for single-agent)")
    run.add_argument("--config", type=Path, default=None,
                     help="TOML file of scenario settings to override (see pa_compare/config.py)")
    run.add_argument("--no-record", action="store_true", help="skip the .rrd recording")
    run.add_argument("--record-all", action="store_true",
                     help="also record every run to its own DIR/runs/*.rrd (written by its worker)")
    run.add_argument("--workers", type=_positive_int, default=1,
                     help="runs at the same time on a local process pool (default 1: in this process)")
    run.add_argument("--dask", metavar="ADDRESS", default=None,
                     help="run on the Dask cluster whose scheduler is at ADDRESS (e.g. tcp://host:8786)")
    run.add_argument("--fresh", action="store_true",
                     help="delete DIR/results.csv first instead of resuming it")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "list":
        return _list()
    if args.command == "export":
        return _export(args)
    return _run(args)


def _list() -> int:
    print("scenarios:")
    for name, description in {**SCENARIOS, **MULTI_AGENT_SCENARIOS, **ROAD_SCENARIOS}.items():
        print(f"  {name:<14} {description}")
    print("planners:")
    for name in sorted(available_planners()):
        print(f"  {name}")
    from pa_compare.road_planning import available_road_planners

    print("road planners (t-junction, lane-merge):")
    for name in sorted(available_road_planners()):
        print(f"  {name}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from pa_compare.scenarios.swapping import is_swap_scenario

    if args.scenario == "table-1" or is_swap_scenario(args.scenario):
        return _run_multi_agent(args)
    if args.scenario in ROAD_SCENARIOS or args.scenario.endswith(".xml"):
        return _run_road(args)
    if args.scenario not in SCENARIOS:
        valid = ", ".join([*SCENARIOS, *MULTI_AGENT_SCENARIOS, *ROAD_SCENARIOS])
        print(f"error: unknown scenario {args.scenario!r}; valid scenarios: {valid}", file=sys.stderr)
        return EXIT_USAGE
    # Imported here so that `pa-compare list` answers without loading the experiment's modules.
    from pa_compare.experiments import run_single_agent_experiment
    from pa_compare.scenarios.single_agent import DEFAULT_LAMBDAS, SingleAgentScenario

    try:
        scenario = SingleAgentScenario()
        if args.config is not None:
            overrides = load_overrides(args.config)
            if "predictability_weight" in overrides.get("cost", {}):
                raise ValueError("cost.predictability_weight: set by --lambdas, not by the config file")
            scenario = apply_overrides(scenario, overrides)
        if args.kl_method is not None:
            scenario = replace(scenario, cost=replace(scenario.cost, kl_method=args.kl_method))
        outcome = run_single_agent_experiment(
            scenario, planners=args.planners, **_sweep_options(args, DEFAULT_LAMBDAS)
        )
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return _report(outcome)


def _sweep_options(args: argparse.Namespace, default_lambdas) -> dict:
    """The sweep settings every ``run`` shares (lambdas, runs, seed, output, recording, executor)."""
    return {
        "lambdas": args.lambdas if args.lambdas is not None else list(default_lambdas),
        "runs": args.runs,
        "seed": args.seed,
        "out_dir": args.out if args.out is not None else Path("recordings") / args.scenario,
        "record": not args.no_record,
        "record_all": args.record_all,
        "workers": args.workers,
        "dask_address": args.dask,
        "fresh": args.fresh,
    }


def _usage_error(error: Exception) -> int:
    # A KeyError's str() adds quotes around the message; print the message itself.
    message = error.args[0] if isinstance(error, KeyError) else error
    print(f"error: {message}", file=sys.stderr)
    return EXIT_USAGE


def _report(outcome) -> int:
    """Print an experiment's summary and files; the exit status says whether it was interrupted."""
    print(outcome.summary_markdown)
    for label, path in outcome.files.items():
        print(f"{label}: {path}")
    if outcome.interrupted:
        print("interrupted: the table and files above hold the runs that finished", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _run_multi_agent(args: argparse.Namespace) -> int:
    """``pa-compare run swap-sym|swap-unsym|double-cross|circle-N|table-1``."""
    from pa_compare.experiments_multi import run_multi_agent_experiment
    from pa_compare.scenarios.swapping import DEFAULT_LAMBDAS, TABLE_1_SCENARIOS, make_swap_scenario

    names = TABLE_1_SCENARIOS if args.scenario == "table-1" else (args.scenario,)
    try:
        scenarios = {}
        for name in names:
            scenario = make_swap_scenario(name)
            if args.config is not None:
                scenario = apply_overrides(scenario, load_overrides(args.config))
            if args.kl_method is not None:
                scenario = replace(scenario, kl_method=args.kl_method)
            scenarios[name] = scenario
        outcome = run_multi_agent_experiment(
            scenarios, planners=args.planners, **_sweep_options(args, DEFAULT_LAMBDAS)
        )
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return _report(outcome)


def _run_road(args: argparse.Namespace) -> int:
    """``pa-compare run t-junction|lane-merge|table-2``: road planners come from their own registry."""
    from pa_compare.experiments_road import run_road_experiment
    from pa_compare.scenarios.road import DEFAULT_LAMBDAS, ROAD_SCENARIOS as ROAD_NAMES, make_road_scenario

    names = ROAD_NAMES if args.scenario == "table-2" else (args.scenario,)
    try:
        if args.kl_method is not None:
            raise ValueError("--kl-method: the road predictions are single Gaussians; there is no mixture KL to choose")
        scenarios = {}
        for name in names:
            if name.endswith(".xml"):
                from pa_compare.scenarios.commonroad import load_commonroad

                scenario = load_commonroad(name)
                if args.out is None:
                    args.out = Path("recordings") / scenario.name
            else:
                scenario = make_road_scenario(name)
            if args.config is not None:
                overrides = load_overrides(args.config)
                fixed = sorted({"network", "vehicles", "source"} & set(overrides))
                if fixed:
                    raise ValueError(f"{', '.join(fixed)}: the roads and vehicles come from the scenario (or a "
                                     "CommonRoad file: pa-compare export SCENARIO FILE.xml, edit, run FILE.xml); "
                                     "a config file cannot set them")
                scenario = apply_overrides(scenario, overrides)
            scenarios[scenario.name] = scenario
        outcome = run_road_experiment(scenarios, planners=args.planners, **_sweep_options(args, DEFAULT_LAMBDAS))
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return _report(outcome)


def _export(args: argparse.Namespace) -> int:
    """``pa-compare export SCENARIO FILE.xml``: a built-in road scenario as CommonRoad XML."""
    from pa_compare.scenarios.commonroad import export_commonroad
    from pa_compare.scenarios.road import make_road_scenario

    try:
        print(f"wrote {export_commonroad(make_road_scenario(args.scenario), args.path)}")
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``pa-compare``: list what is available and run an experiment end to end.

    pa-compare list [--json]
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
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from pa_compare.core.kl import MIXTURE_KL_METHODS
from pa_compare.experiment.request import RunRequest
from pa_compare.families import FAMILIES, family_of
from pa_compare.planning.registry import available_planners, check_planners_solve, planner_entry

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

#: What a run reports as a usage error (exit 2) instead of a traceback: bad names, numbers or files,
#: and ImportError for ``--dask`` without the Dask extra.
USAGE_ERRORS = (ValueError, OSError, KeyError, ImportError)


def _float_list(text: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def _name_list(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pa-compare", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    listing = commands.add_parser(
        "list", help="name the scenarios, the planners and which families each planner solves"
    )
    listing.add_argument(
        "--json", action="store_true", help="print the scenarios and the planner x family matrix as JSON"
    )
    export = commands.add_parser("export", help="write a built-in road scenario as CommonRoad XML")
    export.add_argument("scenario", help="t-junction, lane-merge or t-junction-3")
    export.add_argument("path", type=Path, help="the .xml file to write")
    run = commands.add_parser("run", help="run an experiment and write its table, figure and recording")
    run.add_argument("scenario", help=f"one of: {', '.join(name for family in FAMILIES for name in family.scenarios)}")
    run.add_argument("--planners", type=_name_list, default=["mppi"], help="comma-separated planner names")
    run.add_argument(
        "--lambdas",
        type=_float_list,
        default=None,
        help="comma-separated predictability weights (default 0,2,5,10,15,20,40)",
    )
    run.add_argument("--runs", type=int, default=1, help="runs per (planner, lambda); run i uses seed S+i")
    run.add_argument("--seed", type=int, default=0, help="base seed")
    run.add_argument("--out", type=Path, default=None, help="output folder (default recordings/SCENARIO)")
    run.add_argument(
        "--kl-method",
        choices=MIXTURE_KL_METHODS,
        default=None,
        help="mixture KL surrogate (default: the scenario's, 'weighted' for single-agent)",
    )
    run.add_argument(
        "--config",
        type=Path,
        default=None,
        help="TOML file of scenario settings to override (see pa_compare/config.py)",
    )
    run.add_argument("--no-record", action="store_true", help="skip the .rrd recording")
    run.add_argument(
        "--record-all",
        action="store_true",
        help="also record every run to its own DIR/runs/*.rrd (written by its worker)",
    )
    run.add_argument(
        "--workers",
        type=_positive_int,
        default=1,
        help="runs at the same time on a local process pool (default 1: in this process)",
    )
    run.add_argument(
        "--dask",
        metavar="ADDRESS",
        default=None,
        help="run on the Dask cluster whose scheduler is at ADDRESS (e.g. tcp://host:8786)",
    )
    run.add_argument("--fresh", action="store_true", help="delete DIR/results.csv first instead of resuming it")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "list":
        return _list(as_json=args.json)
    if args.command == "export":
        return _export(args)
    return _run(args)


def planner_matrix() -> list[dict[str, object]]:
    """Every registered planner and the families whose problem it solves."""
    return [
        {
            "name": name,
            "families": [family.name for family in FAMILIES if family.problem_kind in planner_entry(name).kinds],
        }
        for name in sorted(available_planners())
    ]


def _list(as_json: bool = False) -> int:
    scenarios = [
        {"name": name, "family": family.name, "description": description}
        for family in FAMILIES
        for name, description in family.scenarios.items()
    ]
    planners = planner_matrix()
    if as_json:
        print(json.dumps({"scenarios": scenarios, "planners": planners}, indent=2))
        return 0
    print("scenarios:")
    for scenario in scenarios:
        print(f"  {scenario['name']:<14} {scenario['family']:<13} {scenario['description']}")
    names = [family.name for family in FAMILIES]
    print("planners (x: solves the family's problem):")
    print(f"  {'':<16}" + "".join(f"{name:<14}" for name in names))
    for planner in planners:
        marks = "".join(f"{'x' if name in planner['families'] else '-':<14}" for name in names)
        print(f"  {planner['name']:<16}{marks}{planner_entry(planner['name']).description}")
    return 0


def _run(args: argparse.Namespace) -> int:
    """``pa-compare run SCENARIO``: the family that owns the scenario runs it."""
    request = RunRequest(
        scenario=args.scenario,
        planners=tuple(args.planners),
        lambdas=args.lambdas,
        runs=args.runs,
        seed=args.seed,
        out_dir=args.out,
        kl_method=args.kl_method,
        config=args.config,
        record=not args.no_record,
        record_all=args.record_all,
        workers=args.workers,
        dask_address=args.dask,
        fresh=args.fresh,
    )
    try:
        family = family_of(args.scenario)
        # A planner that cannot solve the family's problem is refused before anything is loaded or run.
        check_planners_solve(request.planners, family.problem_kind, f"the {family.name} scenario {args.scenario!r}")
        outcome = family.run(request)
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return _report(outcome)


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


def _export(args: argparse.Namespace) -> int:
    """``pa-compare export SCENARIO FILE.xml``: a built-in road scenario as CommonRoad XML."""
    from pa_compare.families.road.commonroad import export_commonroad
    from pa_compare.families.road.scenario import make_road_scenario

    try:
        print(f"wrote {export_commonroad(make_road_scenario(args.scenario), args.path)}")
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``pa-compare``: list what is available and run an experiment end to end.

    pa-compare list [--json]
    pa-compare run single-agent [--planners mppi] [--lambdas 0,2,5,10,15,20,40] [--runs N]
                                [--seed S] [--out DIR] [--kl-method weighted] [--config FILE]
                                [--no-record] [--record-all] [--workers N] [--dask ADDRESS] [--fresh]
    pa-compare run swap-sym|swap-unsym|double-cross|circle-N|table-1 [--lambdas 0,2.5,5] [--runs N]
                                [the same options as single-agent]
    pa-compare run t-junction|lane-merge|t-junction-3|table-2|FILE.xml [--lambdas 0,2.5,5] [--runs N] [...]
    pa-compare export t-junction|lane-merge|t-junction-3 FILE.xml      (CommonRoad XML)
    pa-compare record-traffic intersection|t-junction|lane-merge [--scenes N] [--seed S] [--duration SECONDS]
                                [--out DIR]      (SUMO human-driver scenes; the ``traffic`` extra)
    pa-compare train-predictor [--data sumo|generated|DIR|FILE.npz] [--out FILE] [--seed S] [--epochs N]
                                [--scenes N]     (the learned road predictor; the ``learn`` extra)

``FILE.xml`` is a CommonRoad scenario (lanelets, planning problems), read with the ``commonroad``
extra; settings CommonRoad has no place for (costs, predictor, planner) come from the defaults or
``--config``.

A run writes ``DIR/results.csv`` (one row per run, appended as runs finish; an existing one is
resumed: finished runs are skipped, failed ones retried), ``DIR/summary.md`` (mean +- std per
variant), ``DIR/single-agent.png`` and ``DIR/single-agent.rrd``, and prints the summary table.
Every bad input is a usage error: exit status 2 and one line on stderr naming the argument (or the
config setting) and what is valid, before anything runs (no output folder is created). Counts are
whole numbers (``--runs``, ``--workers`` >= 1, ``--seed`` >= 0); ``--lambdas`` and ``--planners`` are
comma-separated lists with no empty entries (``1,,2`` is refused as a likely typo rather than read as
``1,2``) and no repeats, and every lambda is a finite number >= 0; ``--dask`` runs on the cluster's
workers, so it cannot be combined with ``--workers``. A run whose scenes were all skipped (a CommonRoad
``FILE.xml`` whose ego cannot be placed) writes ``DIR/summary.md`` with the reason, prints one line and
exits with status 3.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from pa_compare.core.kl import MIXTURE_KL_METHODS
from pa_compare.experiment.config import ConfigError
from pa_compare.experiment.request import RunRequest
from pa_compare.families import FAMILIES, family_of
from pa_compare.families.road.traffic import TRAFFIC_SCENARIOS
from pa_compare.planning.registry import available_planners, check_planners_solve, planner_entry

EXIT_USAGE = 2
EXIT_SKIPPED = 3  # nothing ran: every scene was skipped (the reason is printed and in summary.md)
EXIT_INTERRUPTED = 130

#: What a run reports as a usage error (exit 2) instead of a traceback: bad names, numbers or files,
#: and ImportError for ``--dask`` without the Dask extra.
USAGE_ERRORS = (ValueError, OSError, KeyError, ImportError)


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage block), so every usage error reads the same."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _entries(text: str, what: str) -> list[str]:
    """The comma-separated entries of ``text``: at least one, none empty, none repeated."""
    entries = [part.strip() for part in text.split(",")]
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got an empty list")
    if "" in entries:
        raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got an empty entry in {text!r}")
    return entries


def _lambda_list(text: str) -> list[float]:
    """Comma-separated predictability weights: finite numbers >= 0, each listed once."""
    values = []
    for entry in _entries(text, "numbers >= 0"):
        try:
            value = float(entry)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers >= 0, got {entry!r}") from None
        if not (math.isfinite(value) and value >= 0):
            raise argparse.ArgumentTypeError(f"every predictability weight must be a finite number >= 0, got {entry!r}")
        if value in values:
            raise argparse.ArgumentTypeError(f"{entry!r} is listed twice")
        values.append(value)
    return values


def _whole_number(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"whole number >= {minimum}"
    return parse


_positive_int = _whole_number(1)
_non_negative_int = _whole_number(0)


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value


def _name_list(text: str) -> list[str]:
    names = _entries(text, "names")
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise argparse.ArgumentTypeError(f"{', '.join(repeated)} listed twice")
    return names


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pa-compare", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    listing = commands.add_parser(
        "list", help="name the scenarios, the planners and which families each planner solves"
    )
    listing.add_argument(
        "--json", action="store_true", help="print the scenarios and the planner x family matrix as JSON"
    )
    export = commands.add_parser("export", help="write a built-in road scenario as CommonRoad XML")
    export.add_argument("scenario", help="t-junction, lane-merge or t-junction-3")
    export.add_argument("path", type=Path, help="the .xml file to write (in an existing folder)")
    export.set_defaults(export_parser=export)
    learn = commands.add_parser(
        "train-predictor",
        help="train the learned road predictor (the learn extra: torch) and write its weights",
        description="Train the learned road predictor (docs/design.md, 'Learned road predictor') on recorded scenes, "
        "report minADE/minFDE on held-out scenes against the rule-based and constant-velocity models, and write "
        "the weights (.npz) with their metadata (.json) beside them.",
    )
    learn.add_argument(
        "--data",
        default=None,
        help="sumo (default: record SUMO scenes, the traffic extra), generated (closed-loop runs of the built-in "
        "road scenarios), a folder of CommonRoad scenes with dynamic obstacles, or a scene .npz",
    )
    learn.add_argument(
        "--out", type=Path, default=None, help="weights file (default pa_compare/prediction/weights/road_mlp.npz)"
    )
    learn.add_argument("--seed", type=_non_negative_int, default=0, help="seed of the data, split and training, >= 0")
    learn.add_argument("--epochs", type=_positive_int, default=None, help="training epochs, >= 1 (default 30)")
    learn.add_argument(
        "--scenes",
        type=_positive_int,
        default=None,
        help="scenes per network (sumo, default 20) or scenario (generated)",
    )
    commands.add_parser(
        "precompile",
        help="compile the planners' numba kernels into their on-disk cache (once after installing)",
        description="Run one short episode of every compiled code path (unicycle and road MPPI with both noises, "
        "the newton game solver), nothing recorded, so that numba's cache holds every kernel and later runs, "
        "pool workers and tests load them instead of compiling (pa_compare/families/warm_up.py).",
    )
    run = commands.add_parser("run", help="run an experiment and write its table, figure and recording")
    run.add_argument("scenario", help=f"one of: {', '.join(name for family in FAMILIES for name in family.scenarios)}")
    run.add_argument("--planners", type=_name_list, default=["mppi"], help="comma-separated planner names")
    run.add_argument(
        "--lambdas",
        type=_lambda_list,
        default=None,
        help="comma-separated predictability weights, finite and >= 0 (default 0,2,5,10,15,20,40)",
    )
    run.add_argument(
        "--runs", type=_positive_int, default=1, help="runs per (planner, lambda), >= 1; run i uses seed S+i"
    )
    run.add_argument("--seed", type=_non_negative_int, default=0, help="base seed, >= 0")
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
        help="TOML file of scenario settings to override (see pa_compare/experiment/config.py)",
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
    run.add_argument(
        "--scenes",
        type=Path,
        default=None,
        metavar="DIR",
        help="table-3 only: run on every CommonRoad scene (*.xml, with its .human.json if any) under DIR "
        "instead of the held-out SUMO scenes",
    )
    run.add_argument(
        "--predictability",
        type=_name_list,
        default=["fixed"],
        help="comma-separated predictability modes: fixed (every --lambdas value), adaptive (lambda_t online; "
        "its lambda column is rho), lexicographic (its lambda column is the slack); default fixed",
    )
    run.add_argument(
        "--predictability-rho",
        type=float,
        default=None,
        help=(
            "adaptive mode: the share of the importance weight mass the KL moves, in [0, 1] (default 0.3; "
            "the gradient planners read it as the KL/task spread ratio)"
        ),
    )
    run.add_argument(
        "--predictability-slack",
        type=float,
        default=None,
        help="lexicographic mode: relative slack on the task cost, in (0, 1] (default 0.2)",
    )
    run.add_argument(
        "--game-solver",
        default=None,
        help="swapping tasks: the game prediction's solver, ipopt (default, the reference), fatrop or "
        "newton (several times faster; its Table 1 is within sampling noise of ipopt's: docs/benchmarks.md)",
    )
    run.set_defaults(run_parser=run)  # so the checks across arguments report as ``pa-compare run``
    traffic = commands.add_parser(
        "record-traffic",
        help="record SUMO human-driver traffic scenes as CommonRoad XML (the traffic extra)",
        description="Record SUMO scenes: DIR/scene_III.xml (CommonRoad: one ego planning problem, the other "
        "vehicles as dynamic obstacles) and DIR/scene_III.human.json (the ego's recorded trajectory).",
    )
    traffic.add_argument("scenario", choices=TRAFFIC_SCENARIOS, help="the SUMO network")
    traffic.add_argument("--scenes", type=_positive_int, default=1, help="scenes to record, >= 1; scene i uses (S, i)")
    traffic.add_argument("--seed", type=_non_negative_int, default=0, help="base seed, >= 0")
    traffic.add_argument(
        "--duration", type=_positive_seconds, default=60.0, help="simulated seconds per scene (default 60)"
    )
    traffic.add_argument("--out", type=Path, default=None, help="output folder (default recordings/traffic/SCENARIO)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv``; returns the exit status (2 for a usage error, also argparse's)."""
    try:
        args = _parse(argv)
    except SystemExit as exit_:  # argparse's usage errors, --help: a status to return, as for every other error
        return exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else EXIT_USAGE)
    if args.command == "list":
        return _list(as_json=args.json)
    if args.command == "export":
        return _export(args)
    if args.command == "record-traffic":
        return _record_traffic(args)
    if args.command == "train-predictor":
        return _train_predictor(args)
    if args.command == "precompile":
        from pa_compare.families.warm_up import precompile

        print(f"precompiled in {precompile():.1f} s CPU")
        return 0
    return _run(args)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    """The parsed arguments, after the checks that span several of them (``SystemExit(2)`` if bad)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.error("a command is required: list, run, export, precompile, record-traffic or train-predictor")
    if args.command == "run":
        _check_run_arguments(args.run_parser, args)
    if args.command == "export" and not args.path.parent.is_dir():
        args.export_parser.error(f"argument path: no such folder: {args.path.parent}")
    return args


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


def _check_run_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The checks of ``run``'s arguments that span more than one (argparse checks each on its own)."""
    if args.dask is not None:
        if not args.dask.strip():
            parser.error("argument --dask: expected a scheduler address such as tcp://HOST:8786, got ''")
        if args.workers != 1:
            parser.error(
                "argument --workers: not with --dask (a Dask sweep runs on the cluster's workers); leave --workers at 1"
            )
    if args.scenes is not None and args.scenario != "table-3":
        parser.error(f"argument --scenes: only table-3 runs on a folder of scenes, not {args.scenario!r}")
    if args.scenes is not None and not args.scenes.is_dir():
        parser.error(f"argument --scenes: no such folder: {args.scenes}")
    if args.config is not None and not args.config.is_file():
        what = "is a folder, not a file" if args.config.is_dir() else "no such file"
        parser.error(f"argument --config: {what}: {args.config}")
    try:
        RunRequest(
            scenario=args.scenario,
            predictability=tuple(args.predictability),
            predictability_rho=args.predictability_rho,
            predictability_slack=args.predictability_slack,
            game_solver=args.game_solver,
        )
    except ValueError as error:  # names the setting: predictability, predictability_rho, _slack or game_solver
        setting = str(error).split(":")[0].replace("_", "-")
        parser.error(f"argument --{setting}: {str(error).split(':', 1)[1].strip()}")
    if args.game_solver is not None and _family_name(args.scenario) not in (None, "swapping"):
        parser.error(f"argument --game-solver: only the swapping tasks solve a game, not {args.scenario!r}")


def _family_name(scenario: str) -> str | None:
    """The name of the family that runs ``scenario``, or ``None`` for an unknown scenario (reported later)."""
    try:
        return family_of(scenario).name
    except KeyError:
        return None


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
        predictability=tuple(args.predictability),
        predictability_rho=args.predictability_rho,
        predictability_slack=args.predictability_slack,
        scenes=args.scenes,
        game_solver=args.game_solver,
    )
    try:
        family = family_of(args.scenario)
        # A planner that cannot solve the family's problem is refused before anything is loaded or run.
        check_planners_solve(request.planners, family.problem_kind, f"the {family.name} scenario {args.scenario!r}")
        outcome = family.run(request)
    except ConfigError as error:
        return _usage_error(_config_error(error, args.config))
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return _report(outcome)


def _config_error(error: ConfigError, path: Path | None) -> Exception:
    """A config error led by ``--config FILE`` (once, whether or not the message names the file)."""
    if path is None:
        return error
    message = str(error).removeprefix(f"{path}: ")
    return ValueError(f"--config {path}: {message}")


def _usage_error(error: Exception) -> int:
    # A KeyError's str() adds quotes around the message; print the message itself.
    message = str(error.args[0] if isinstance(error, KeyError) and error.args else error)
    # One line: a multi-line message (e.g. from a library) is folded onto it.
    print(f"error: {' | '.join(line.strip() for line in message.splitlines() if line.strip())}", file=sys.stderr)
    return EXIT_USAGE


def _report(outcome) -> int:
    """Print an experiment's summary and files; the exit status says whether it was interrupted or skipped."""
    skipped = getattr(outcome, "skipped", ())
    if skipped:  # one line per skipped scene, nothing else: nothing ran
        for scene in skipped:
            print(f"skipped {scene.name}: {scene.reason} (see {outcome.files['summary']})", file=sys.stderr)
        return EXIT_SKIPPED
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


def _record_traffic(args: argparse.Namespace) -> int:
    """``pa-compare record-traffic SCENARIO``: SUMO scenes as CommonRoad XML with the ego's human trajectory."""
    from pa_compare.families.road.traffic import require_sumo
    from pa_compare.families.road.traffic.export import record_scenes, sidecar_path

    out = args.out if args.out is not None else Path("recordings") / "traffic" / args.scenario
    try:
        require_sumo()  # before any folder is made: without the extra the command only says what to install
        written = record_scenes(args.scenario, args.scenes, args.seed, out, duration_s=args.duration)
    except USAGE_ERRORS as error:
        return _usage_error(error)
    for path in written:
        print(f"wrote {path} and {sidecar_path(path).name}")
    return 0


def _train_predictor(args: argparse.Namespace) -> int:
    """``pa-compare train-predictor``: the learned road predictor's weights, from scratch."""
    from pa_compare.families.road.predictor_scenes import train_road_predictor
    from pa_compare.prediction.learned import DEFAULT_WEIGHTS

    try:
        train_road_predictor(args.data, args.out or DEFAULT_WEIGHTS, args.seed, args.epochs, args.scenes)
    except USAGE_ERRORS as error:
        return _usage_error(error)
    return 0


if __name__ == "__main__":
    sys.exit(main())

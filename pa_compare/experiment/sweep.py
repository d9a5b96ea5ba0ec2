"""Sweeps over (scenario x planner x lambda x seed), resumable, on any executor.

``run_sweep(episode, runs, results_path, metric_columns)`` runs every planned ``Run`` with a
scenario's episode function and appends each finished run's row to the results table the moment it
arrives, atomically (``pa_compare.experiment.results_store``). It is generic over scenarios: the episode
function is any picklable callable ``episode(run) -> (metrics, log)``.

- Executors: ``workers=1`` runs in this process (easy to debug); ``workers > 1`` uses a process pool
  with the ``spawn`` start method; ``dask_address`` uses a Dask ``distributed`` cluster, connected to
  (with a short timeout) before any run starts.
- Resumption: a run whose key ``(scenario, planner, lambda, seed, predictability)`` already has an ``ok`` row in the
  table is skipped; ``failed`` rows are kept as a record and their runs are retried.
- Failures: an exception in the episode becomes a ``failed`` row with the error message and NaN
  metrics, and the sweep goes on.
- Interrupt (Ctrl-C): pending runs are cancelled, the workers stopped, every finished row is kept;
  ``SweepResult.interrupted`` says so.
- Logs: an episode's log is shipped back from the worker only for runs where ``keep_log(run)`` is
  true (default: the first run of each variant), for figures and the chosen run's recording.
  ``record_run`` (e.g. ``--record-all``) instead records every run inside its worker.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pa_compare.core.validation import check_integer, check_non_negative
from pa_compare.costs.predictability_modes import FIXED, PredictabilityMode, check_mode_kind, check_slack
from pa_compare.experiment.executors import make_executor
from pa_compare.experiment.progress import ProgressReporter, SweepProgress, estimate_time_left_s
from pa_compare.experiment.results import ERROR_COLUMN, STATUS_COLUMN, STATUS_FAILED, STATUS_OK, result_columns
from pa_compare.experiment.results_store import ResultsStore
from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import check_planners_solve, uses_predictability_weight

RunKey = tuple[str, str, float, int, str]


@dataclass(frozen=True)
class Run:
    """One episode to run.

    Attributes:
        scenario: the CLI scenario name, e.g. ``"single-agent"``, ``"swap-sym"``.
        planner: a registered planner name.
        predictability_weight: lambda, the weight of the KL term (>= 0).
        seed: the run's random seed.
        run_index: which repetition of its (scenario, planner, lambda) variant this is, from 0.
        predictability: the predictability mode (``pa_compare.costs.predictability_modes``):
            ``fixed`` (default; ``predictability_weight`` is lambda), ``adaptive``
            (``predictability_weight`` is rho) or ``lexicographic`` (``predictability_weight`` is the slack).
    """

    scenario: str
    planner: str
    predictability_weight: float
    seed: int
    run_index: int
    predictability: str = "fixed"

    def __post_init__(self) -> None:
        if not self.scenario:
            raise ValueError("scenario: must be a non-empty name")
        if not self.planner:
            raise ValueError("planner: must be a non-empty name")
        check_non_negative("predictability_weight", self.predictability_weight)
        check_integer("seed", self.seed, minimum=-(2**63))
        check_integer("run_index", self.run_index, minimum=0)
        check_mode_kind(self.predictability)
        if self.predictability == "lexicographic":
            check_slack(self.predictability_weight)

    @property
    def mode(self) -> PredictabilityMode:
        """The run's ``PredictabilityMode`` (its parameter is ``predictability_weight``)."""
        return PredictabilityMode.for_run(self.predictability, self.predictability_weight)

    @property
    def variant_planner(self) -> str:
        """The planner's name in labels, recordings and summaries: ``mppi``, or ``mppi-adaptive``
        for a non-fixed mode."""
        return self.planner if self.predictability == "fixed" else f"{self.planner}-{self.predictability}"

    def key(self) -> RunKey:
        """What identifies a finished run in a results table (used to skip it on resume)."""
        return (self.scenario, self.planner, float(self.predictability_weight), int(self.seed), self.predictability)

    def key_row(self) -> dict[str, object]:
        """The key columns of this run's results row."""
        return {
            "scenario": self.scenario,
            "planner": self.planner,
            "lambda": float(self.predictability_weight),
            "predictability": self.predictability,
            "seed": int(self.seed),
            "run_index": int(self.run_index),
        }


#: Simulates one run inside a worker: returns (metrics row without the key columns, episode log).
#: Must be picklable: a module-level function or a ``functools.partial`` of one.
EpisodeFunction = Callable[[Run], tuple[dict[str, object], object]]
#: Records one finished run inside its worker: ``record_run(run, metrics, log)``. Picklable.
RunRecorder = Callable[[Run, dict[str, object], object], object]


def first_run_of_variant(run: Run) -> bool:
    """The default ``keep_log``: the first run of every (scenario, planner, lambda) variant."""
    return run.run_index == 0


def plan_runs(
    scenario: str,
    planners: Sequence[str],
    lambdas: Sequence[float],
    runs: int,
    seed: int,
    kind: ProblemKind,
    modes: Sequence[PredictabilityMode] = (FIXED,),
) -> list[Run]:
    """Every (planner, lambda, mode, run) combination of one scenario; run ``i`` uses seed ``seed + i``.

    Every planner must solve ``kind``, the scenario's problem (else ``UnsupportedPlannerError``, naming
    those that do). Planners that do not read lambda (``uses_predictability_weight``) get one lambda, 0,
    and only the fixed mode. The fixed mode runs every lambda; a non-fixed mode runs once per planner
    and run, at its own parameter (adaptive: rho, lexicographic: the slack), which fills the
    ``lambda`` column.
    """
    check_planners_solve(planners, kind, f"scenario {scenario!r}")
    if runs < 1:
        raise ValueError(f"runs: must be >= 1, got {runs}")
    for value in lambdas:
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"lambdas: every predictability weight must be finite and >= 0, got {value}")
    planned = []
    for planner in planners:
        reads_lambda = uses_predictability_weight(planner)
        for mode in modes:
            if mode.is_fixed:
                # A planner that ignores lambda (e.g. legibility) runs once, at lambda = 0.
                values = lambdas if reads_lambda else (0.0,)
            elif not reads_lambda:
                continue
            else:
                values = (mode.parameter,)
            planned += [
                Run(scenario, planner, float(value), seed + index, index, mode.kind)
                for value in values
                for index in range(runs)
            ]
    keys = [run.key() for run in planned]
    if len(set(keys)) != len(keys):
        raise ValueError("planners, lambdas, predictability: a planner, a lambda or a mode is listed twice")
    return planned


@dataclass(frozen=True)
class RunOutcome:
    """What a worker sends back for one run: its metrics or its error, its log if asked for."""

    run: Run
    metrics: dict[str, object] | None
    error: str | None
    log: object | None
    seconds: float


@dataclass(frozen=True)
class RunTask:
    """The picklable job every executor runs: the episode, then the optional recording, never raising."""

    episode: EpisodeFunction
    record_run: RunRecorder | None = None

    def __call__(self, run: Run, ship_log: bool) -> RunOutcome:
        started = time.perf_counter()
        try:
            metrics, log = self.episode(run)
            if self.record_run is not None:
                self.record_run(run, metrics, log)
        except Exception as error:  # a failed run is a result, not the end of the sweep
            return RunOutcome(run, None, describe_error(error), None, time.perf_counter() - started)
        return RunOutcome(run, metrics, None, log if ship_log else None, time.perf_counter() - started)

    @staticmethod
    def crashed(run: Run, error: BaseException) -> RunOutcome:
        """The outcome of a run whose worker process died (a segfault, an out-of-memory kill)."""
        return RunOutcome(run, None, f"worker died: {describe_error(error)}", None, 0.0)


def describe_error(error: BaseException) -> str:
    """One line: the exception type and message, and where it was raised (file:line in function)."""
    message = " ".join(str(error).split()) or "(no message)"
    frames = traceback.extract_tb(error.__traceback__)
    where = f" [at {Path(frames[-1].filename).name}:{frames[-1].lineno} in {frames[-1].name}]" if frames else ""
    return f"{type(error).__name__}: {message}{where}"


@dataclass
class SweepResult:
    """What a sweep produced.

    Attributes:
        rows: one row per planned run that has a row (finished now or by an earlier invocation), in
            the planned order, as read back from the results table; interrupted runs have none.
        logs: episode logs of the runs of this invocation with ``keep_log(run)`` true that succeeded.
        skipped: planned runs already finished (``ok``) in the table before this invocation.
        failed: runs of this invocation that failed.
        interrupted: the sweep was stopped by a ``KeyboardInterrupt``.
    """

    rows: list[dict[str, object]] = field(default_factory=list)
    logs: dict[Run, object] = field(default_factory=dict)
    skipped: int = 0
    failed: int = 0
    interrupted: bool = False


def run_sweep(
    episode: EpisodeFunction,
    runs: Sequence[Run],
    results_path: Path,
    metric_columns: Sequence[str],
    *,
    workers: int = 1,
    dask_address: str | None = None,
    keep_log: Callable[[Run], bool] = first_run_of_variant,
    progress: ProgressReporter | None = None,
    record_run: RunRecorder | None = None,
    dask_connect_timeout_s: float = 5.0,
) -> SweepResult:
    """Run every planned run not yet finished in ``results_path``, appending each row as it arrives.

    Args:
        episode: picklable ``episode(run) -> (metrics, log)``; ``metrics`` has exactly
            ``metric_columns`` as keys.
        runs: the planned runs; their keys must be unique.
        results_path: the results CSV, created or resumed (its header must match).
        metric_columns: the metric column names, in table order.
        workers: 1 runs in this process, more uses a spawn process pool of that size.
        dask_address: a Dask scheduler address; the runs then go to that cluster.
        keep_log: which runs ship their episode log back to this process (``SweepResult.logs``).
        progress: told when the sweep starts and after every finished run (``pa_compare.experiment.progress``).
        record_run: picklable ``record_run(run, metrics, log)`` called inside the worker after each
            successful episode; an exception in it fails the run.
        dask_connect_timeout_s: how long to try to reach the Dask scheduler before giving up (s).

    Raises:
        ValueError: duplicate run keys, a results table of another shape.
        ConnectionError: the Dask scheduler cannot be reached or has no workers (before any run).
    """
    keys = [run.key() for run in runs]
    if len(set(keys)) != len(keys):
        raise ValueError("runs: two planned runs have the same (scenario, planner, lambda, seed, predictability)")
    columns = result_columns(metric_columns)
    result = SweepResult()
    with ResultsStore(results_path, columns) as store:
        finished = {_row_key(row): row for row in store.existing_rows if row[STATUS_COLUMN] == STATUS_OK}
        rows_by_key: dict[RunKey, dict[str, object]] = {key: finished[key] for key in keys if key in finished}
        to_run = [run for run in runs if run.key() not in finished]
        result.skipped = len(runs) - len(to_run)
        executor = outcomes = None
        if not to_run and progress is not None:
            progress.started(len(runs), result.skipped, 0, "")
        try:
            if to_run:
                # Inside the try: a Ctrl-C while connecting to Dask is an interrupt like any other.
                executor = make_executor(workers, dask_address, dask_connect_timeout_s)
                if progress is not None:
                    where = _describe_executor(workers, dask_address, executor.worker_count)
                    progress.started(len(runs), result.skipped, executor.worker_count, where)
                jobs = [(run, bool(keep_log(run))) for run in to_run]
                outcomes = executor.outcomes(RunTask(episode, record_run), jobs)
                started = time.perf_counter()
                run_seconds: list[float] = []
                for outcome in outcomes:
                    row = store.append(_row(outcome, metric_columns))
                    rows_by_key[outcome.run.key()] = row
                    if row[STATUS_COLUMN] != STATUS_OK:
                        result.failed += 1
                    elif outcome.log is not None:
                        result.logs[outcome.run] = outcome.log
                    run_seconds.append(outcome.seconds)
                    if progress is not None:
                        progress.finished(
                            _progress(
                                result, rows_by_key, runs, outcome, row, run_seconds, executor.worker_count, started
                            )
                        )
        except KeyboardInterrupt:
            result.interrupted = True
        finally:
            if outcomes is not None:
                outcomes.close()  # cancels what has not started and stops the workers
            if executor is not None:
                executor.close()
    result.rows = [rows_by_key[key] for key in keys if key in rows_by_key]
    # Logs in the planned order too, so figures and recordings do not depend on the executor.
    order = {run: index for index, run in enumerate(runs)}
    result.logs = dict(sorted(result.logs.items(), key=lambda item: order[item[0]]))
    return result


def _row_key(row: Mapping[str, object]) -> RunKey:
    return (
        str(row["scenario"]),
        str(row["planner"]),
        float(row["lambda"]),
        int(row["seed"]),
        str(row.get("predictability", "fixed")),
    )


def _row(outcome: RunOutcome, metric_columns: Sequence[str]) -> dict[str, object]:
    """The full results row of one outcome; a metrics dict of the wrong shape fails the run."""
    error, metrics = outcome.error, outcome.metrics
    if metrics is not None:
        missing = [name for name in metric_columns if name not in metrics]
        unexpected = [name for name in metrics if name not in metric_columns]
        if missing or unexpected:
            error = f"episode returned the wrong metrics: missing {missing}, unexpected {unexpected}"
    if error is not None:
        return {
            **outcome.run.key_row(),
            STATUS_COLUMN: STATUS_FAILED,
            **{name: float("nan") for name in metric_columns},
            ERROR_COLUMN: error,
        }
    return {
        **outcome.run.key_row(),
        STATUS_COLUMN: STATUS_OK,
        **{name: metrics[name] for name in metric_columns},
        ERROR_COLUMN: "",
    }


def _progress(
    result: SweepResult,
    rows_by_key: Mapping[RunKey, object],
    runs: Sequence[Run],
    outcome: RunOutcome,
    row: Mapping[str, object],
    run_seconds: Sequence[float],
    worker_count: int,
    started: float,
) -> SweepProgress:
    done = len(rows_by_key)
    mean_seconds = sum(run_seconds) / len(run_seconds)
    return SweepProgress(
        done=done,
        total=len(runs),
        failed=result.failed,
        run=outcome.run,
        row=row,
        run_seconds=outcome.seconds,
        elapsed_s=time.perf_counter() - started,
        time_left_s=estimate_time_left_s(len(runs) - done, mean_seconds, worker_count),
    )


def _describe_executor(workers: int, dask_address: str | None, worker_count: int) -> str:
    if dask_address is not None:
        return f"on the Dask cluster at {dask_address} ({worker_count} worker threads)"
    if workers == 1:
        return "in this process"
    return f"on {workers} worker processes"


def kept_logs(
    episode: EpisodeFunction,
    result: SweepResult,
    runs: Sequence[Run],
    keep_log: Callable[[Run], bool] = first_run_of_variant,
) -> dict[Run, object]:
    """Logs of every ``ok`` run with ``keep_log(run)``, in the planned order.

    Runs that an earlier invocation finished have no log in ``result``; they are simulated again
    here, in this process (same run, same seed: the same episode), so a resumed sweep still draws
    its figure and recording.
    """
    ok = {_row_key(row) for row in result.rows if row[STATUS_COLUMN] == STATUS_OK}
    logs: dict[Run, object] = {}
    for run in runs:
        if keep_log(run) and run.key() in ok:
            logs[run] = result.logs[run] if run in result.logs else episode(run)[1]
    return logs

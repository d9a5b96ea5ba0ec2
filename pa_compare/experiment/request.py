"""What a user asked ``pa-compare run`` for, independent of the command line that carried it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pa_compare.costs.predictability_modes import PredictabilityMode, check_mode_kind, mode_parameter


@dataclass(frozen=True)
class RunRequest:
    """One ``pa-compare run``: the scenario name and the sweep settings every family shares.

    Attributes:
        scenario: the CLI scenario name (``single-agent``, ``table-1``, ``FILE.xml``, ...).
        planners: planner names.
        lambdas: predictability weights, or ``None`` for the family's default sweep.
        runs, seed: runs per (planner, lambda); run ``i`` uses seed ``seed + i``.
        out_dir: output folder, or ``None`` for ``recordings/<scenario>``.
        kl_method: mixture KL surrogate, or ``None`` for the scenario's own.
        config: a TOML file of scenario settings to override, or ``None``.
        record, record_all: write the per-scenario ``.rrd``; also one ``.rrd`` per run.
        workers, dask_address: where the runs execute.
        fresh: delete an existing ``results.csv`` first instead of resuming it.
        predictability: the predictability modes to run (``fixed``, ``adaptive``, ``lexicographic``;
            ``pa_compare.costs.predictability_modes``): fixed runs every lambda, the others once each.
        predictability_rho: adaptive's rho (None: ``DEFAULT_RHO``); only with the adaptive mode.
        predictability_slack: lexicographic's slack in (0, 1] (None: ``DEFAULT_SLACK``); only with
            the lexicographic mode.
        scenes: ``table-3`` only: a folder of CommonRoad scenes to run instead of the held-out SUMO ones.
        game_solver: the swapping tasks only: the game-theoretic prediction's solver (``GameConfig.solver``,
            one of ``GAME_SOLVERS``), set after ``config``; ``None``: the scenario's (``"ipopt"``, the
            reference, unless ``config`` says otherwise).
    """

    scenario: str
    planners: Sequence[str] = ("mppi",)
    lambdas: Sequence[float] | None = None
    runs: int = 1
    seed: int = 0
    out_dir: Path | None = None
    kl_method: str | None = None
    config: Path | None = None
    record: bool = True
    record_all: bool = False
    workers: int = 1
    dask_address: str | None = None
    fresh: bool = False
    predictability: Sequence[str] = ("fixed",)
    predictability_rho: float | None = None
    predictability_slack: float | None = None
    scenes: Path | None = None
    game_solver: str | None = None

    def __post_init__(self) -> None:
        self.predictability_modes()  # raises naming the bad setting
        if self.game_solver is not None:
            # Imported here: the game module loads CasADi and numba, which no other request needs.
            from pa_compare.prediction.game import GAME_SOLVERS

            if self.game_solver not in GAME_SOLVERS:
                raise ValueError(f"game_solver: unknown solver {self.game_solver!r}; valid: {', '.join(GAME_SOLVERS)}")

    def predictability_modes(self) -> tuple[PredictabilityMode, ...]:
        """The requested modes with their parameters; ``ValueError`` naming the setting if bad."""
        kinds = tuple(self.predictability)
        if not kinds:
            raise ValueError("predictability: name at least one mode (fixed, adaptive, lexicographic)")
        for kind in kinds:
            check_mode_kind(kind)
        if len(set(kinds)) != len(kinds):
            raise ValueError(f"predictability: a mode is listed twice in {', '.join(kinds)}")
        if self.predictability_rho is not None and "adaptive" not in kinds:
            raise ValueError("predictability_rho: only the adaptive mode has a rho; add adaptive to --predictability")
        if self.predictability_slack is not None and "lexicographic" not in kinds:
            raise ValueError(
                "predictability_slack: only the lexicographic mode has a slack; add lexicographic to --predictability"
            )
        return tuple(
            PredictabilityMode.for_run(kind, mode_parameter(kind, self.predictability_rho, self.predictability_slack))
            if kind != "fixed"
            else PredictabilityMode()
            for kind in kinds
        )

    def sweep_options(self, default_lambdas: Sequence[float], default_out: str | None = None) -> dict[str, Any]:
        """Keyword arguments of the families' ``run_*_experiment`` functions."""
        return {
            "planners": list(self.planners),
            "lambdas": list(self.lambdas) if self.lambdas is not None else list(default_lambdas),
            "runs": self.runs,
            "seed": self.seed,
            "out_dir": self.out_dir
            if self.out_dir is not None
            else Path("recordings") / (default_out or self.scenario),
            "record": self.record,
            "record_all": self.record_all,
            "workers": self.workers,
            "dask_address": self.dask_address,
            "fresh": self.fresh,
            "modes": self.predictability_modes(),
        }

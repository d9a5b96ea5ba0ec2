"""Paper Table 3, our version (docs/design.md, "Table 3: the ego among recorded human drivers").

The paper replays Waymo scenes (every other agent follows its log, non-reactive) and plans the ego with MPPI
and the learned multi-modal DIPP predictor, lambda = 0, 75, 120, scoring collisions, progress, acceleration
and the L2 distance to the human driver. Here:

- scenes: held-out SUMO human-model scenes (``pa-compare record-traffic``), recorded on first use with the
  ``traffic`` extra from ``TABLE_3_SEED`` (the predictor was trained on seed 0's scenes, so none of these was
  seen) and cached under ``recordings/.table-3-scenes/``; or ``--scenes DIR``: every ``*.xml`` under a folder
  (a ``FILE.human.json`` beside it, if any, gives the human reference and the vehicles that enter later);
- the ego: the scene's one planning problem, starting exactly at its recorded state (no start perturbation:
  runs differ by MPPI's seed only, as the paper's 30 iterations did); episodes are capped at
  ``TABLE_3_MAX_TIME_S`` (the human reference covers them);
- the others: replayed, non-reactive: the XML's dynamic obstacles (every vehicle of the scene, each with its
  own time window) and the few the sidecar keeps (recorded at one step only; in scenes recorded before the
  XML held late vehicles, the sidecar's ``entering``), each absent before its first and after its last
  recorded step;
- the predictor: the learned one (``[predictor] model = "learned"``), unless ``--config`` picks another;
- lambda: ``TABLE_3_LAMBDAS``, set the paper's way (its footnote: "the large lambda values respond to the
  magnitude of the planning cost function and the prediction model"): ``calibrate_lambda`` measures, at
  lambda = 0, the spread of the task cost and of the (unweighted) KL over MPPI's logged samples, and
  ``lambda*`` = median spread ratio; the two larger values are ``lambda*`` and ``1.6 lambda*`` (the paper's
  75 and 120 = 1.6 x 75), rounded.

Metrics (``TABLE_3_METRICS``): collision with a replayed vehicle, progress along the route (m), mean |acc|,
mean |lat acc|, mean |jerk| (``|d acc / dt|``), human L2 (the mean distance between the ego's executed
positions and the human's at the same steps, over the steps the human was recorded), and the road metrics.
A scene whose ego cannot be placed (no lane, a start overlapping another vehicle, a goal off the lanes) or
that does not load is skipped with its reason, listed in ``summary.md``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from pa_compare.core.types import RoadEpisodeLog
from pa_compare.costs.road import RoadCostConfig
from pa_compare.experiment.results import summarise, summary_cell
from pa_compare.experiment.runner import ExperimentOutcome, ExperimentParts, Row, run_experiment, sweep_title
from pa_compare.experiment.settings import settings_of
from pa_compare.experiment.sweep import Run
from pa_compare.families.road.metrics import accelerations, road_metrics
from pa_compare.families.road.scenario import ReplayedVehicle, RoadScenario
from pa_compare.prediction.road import RoadPredictorConfig

TABLE_3_SEED = 7  # the held-out scenes' recording seed (training used 0)
TABLE_3_NETWORKS: tuple[str, ...] = ("intersection", "t-junction", "lane-merge")
TABLE_3_SCENES_PER_NETWORK = 2
TABLE_3_MAX_TIME_S = 12.0
#: The task cost's target speed (m/s): the SUMO networks' speed limit (50 km/h, ``traffic.networks.SPEED_LIMIT_MPS``),
#: what the paper's reference-tracking MPPI tracks too (the speed limit); the built-in scenarios' 6 m/s would
#: make the ego crawl behind the humans it should imitate.
TABLE_3_TARGET_SPEED_MPS = 13.89
#: lambda = 0 and the two calibrated values (docs/design.md, "Table 3": lambda* = 0.068 measured -> 0.07, 1.6 x -> 0.11).
TABLE_3_LAMBDAS: tuple[float, ...] = (0.0, 0.07, 0.11)
PAPER_TABLE_3_LAMBDAS: tuple[float, ...] = (0.0, 75.0, 120.0)
#: The paper's Table 3 per scenario: label -> (mean, std or None) per lambda 0, 75, 120.
PAPER_TABLE_3: dict[str, dict[str, tuple[tuple[float, float | None], ...]]] = {
    "Crossing1": {
        "Col (%)": ((43.3, None), (0.0, None), (0.0, None)),
        "Dist (m)": ((74.540, 1.928), (68.353, 0.982), (55.796, 1.321)),
        "Acc (m/s^2)": ((1.085, 0.121), (0.681, 0.025), (0.472, 0.035)),
        "Lat acc (m/s^2)": ((1.615, 0.578), (0.412, 0.044), (0.149, 0.025)),
        "L2 (m)": ((4.101, 0.532), (3.358, 0.221), (2.554, 0.053)),
    },
    "Crossing2": {
        "Col (%)": ((86.6, None), (0.0, None), (23.3, None)),
        "Dist (m)": ((75.843, 4.803), (55.353, 1.403), (37.518, 12.954)),
        "Acc (m/s^2)": ((1.418, 0.099), (0.957, 0.091), (1.534, 0.736)),
        "Lat acc (m/s^2)": ((2.121, 0.295), (0.314, 0.036), (0.227, 0.084)),
        "L2 (m)": ((12.707, 1.112), (4.603, 1.246), (2.947, 3.206)),
    },
    "Intersection": {
        "Col (%)": ((26.6, None), (0.0, None), (0.0, None)),
        "Dist (m)": ((69.747, 4.794), (72.700, 0.115), (71.885, 0.227)),
        "Acc (m/s^2)": ((1.450, 0.153), (0.709, 0.029), (0.613, 0.043)),
        "Lat acc (m/s^2)": ((1.817, 0.782), (0.493, 0.075), (0.304, 0.026)),
        "L2 (m)": ((24.808, 3.632), (24.618, 1.036), (19.900, 0.733)),
    },
    "Emergency": {
        "Col (%)": ((53.3, None), (0.0, None), (0.0, None)),
        "Dist (m)": ((61.377, 20.244), (68.883, 0.525), (60.058, 0.797)),
        "Acc (m/s^2)": ((1.258, 0.175), (0.763, 0.010), (0.581, 0.019)),
        "Lat acc (m/s^2)": ((0.882, 0.141), (0.365, 0.031), (0.184, 0.016)),
        "L2 (m)": ((8.631, 5.877), (1.961, 0.069), (1.515, 0.091)),
    },
}

#: The paper-layout rows: metric -> (label, scale); collisions in percent of runs.
TABLE_3_ROWS: dict[str, tuple[str, float]] = {
    "collision": ("Col (%)", 100.0),
    "progress_m": ("Dist (m)", 1.0),
    "mean_abs_acc": ("Acc (m/s^2)", 1.0),
    "mean_abs_lat_acc": ("Lat acc (m/s^2)", 1.0),
    "human_l2_m": ("L2 (m)", 1.0),
    "mean_abs_jerk": ("Jerk (m/s^3)", 1.0),
    "mean_acc": ("Acc signed (m/s^2)", 1.0),
    "min_gap_m": ("Min gap (m)", 1.0),
    "reached_fraction": ("Reached goal (%)", 100.0),
    "mean_prediction_kl": ("Mean KL", 1.0),
}
TABLE_3_METRICS: tuple[str, ...] = (
    "collision",
    "progress_m",
    "mean_abs_acc",
    "mean_abs_lat_acc",
    "human_l2_m",
    "mean_abs_jerk",
    "mean_acc",
    "min_gap_m",
    "reached_fraction",
    "mean_prediction_kl",
    "distance_m",
    "deadlock",
    "planner_failures",
    "median_solve_time_ms",
)
_SAFE = re.compile(r"[^A-Za-z0-9_\-]+")


# ---------------------------------------------------------------------------------------------- metrics


def human_l2_m(positions: np.ndarray, human: np.ndarray | None) -> float:
    """Mean distance (m) between executed ``(T + 1, 2)`` positions and the human's ``(T' , 2)`` at the same
    steps (NaN rows: not recorded there; steps past either's end are skipped); NaN without a reference."""
    if human is None:
        return float("nan")
    count = min(len(positions), len(human))
    gaps = np.linalg.norm(np.asarray(positions)[:count] - np.asarray(human)[:count], axis=-1)
    gaps = gaps[np.isfinite(gaps)]
    return float(np.mean(gaps)) if gaps.size else float("nan")


def jerks(log: RoadEpisodeLog) -> np.ndarray:
    """``(T - 1, N)`` executed jerk ``d acc / dt`` (m/s^3)."""
    return np.diff(accelerations(log), axis=0) / log.dt_s


def mean_abs_jerk(log: RoadEpisodeLog) -> float:
    values = jerks(log)
    return float(np.mean(np.abs(values))) if values.size else float("nan")


def progress_m(log: RoadEpisodeLog) -> float:
    """Distance along the route (m): arc-length progress from start to end, averaged over the planned vehicles."""
    return float(np.mean(log.progress_m[-1] - log.progress_m[0]))


# ---------------------------------------------------------------------------------------------- scenes


@dataclass(frozen=True)
class Table3Scene:
    """A loaded scene: the scenario (ego planned, others replayed) and the ego's human positions
    ``(T + 1, 2)`` per episode step (NaN where not recorded), or ``None`` without a sidecar."""

    scenario: RoadScenario
    human: np.ndarray | None
    source: str


@dataclass(frozen=True)
class SkippedScene:
    name: str
    reason: str


@dataclass(frozen=True)
class Table3Log:
    """One run's episode plus what ``RoadEpisodeLog`` has no place for: the human reference and the learned
    model's modes of the ego (``(T, M, H, 2)`` means, ``(T, M)`` weights; empty for single-mode models)."""

    log: RoadEpisodeLog
    human: np.ndarray | None
    mode_means: np.ndarray
    mode_weights: np.ndarray


def sidecar_path(xml: Path) -> Path:
    return xml.with_name(xml.stem + ".human.json")


def read_sidecar(xml: Path) -> dict | None:
    path = sidecar_path(xml)
    return json.loads(path.read_text()) if path.is_file() else None


#: Sidecar keys of vehicles that are not in the XML, and the prefix of their names: format 1's vehicles
#: entering after step 0, format 2's vehicles recorded at one step of the scene (``traffic.export``).
SIDECAR_VEHICLES = {"entering": "entering_", "not_in_xml": "sidecar_"}


def entering_vehicles(sidecar: Mapping, length_m: float = 4.5, width_m: float = 1.8) -> tuple[ReplayedVehicle, ...]:
    """The sidecar's vehicles that are not in the XML (``SIDECAR_VEHICLES``), as replayed vehicles absent
    before their first and after their last step (4.5 m x 1.8 m, SUMO's car; ``traffic.demand.VEHICLE_LENGTH_M``)."""
    replayed = []
    tracks = [
        (prefix, sumo_id, track)
        for key, prefix in SIDECAR_VEHICLES.items()
        for sumo_id, track in sidecar.get(key, {}).items()
    ]
    for prefix, sumo_id, track in tracks:
        steps = np.asarray(track["time_step"], dtype=int)
        if steps.size == 0:
            continue
        keep = np.concatenate(([True], np.diff(steps) == 1)).cumprod().astype(bool)  # the consecutive run
        states = np.column_stack([np.asarray(track[key], dtype=float) for key in ("x", "y", "yaw", "v")])[keep]
        name = prefix + _SAFE.sub("_", str(sumo_id))
        replayed.append(ReplayedVehicle(name, length_m, width_m, states, first_step=int(steps[0])))
    return tuple(replayed)


def human_positions(sidecar: Mapping | None, steps: int) -> np.ndarray | None:
    """``(steps + 1, 2)`` the ego's recorded positions per episode step (NaN where not recorded)."""
    if sidecar is None:
        return None
    ego = sidecar["ego"]
    human = np.full((steps + 1, 2), np.nan)
    for step, x, y in zip(ego["time_step"], ego["x"], ego["y"]):
        if 0 <= int(step) <= steps:
            human[int(step)] = (x, y)
    return human


def scene_name(xml: Path, root: Path) -> str:
    relative = xml.relative_to(root).with_suffix("")
    return _SAFE.sub("_", "-".join(relative.parts))


def load_scene(xml: Path, name: str, overrides: Mapping | None = None, max_time_s: float = TABLE_3_MAX_TIME_S):
    """``Table3Scene`` of ``xml`` (raises ``ValueError``/``RoadError`` saying why it cannot be used)."""
    from pa_compare.experiment.config import apply_overrides
    from pa_compare.families.road.commonroad import load_commonroad

    sidecar = read_sidecar(xml)
    extra = entering_vehicles(sidecar) if sidecar is not None else ()
    scenario = load_commonroad(
        xml,
        name=name,
        extra_replayed=extra,
        predictor=RoadPredictorConfig(model="learned"),
        cost=RoadCostConfig(target_speed_mps=TABLE_3_TARGET_SPEED_MPS),
        start_progress_std_m=0.0,
        start_lateral_std_m=0.0,
        start_heading_std_rad=0.0,
        start_speed_std_mps=0.0,
    )
    if len(scenario.vehicles) != 1:
        raise ValueError(f"{xml}: {len(scenario.vehicles)} planning problems; Table 3 plans one ego")
    if overrides:
        scenario = apply_overrides(scenario, dict(overrides))
    if scenario.max_time_s > max_time_s:
        scenario = replace(scenario, max_time_s=max_time_s)
    return Table3Scene(scenario, human_positions(sidecar, scenario.num_steps), str(xml))


def load_scenes(folder: Path, overrides: Mapping | None = None, max_time_s: float = TABLE_3_MAX_TIME_S):
    """Every ``*.xml`` under ``folder`` (sorted): ``({name: Table3Scene}, [SkippedScene])``."""
    folder = Path(folder)
    scenes, skipped = {}, []
    files = sorted(folder.rglob("*.xml"))
    if not files:
        raise ValueError(f"--scenes: no CommonRoad scene (*.xml) under {folder}")
    for xml in files:
        name = scene_name(xml, folder)
        try:
            scenes[name] = load_scene(xml, name, overrides, max_time_s)
        except (ValueError, OSError) as error:  # RoadError and CommonRoadError are ValueErrors
            reason = str(error).replace(str(xml) + ": ", "").replace("\n", " ")
            skipped.append(SkippedScene(name, reason))
    return scenes, skipped


def held_out_scenes(cache_root: Path = Path("recordings") / ".table-3-scenes") -> Path:
    """The held-out SUMO scenes' folder, recorded on first use (the ``traffic`` extra) and cached."""
    folder = Path(cache_root) / f"seed-{TABLE_3_SEED}-{TABLE_3_SCENES_PER_NETWORK}"
    stamp = folder / "complete.json"
    if stamp.is_file():
        return folder
    from pa_compare.families.road.traffic.export import record_scenes

    for network in TABLE_3_NETWORKS:
        record_scenes(network, TABLE_3_SCENES_PER_NETWORK, TABLE_3_SEED, folder / network)
    stamp.write_text(
        json.dumps({"seed": TABLE_3_SEED, "networks": TABLE_3_NETWORKS, "scenes": TABLE_3_SCENES_PER_NETWORK}) + "\n"
    )
    return folder


# ---------------------------------------------------------------------------------------------- episodes


def run_table_3_episode(run: Run, scenes: Mapping[str, Table3Scene]) -> tuple[dict[str, object], Table3Log]:
    from pa_compare.families.road.closed_loop import simulate_road
    from pa_compare.families.road.episode import make_vehicle_planners

    scene = scenes[run.scenario]
    scenario = scene.scenario
    planners = make_vehicle_planners(scenario, run.planner, run.predictability_weight, run.seed, run.predictability)
    modes, weights = [], []

    def on_step(step, joint, predictions, plans) -> None:
        if getattr(predictions, "all_mode_means", None) is not None:
            modes.append(predictions.all_mode_means[0])
            weights.append(predictions.mode_weights[0])

    log = simulate_road(scenario, planners, scenario.initial_states(run.seed), on_step=on_step)
    metrics = table_3_metrics(log, scene.human)
    horizon = scenario.horizon_steps
    mode_means = np.array(modes) if modes else np.zeros((0, 0, horizon, 2))
    mode_weights = np.array(weights) if weights else np.zeros((0, 0))
    return metrics, Table3Log(log, scene.human, mode_means, mode_weights)


def table_3_metrics(log: RoadEpisodeLog, human: np.ndarray | None) -> dict[str, object]:
    metrics: dict[str, object] = dict(road_metrics(log))
    metrics["progress_m"] = progress_m(log)
    metrics["mean_abs_jerk"] = mean_abs_jerk(log)
    metrics["human_l2_m"] = human_l2_m(log.states[:, 0, :2], human)
    return {name: metrics[name] for name in TABLE_3_METRICS}


# ---------------------------------------------------------------------------------------------- the command


def run_table_3_command(request) -> ExperimentOutcome:
    """``pa-compare run table-3 [--scenes DIR]``."""
    from pa_compare.experiment.config import load_overrides

    if request.kl_method is not None:
        raise ValueError("--kl-method: the road predictions are single Gaussians; there is no mixture KL to choose")
    overrides = load_overrides(request.config) if request.config is not None else None
    if overrides:
        fixed = sorted({"network", "vehicles", "source", "replayed"} & set(overrides))
        if fixed:
            raise ValueError(
                f"{', '.join(fixed)}: the roads and vehicles come from the scenes; a config cannot set them"
            )
    folder = request.scenes if request.scenes is not None else held_out_scenes()
    scenes, skipped = load_scenes(folder, overrides)
    options = request.sweep_options(TABLE_3_LAMBDAS, "table-3")
    return run_table_3(scenes, skipped, **options)


def run_table_3(
    scenes: Mapping[str, Table3Scene],
    skipped: Sequence[SkippedScene] = (),
    *,
    lambdas: Sequence[float] = TABLE_3_LAMBDAS,
    runs: int = 1,
    seed: int = 0,
    out_dir: Path = Path("recordings") / "table-3",
    planners: Sequence[str] = ("mppi",),
    record: bool = True,
    **options,
) -> ExperimentOutcome:
    """The lambda sweep over ``scenes``; writes results.csv, summary.md (skipped scenes listed), the figure
    ``table-3.png`` and one ``SCENE.rrd`` per scene with every lambda."""
    from pa_compare.families.road.experiment import plan_road_runs

    if not scenes:
        reasons = "; ".join(f"{s.name}: {s.reason}" for s in skipped)
        raise ValueError(f"table-3: no usable scene ({reasons})")
    scenarios = {name: scene.scenario for name, scene in scenes.items()}
    planned = plan_road_runs(scenarios, planners, lambdas, runs, seed, options.pop("modes", None) or _fixed())
    parts = ExperimentParts(
        episode=partial(run_table_3_episode, scenes=dict(scenes)),
        metric_columns=TABLE_3_METRICS,
        summary=partial(table_3_markdown, skipped=tuple(skipped)),
        title=sweep_title("Table 3 (ego among replayed human-model traffic)", seed),
        headline=headline,
        figure=table_3_figure,
        figure_name="table-3.png",
        record_scenario=record_table_3_logs,
    )
    settings = {name: settings_of(scenario) for name, scenario in scenarios.items()}
    return run_experiment(parts, planned, settings, Path(out_dir), record, **options)


def _fixed():
    from pa_compare.costs.predictability_modes import FIXED

    return (FIXED,)


def headline(row: Mapping[str, object]) -> str:
    state = "COLLISION" if row["collision"] == 1.0 else "clear"
    return (
        f"{row['scenario']}: {state}, progress {float(row['progress_m']):.1f} m, "
        f"human L2 {float(row['human_l2_m']):.2f} m"
    )


# ---------------------------------------------------------------------------------------------- summary


def _paper_cells(values) -> str:
    return " | ".join(f"{m:g}" if s is None else f"{m:g} +- {s:g}" for m, s in values)


def _layout(entries: Sequence[Mapping[str, object]]) -> str:
    header = ["metric", *(f"lambda={e['lambda']:g} ({e['runs']} runs)" for e in entries)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for metric, (label, scale) in TABLE_3_ROWS.items():
        cells = [label]
        for entry in entries:
            mean, std, count = entry[metric]
            if count == 0:
                cells.append("-")
            elif scale == 100.0:
                cells.append(f"{scale * mean:.1f}")
            else:
                cells.append(summary_cell(entry[metric], int(entry["runs"]), ".4g", ".2g"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pooled(rows: Sequence[Mapping[str, object]]) -> list[dict]:
    """Every scene's runs pooled per (planner, lambda) as one 'all scenes' scenario."""
    return summarise([{**row, "scenario": "all scenes"} for row in rows], list(TABLE_3_METRICS))


def table_3_markdown(rows: Sequence[Mapping[str, object]], title: str, skipped: Sequence[SkippedScene] = ()) -> str:
    """``summary.md``: the paper-layout block over all scenes and per scene, skipped scenes with their reasons,
    the paper's Table 3."""
    summary = summarise(rows, list(TABLE_3_METRICS))
    planners = list(dict.fromkeys(str(row["planner"]) for row in rows))
    parts = [
        f"# {title}\n",
        "mean +- std over runs (Col, Reached: share of runs). Dist: progress along the route; L2: mean distance",
        "to the human driver at the same steps; Jerk: mean |d acc / dt|; Acc and Lat acc: mean absolute values",
        '(docs/design.md, "Table 3"). Paper lambda 0, 75, 120 -> ours '
        + ", ".join(f"{value:g}" for value in TABLE_3_LAMBDAS)
        + " (the same rule: lambda x KL comparable to the task cost; see the design notes).\n",
    ]
    for planner in planners:
        pooled = [e for e in _pooled([r for r in rows if r["planner"] == planner])]
        parts.append(f"## All scenes, {planner} (Table 3 layout)\n")
        parts.append(_layout(pooled))
    parts.append("## The paper's Table 3 (DIPP on Waymo; trends, not digits, are expected to match)\n")
    parts.append("| scenario | metric | " + " | ".join(f"lambda={v:g}" for v in PAPER_TABLE_3_LAMBDAS) + " |")
    parts.append("|---|---|" + "---|" * len(PAPER_TABLE_3_LAMBDAS))
    for scenario, metrics in PAPER_TABLE_3.items():
        for metric, values in metrics.items():
            parts.append(f"| {scenario} | {metric} | {_paper_cells(values)} |")
    parts.append("")
    for scenario in dict.fromkeys(row["scenario"] for row in rows):
        for planner in planners:
            entries = [e for e in summary if e["scenario"] == scenario and e["planner"] == planner]
            if entries:
                parts.append(f"## {scenario}, {planner}\n")
                parts.append(_layout(entries))
    parts.append(skipped_markdown(skipped))
    return "\n".join(parts) + "\n"


def skipped_markdown(skipped: Sequence[SkippedScene]) -> str:
    """The "Skipped scenes" block of a summary: a table of scene and reason, or "none"."""
    lines = ["## Skipped scenes\n"]
    if skipped:
        lines.append("| scene | reason |\n|---|---|")
        lines.extend(f"| {s.name} | {s.reason.replace('|', '/')} |" for s in skipped)
    else:
        lines.append("none")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- figure, recording


def table_3_figure(logs: Mapping[Run, Table3Log], rows: Sequence[Row], path: Path, title: str) -> Path:
    """The figure (``figure.table_3_paths_figure``): per scene the ego's path per lambda, human L2 and collisions."""
    from pa_compare.families.road.figure import table_3_paths_figure

    pooled = {float(e["lambda"]): (e["human_l2_m"][0], e["collision"][0]) for e in _pooled(rows)}
    scenes: dict[str, list] = {}
    for run, entry in logs.items():
        scenes.setdefault(run.scenario, []).append((run.predictability_weight, entry.log, entry.human))
    return table_3_paths_figure(scenes, pooled, Path(path), title)


def record_table_3_logs(path: Path, variants: Sequence[tuple[Run, Table3Log, Mapping[str, object]]]) -> Path:
    """One ``SCENE.rrd``: every lambda side by side, with the replayed vehicles, the human reference and the
    learned model's modes of the ego."""
    from pa_compare.experiment.runner import variant_entity
    from pa_compare.families.road.episode import recorded_road_metrics
    from pa_compare.families.road.recorder import RoadRecorder

    path = Path(path)
    recorder = RoadRecorder(recording_id=path.stem)
    for run, entry, metrics in variants:
        variant = variant_entity(run)
        shown = recorded_road_metrics(metrics) | {
            name: float(metrics[name]) for name in ("progress_m", "human_l2_m", "mean_abs_jerk") if name in metrics
        }
        recorder.log_road_episode(variant, entry.log, shown)
        recorder.log_replayed_vehicles(variant, entry.log)
        if entry.human is not None:
            recorder.log_human_reference(variant, entry.log, entry.human)
        if entry.mode_means.size:
            recorder.log_prediction_modes(variant, entry.log, 0, entry.mode_means, entry.mode_weights)
    return recorder.save(path)


# ---------------------------------------------------------------------------------------------- lambda scale


def calibrate_lambda(scenes: Mapping[str, Table3Scene], steps: int = 60, seed: int = 0) -> dict[str, float]:
    """The paper's rule for lambda's scale, measured: at lambda = 0, per planning step the spread (std) over
    MPPI's logged samples of the task cost (every term but predictability) and of the unweighted KL term
    (``sum_k gamma^k KL_k``, lambda = 1); ``lambda_star`` = the median ratio task / KL spread, i.e. the lambda
    at which the KL term varies across samples as much as the task cost does (what decides MPPI's weights).
    Returns the median, quartiles and step count."""
    from pa_compare.costs.road import RoadCostTables, RoadPlanningProblem, road_cost_terms
    from pa_compare.families.road.closed_loop import others_for, simulate_road
    from pa_compare.families.road.episode import make_vehicle_planners

    ratios = []
    for scene in scenes.values():
        scenario = replace(scene.scenario, max_time_s=min(scene.scenario.max_time_s, steps * scene.scenario.dt_s))
        replay, _ = scenario.replay_table()
        statics = [j for j, other in enumerate(scenario.replayed) if other.static]
        config = replace(scenario.cost, predictability_weight=1.0)

        def on_step(step, joint, predictions, plans, scenario=scenario, replay=replay, statics=statics, config=config):
            samples = plans[0].rollouts.astype(float)
            if len(samples) < 3 or not np.all(np.isfinite(samples)):
                return
            problem = RoadPlanningProblem(
                joint[0],
                scenario.references[0],
                predictions.predictions[0],
                others_for(0, predictions, scenario, replay[step, statics]),
                scenario.footprint,
            )
            controls = (
                np.stack((np.diff(samples[..., 3], axis=-1), np.diff(samples[..., 4], axis=-1)), axis=-1)
                / scenario.dt_s
            )
            terms = road_cost_terms(
                samples, controls, problem, config, RoadCostTables.build(problem, config, scenario.horizon_steps)
            )
            task = sum(value for name, value in terms.items() if name != "predictability")
            kl_spread = float(np.std(terms["predictability"]))
            if kl_spread > 1e-12:
                ratios.append(float(np.std(task)) / kl_spread)

        planners = make_vehicle_planners(scenario, "mppi", 0.0, seed)
        simulate_road(scenario, planners, scenario.initial_states(seed), on_step=on_step)
    values = np.array(ratios)
    return {
        "lambda_star": float(np.median(values)),
        "q25": float(np.quantile(values, 0.25)),
        "q75": float(np.quantile(values, 0.75)),
        "steps": int(values.size),
    }

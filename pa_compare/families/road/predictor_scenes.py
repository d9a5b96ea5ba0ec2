"""Training scenes for the learned road predictor from the built-in road scenarios (docs/design.md,
"Learned road predictor"): closed-loop MPPI runs of t-junction, lane-merge and t-junction-3 with
perturbed starts (wider than the experiments' perturbations) and predictability weights 0 and 1,
each recorded as a ``Scene`` (every vehicle's state at 10 Hz and its reference path as its lane).

The default training data are SUMO scenes (``sumo_scenes``: ``pa_compare/families/road/traffic/``, recorded
afresh); these generated scenes are ``pa-compare train-predictor --data generated`` (no SUMO needed), and
``--data FOLDER`` reads any folder of CommonRoad scenes with dynamic obstacles. ``train_road_predictor`` is
the whole command: scenes, split, training, held-out evaluation, weights and metadata.
"""

from __future__ import annotations

import hashlib
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from pa_compare.core.roads import RoadError
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.scenario import is_road_scenario, make_road_scenario
from pa_compare.prediction.learned import DEFAULT_WEIGHTS, LearnedPredictorError, LearnedRoadPredictor
from pa_compare.prediction.learned_data import (
    SCENES_FORMAT,
    Scene,
    constant_velocity_modes,
    evaluate,
    learned_modes,
    load_scenes,
    make_samples,
    read_commonroad_folder,
    rule_based_modes,
    split_scenes,
)
from pa_compare.prediction.road import RoadPredictorConfig

#: Bumped whenever the generated scenes change (scenarios, perturbations, planner): the weights record it.
GENERATED_DATA_VERSION = "generated-road-scenarios-v1"
SCENARIOS = ("t-junction", "lane-merge", "t-junction-3")
WEIGHTS = (0.0, 1.0)
HELD_OUT_FRACTION = 0.2
PERTURBATIONS = {
    "start_progress_std_m": 6.0,
    "start_lateral_std_m": 0.3,
    "start_heading_std_rad": 0.04,
    "start_speed_std_mps": 2.0,
}


def generate_scenes(
    episodes_per_scenario: int = 16, seed: int = 0, log: Callable[[str], None] | None = None
) -> tuple[list[Scene], str]:
    """``episodes_per_scenario`` closed-loop runs of each built-in scenario, and the data version
    (``GENERATED_DATA_VERSION``, the counts, seed and a hash of the states)."""
    scenes, digest = [], hashlib.sha256()
    for name in SCENARIOS:
        scenario = make_road_scenario(name, **PERTURBATIONS)
        made, attempt = 0, 0
        while made < episodes_per_scenario:
            run_seed = seed * 100_003 + attempt
            attempt += 1
            if attempt > 4 * episodes_per_scenario + 10:
                raise RuntimeError(f"{name}: too many perturbed starts overlap another vehicle")
            try:
                starts = scenario.initial_states(run_seed)
            except (RoadError, ValueError):
                continue  # a perturbed start overlapping another vehicle
            weight = WEIGHTS[made % len(WEIGHTS)]
            planners = make_vehicle_planners(scenario, "mppi", weight, run_seed)
            states = simulate_road(scenario, planners, starts).states  # (T + 1, N, 5)
            count = states.shape[1]
            scenes.append(
                Scene(
                    name=f"{name}-{run_seed}",
                    source=f"scenario:{name}:seed={run_seed}:predictability_weight={weight}",
                    dt_s=scenario.dt_s,
                    positions=states[:, :, :2].copy(),
                    headings=states[:, :, 2].copy(),
                    speeds=states[:, :, 3].copy(),
                    present=np.ones(states.shape[:2], dtype=bool),
                    routes=tuple(reference.path for reference in scenario.references[:count]),
                    has_priority=np.array([vehicle.has_priority for vehicle in scenario.vehicles[:count]]),
                    lengths_m=np.full(count, scenario.vehicle.length_m),
                )
            )
            digest.update(np.round(states, 6).tobytes())
            made += 1
            if log is not None:
                log(f"{name}: episode {made}/{episodes_per_scenario} (seed {run_seed}, weight {weight})")
    version = f"{GENERATED_DATA_VERSION}:{episodes_per_scenario}x{len(SCENARIOS)}:seed={seed}:{digest.hexdigest()[:16]}"
    return scenes, version


def predictor_config_for(scene: Scene) -> RoadPredictorConfig:
    """The rule-based model's settings of the scenario a scene came from (the defaults for other scenes)."""
    parts = scene.source.split(":")
    if len(parts) > 1 and parts[0] == "scenario" and is_road_scenario(parts[1]):
        return make_road_scenario(parts[1]).predictor
    return RoadPredictorConfig()


# ---------------------------------------------------------------------------------------------- training


SUMO_SCENES_PER_NETWORK = 20
SUMO_DURATION_S = 60.0


def sumo_scenes(folder: Path, scenes_per_network: int, seed: int, log: Callable[[str], None] | None = None):
    """Record ``scenes_per_network`` SUMO scenes of every traffic network into ``folder`` and read them back."""
    from pa_compare.families.road.traffic import TRAFFIC_SCENARIOS, require_sumo
    from pa_compare.families.road.traffic.export import record_scenes

    require_sumo()
    for name in TRAFFIC_SCENARIOS:
        record_scenes(name, scenes_per_network, seed, folder / name, duration_s=SUMO_DURATION_S)
        if log is not None:
            log(f"recorded {scenes_per_network} SUMO scenes of {name} into {folder / name}")
    scenes, version = read_commonroad_folder(folder)
    return scenes, f"sumo:{scenes_per_network}x{len(TRAFFIC_SCENARIOS)}:seed={seed}:{version}"


def load_training_scenes(
    data: str | None, seed: int, scenes: int | None, work_dir: Path, log: Callable[[str], None] | None = None
) -> tuple[list[Scene], str]:
    """The scenes of ``data``: ``None`` or ``"sumo"`` (record SUMO scenes, the default), ``"generated"``
    (closed-loop runs of the built-in scenarios), a folder of CommonRoad files or a scene cache ``.npz``."""
    if data is None or data == "sumo":
        return sumo_scenes(work_dir / "sumo", scenes or SUMO_SCENES_PER_NETWORK, seed, log)
    if data == "generated":
        return generate_scenes(scenes or 12, seed, log)
    path = Path(data)
    if path.is_dir():
        return read_commonroad_folder(path)
    if path.suffix == ".npz" or path.exists():
        return load_scenes(path)
    raise LearnedPredictorError(
        f"{path}: no such scene folder or scene data file (expected a folder of CommonRoad 2020a XML files or a "
        f".npz of format {SCENES_FORMAT})"
    )


def step_time_s(predictor, scene: Scene, repeats: int = 3) -> float:
    """Median seconds of ``predictor.predict`` over a scene's steps (every vehicle of a step)."""
    predictor.reset()
    times = []
    for _ in range(repeats):
        predictor.reset()
        for step in range(scene.num_steps):
            state = scene.joint_state(step)
            started = time.perf_counter()
            predictor.predict(state)
            times.append(time.perf_counter() - started)
    return float(np.median(times))


def train_road_predictor(
    data: str | None = None,
    out: Path = DEFAULT_WEIGHTS,
    seed: int = 0,
    epochs: int | None = None,
    scenes: int | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """``pa-compare train-predictor``: scenes -> held-out split -> training -> evaluation -> ``out`` (+ ``.json``).

    Returns the metadata written beside the weights (data version, settings, metrics, timing).
    """
    from pa_compare.prediction.learned_train import TrainConfig, train

    started = time.perf_counter()
    config = TrainConfig(seed=seed) if epochs is None else TrainConfig(seed=seed, epochs=epochs)
    settings, horizon = config.settings, config.settings.horizon_steps
    with tempfile.TemporaryDirectory(prefix="pa-compare-predictor-") as work:
        all_scenes, data_version = load_training_scenes(data, seed, scenes, Path(work), log)
    training, held_out = split_scenes(all_scenes, HELD_OUT_FRACTION, seed)
    samples = make_samples(training, settings)
    log(f"{len(training)} training scenes ({len(samples.features)} samples), {len(held_out)} held out; {data_version}")
    result = train(samples, config, log)
    result.network.save(out, {"data_version": data_version, "note": "held-out evaluation not finished"})
    metrics = {
        "learned": evaluate(held_out, learned_modes(result.network, horizon), horizon),
        "rule_based": evaluate(held_out, rule_based_modes(horizon, predictor_config_for), horizon),
        "constant_velocity": evaluate(held_out, constant_velocity_modes(horizon), horizon),
    }
    busiest = max(held_out, key=lambda scene: scene.num_vehicles)
    timing = {
        "vehicles": busiest.num_vehicles,
        "learned_step_s": step_time_s(
            LearnedRoadPredictor(busiest.routes, horizon, busiest.dt_s, result.network), busiest
        ),
    }
    metadata = {
        "data_version": data_version,
        "data": data or "sumo",
        "scenes": {"training": len(training), "held_out": [scene.name for scene in held_out]},
        "samples": len(samples.features),
        "train_config": {k: v for k, v in asdict(config).items() if k != "settings"},
        "train_nll_per_epoch": list(result.train_loss),
        "validation_nll_per_epoch": list(result.validation_loss),
        "held_out_metrics": metrics,
        "timing": timing,
        "training_seconds": result.seconds,
        "total_seconds": time.perf_counter() - started,
    }
    path = result.network.save(out, metadata)
    log(format_metrics(metrics))
    log(f"wrote {path} and {path.with_suffix('.json').name} in {metadata['total_seconds']:.0f} s")
    return metadata


def format_metrics(metrics: dict) -> str:
    """The held-out table: one row per model."""
    rows = ["model              minADE   minFDE   ADE(mean)  FDE(mean)  samples"]
    for name, m in metrics.items():
        rows.append(
            f"{name:<18} {m['minADE_m']:6.3f}   {m['minFDE_m']:6.3f}   {m['ADE_m']:8.3f}   {m['FDE_m']:8.3f}  {m['samples']:7d}"
        )
    return "\n".join(rows)

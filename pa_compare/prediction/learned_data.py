"""Recorded road scenes for the learned road predictor: the scene format, a CommonRoad reader, training
samples and the held-out evaluation (minADE / minFDE) of any road prediction model (docs/design.md,
"Learned road predictor").

A ``Scene`` is what a recording holds: every vehicle's position, heading and speed at 10 Hz, when it is
present, and its lane (the centre line of its route). Scenes come from

- a folder of CommonRoad XML files with dynamic obstacles (``read_commonroad_folder``: the SUMO recorder's
  ``pa-compare record-traffic`` output, or any other), a vehicle's lane being the chain of lanelets its
  trajectory occupies, continued by successors;
- closed-loop runs of the built-in road scenarios (``pa_compare/families/road/predictor_scenes.py``).

Scenes are cached in one ``.npz`` (``save_scenes`` / ``load_scenes``) of format ``SCENES_FORMAT``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pa_compare.core.roads import Polyline
from pa_compare.costs.road import ReferencePath
from pa_compare.prediction.learned import (
    LearnedPredictorError,
    LearnedRoadPredictor,
    LearnedSettings,
    RouteBatch,
    encode,
)
from pa_compare.prediction.learned import pad_history as _pad
from pa_compare.prediction.road import RoadPredictorConfig, RuleBasedRoadPredictor

#: The scene cache's format; a cache of any other format is refused, naming the file and this version.
SCENES_FORMAT = "pa-compare-road-scenes-v1"
#: Where absent vehicles are put when a model needs every vehicle's state (far from every road).
ABSENT_M = np.array([1.0e4, 1.0e4])
DT_S = 0.1
#: The SUMO recorder's sidecar formats (``pa_compare/families/road/traffic/export.py``): 2 (the XML holds every
#: vehicle but the ego; ``not_in_xml``: those recorded at one step) and 1 (``entering``: the vehicles entering
#: after time 0, which the XML of that format left out).
SIDECAR_FORMATS = ("pa-compare human reference 2", "pa-compare human reference 1")


@dataclass(frozen=True)
class Scene:
    """One recorded scene of ``N`` vehicles over ``T`` steps of ``dt_s``.

    Attributes:
        positions: ``(T, N, 2)``; headings, speeds: ``(T, N)`` (anything where not present).
        present: ``(T, N)`` bool; each vehicle is present over one contiguous run of steps.
        routes: ``N`` lane centre lines (continued past their ends).
        has_priority: ``(N,)`` right of way (the rule-based model's convention; false when unknown).
        lengths_m: ``(N,)`` vehicle lengths.
        source: where it came from (a file, or a built-in scenario and seed).
    """

    name: str
    source: str
    dt_s: float
    positions: np.ndarray
    headings: np.ndarray
    speeds: np.ndarray
    present: np.ndarray
    routes: tuple[Polyline, ...]
    has_priority: np.ndarray
    lengths_m: np.ndarray

    @property
    def num_steps(self) -> int:
        return self.positions.shape[0]

    @property
    def num_vehicles(self) -> int:
        return self.positions.shape[1]

    def joint_state(self, step: int) -> np.ndarray:
        """``(N, 5)`` bicycle states at ``step`` (absent vehicles far away, standing)."""
        state = np.zeros((self.num_vehicles, 5))
        present = self.present[step]
        state[:, :2] = np.where(present[:, None], self.positions[step], ABSENT_M)
        state[:, 2] = np.where(present, self.headings[step], 0.0)
        state[:, 3] = np.where(present, self.speeds[step], 0.0)
        return state


# ---------------------------------------------------------------------------------------------- scene cache


def save_scenes(path: str | Path, scenes: Sequence[Scene], data_version: str) -> Path:
    """Write ``scenes`` as one ``.npz`` of format ``SCENES_FORMAT`` labelled ``data_version``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    index = []
    for k, scene in enumerate(scenes):
        index.append({"name": scene.name, "source": scene.source, "dt_s": scene.dt_s, "routes": len(scene.routes)})
        for key in ("positions", "headings", "speeds", "present", "has_priority", "lengths_m"):
            arrays[f"s{k}_{key}"] = np.asarray(getattr(scene, key))
        for i, route in enumerate(scene.routes):
            arrays[f"s{k}_route{i}"] = route.vertices
    with path.open("wb") as handle:
        np.savez_compressed(
            handle,
            format=np.array(SCENES_FORMAT),
            data_version=np.array(data_version),
            index=np.array(json.dumps(index)),
            **arrays,
        )
    return path


def load_scenes(path: str | Path) -> tuple[list[Scene], str]:
    """The scenes of a cache written by ``save_scenes`` and its data version; ``LearnedPredictorError``
    naming the file and ``SCENES_FORMAT`` if it is missing, corrupt or of another format."""
    path = Path(path)
    if not path.is_file():
        raise LearnedPredictorError(f"{path}: scene data file not found (expected format {SCENES_FORMAT})")
    try:
        with np.load(path, allow_pickle=False) as data:
            found = str(data["format"]) if "format" in data else "none"
            if found != SCENES_FORMAT:
                raise LearnedPredictorError(f"{path}: scene data of format {found!r}, expected format {SCENES_FORMAT}")
            scenes = []
            for k, entry in enumerate(json.loads(str(data["index"]))):
                routes = tuple(Polyline(data[f"s{k}_route{i}"]) for i in range(entry["routes"]))
                scenes.append(
                    Scene(
                        entry["name"],
                        entry["source"],
                        float(entry["dt_s"]),
                        data[f"s{k}_positions"],
                        data[f"s{k}_headings"],
                        data[f"s{k}_speeds"],
                        data[f"s{k}_present"].astype(bool),
                        routes,
                        data[f"s{k}_has_priority"].astype(bool),
                        data[f"s{k}_lengths_m"],
                    )
                )
            return scenes, str(data["data_version"])
    except LearnedPredictorError:
        raise
    except Exception as error:  # numpy, zipfile and json signal corruption in many ways
        raise LearnedPredictorError(
            f"{path}: corrupt scene data file ({type(error).__name__}: {error}); expected format {SCENES_FORMAT}"
        ) from error


# ---------------------------------------------------------------------------------------------- CommonRoad


def read_commonroad_folder(folder: str | Path) -> tuple[list[Scene], str]:
    """Every ``*.xml`` CommonRoad scene of ``folder`` (recursively) with dynamic obstacles, and a data version
    (``commonroad:<folder name>:<content hash>``). A file that cannot be read raises ``LearnedPredictorError``
    naming it; files without dynamic obstacles are skipped."""
    folder = Path(folder)
    if not folder.is_dir():
        raise LearnedPredictorError(f"{folder}: no such scene folder (expected CommonRoad 2020a XML files)")
    files = sorted(folder.rglob("*.xml"))
    if not files:
        raise LearnedPredictorError(f"{folder}: no CommonRoad *.xml scene files in it")
    digest = hashlib.sha256()
    scenes = []
    for path in files:
        digest.update(path.read_bytes())
        if path.with_suffix(".human.json").is_file():
            digest.update(path.with_suffix(".human.json").read_bytes())
        scene = read_commonroad_scene(path)
        if scene is not None:
            scenes.append(scene)
    if not scenes:
        raise LearnedPredictorError(f"{folder}: no CommonRoad file in it has dynamic obstacles with trajectories")
    return scenes, f"commonroad:{folder.name}:{digest.hexdigest()[:16]}:{len(scenes)} scenes"


def read_commonroad_scene(path: str | Path) -> Scene | None:
    """The dynamic obstacles of one CommonRoad file as a ``Scene`` (``None`` if it has none)."""
    path = Path(path)
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError as error:  # pragma: no cover - the commonroad extra is missing
        raise LearnedPredictorError(
            f"{path}: reading CommonRoad scenes needs commonroad-io (pip install 'pa-compare[commonroad]')"
        ) from error
    try:
        scenario, _ = CommonRoadFileReader(str(path)).open()
        obstacles = [o for o in scenario.dynamic_obstacles if o.prediction is not None]
        if not obstacles and not _sidecar_tracks(path):
            return None
        dt = float(scenario.dt)
        if abs(dt - DT_S) > 1e-6:
            raise LearnedPredictorError(f"{path}: time step {dt} s; the learned road predictor needs {DT_S} s (10 Hz)")
        tracks = []
        for obstacle in obstacles:
            states = [obstacle.initial_state, *obstacle.prediction.trajectory.state_list]
            tracks.append(
                (
                    np.array([int(s.time_step) for s in states]),
                    np.array([np.asarray(s.position, dtype=float) for s in states]),
                    np.array([float(s.orientation) for s in states]),
                    np.array([float(getattr(s, "velocity", 0.0) or 0.0) for s in states]),
                    float(obstacle.obstacle_shape.length) if hasattr(obstacle.obstacle_shape, "length") else 4.5,
                )
            )
        tracks += _sidecar_tracks(path)
        steps = max(int(t[0].max()) for t in tracks) + 1
        count = len(tracks)
        positions, headings, speeds = np.zeros((steps, count, 2)), np.zeros((steps, count)), np.zeros((steps, count))
        present = np.zeros((steps, count), dtype=bool)
        routes = []
        for i, (times, xy, heading, speed, _) in enumerate(tracks):
            positions[times, i], headings[times, i], speeds[times, i], present[times, i] = xy, heading, speed, True
            routes.append(_lanelet_route(scenario.lanelet_network, xy, heading))
        return Scene(
            path.stem,
            str(path),
            dt,
            positions,
            headings,
            speeds,
            present,
            tuple(routes),
            np.zeros(count, dtype=bool),
            np.array([t[4] for t in tracks]),
        )
    except LearnedPredictorError:
        raise
    except Exception as error:  # commonroad-io signals bad content with asserts and bare Exceptions
        raise LearnedPredictorError(
            f"{path}: cannot read it as a CommonRoad 2020a scene with dynamic obstacles: "
            f"{type(error).__name__}: {error}"
        ) from error


def _sidecar_tracks(path: Path) -> list:
    """The vehicles the SUMO recorder keeps beside the XML (``scene_III.human.json``: the ego, and in format 1
    the vehicles entering after time 0), as tracks; a vehicle recorded at one step only is no track."""
    sidecar = path.with_suffix(".human.json")
    if not sidecar.is_file():
        return []
    data = json.loads(sidecar.read_text())
    if data.get("format") not in SIDECAR_FORMATS:
        raise LearnedPredictorError(
            f"{sidecar}: sidecar of format {data.get('format')!r}, expected one of {', '.join(map(repr, SIDECAR_FORMATS))}"
        )
    vehicles = [data["ego"], *data.get("entering", {}).values(), *data.get("not_in_xml", {}).values()]
    return [
        (
            np.asarray(v["time_step"], dtype=int),
            np.column_stack((v["x"], v["y"])).astype(float),
            np.asarray(v["yaw"], dtype=float),
            np.asarray(v["v"], dtype=float),
            4.5,
        )
        for v in vehicles
        if len(v["time_step"]) > 1
    ]


def _lanelet_route(network, xy: np.ndarray, heading: np.ndarray, extension_m: float = 80.0) -> Polyline:
    """The centre line of the lanelets a trajectory occupies (in order), continued by first successors."""
    chain: list[int] = []
    found = network.find_lanelet_by_position([np.asarray(p) for p in xy])
    for candidates, h in zip(found, heading):
        if not candidates:
            continue
        if chain and chain[-1] in candidates:
            continue
        previous = network.find_lanelet_by_id(chain[-1]) if chain else None
        following = [c for c in candidates if previous is not None and c in (previous.successor or [])]
        choice = following[0] if following else min(candidates, key=lambda c: _misalignment(network, c, xy[0], h))
        if choice not in chain:
            chain.append(choice)
    if not chain:  # off the lanelets: a straight lane along the initial heading
        direction = np.array([math.cos(heading[0]), math.sin(heading[0])])
        return Polyline(np.array([xy[0] - 20.0 * direction, xy[0] + 400.0 * direction]))
    vertices = [network.find_lanelet_by_id(c).center_vertices for c in chain]
    added, last = 0.0, network.find_lanelet_by_id(chain[-1])
    while added < extension_m and last.successor:
        last = network.find_lanelet_by_id(last.successor[0])
        if last.lanelet_id in chain:
            break
        chain.append(last.lanelet_id)
        vertices.append(last.center_vertices)
        added += float(np.sum(np.linalg.norm(np.diff(last.center_vertices, axis=0), axis=1)))
    points = np.vstack(vertices)
    end, before = points[-1], points[-2]
    direction = (end - before) / max(np.linalg.norm(end - before), 1e-9)
    points = np.vstack((points, end + max(extension_m - added, 0.0) * direction + direction))
    keep = np.concatenate(([True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6))
    return Polyline(points[keep])


def _misalignment(network, lanelet_id: int, point: np.ndarray, heading: float) -> float:
    centre = network.find_lanelet_by_id(lanelet_id).center_vertices
    nearest = int(np.argmin(np.linalg.norm(centre - point, axis=1)))
    a, b = centre[max(nearest - 1, 0)], centre[min(nearest + 1, len(centre) - 1)]
    direction = math.atan2(b[1] - a[1], b[0] - a[0])
    return abs(math.remainder(direction - heading, 2.0 * math.pi))


# ---------------------------------------------------------------------------------------------- samples


def history_at(scene: Scene, step: int, settings: LearnedSettings):
    """Padded ``(N, L, 2)`` positions and ``(N, L)`` speeds ending at ``step`` (absent vehicles far away)."""
    length = settings.history_steps + 1
    first = step - length + 1
    window = np.arange(first, step + 1)
    inside = window >= 0
    positions = np.zeros((scene.num_vehicles, length, 2))
    speeds = np.zeros((scene.num_vehicles, length))
    headings = np.zeros((scene.num_vehicles, length))
    valid = np.zeros((scene.num_vehicles, length), dtype=bool)
    rows = window[inside]
    positions[:, inside] = np.swapaxes(scene.positions[rows], 0, 1)
    speeds[:, inside] = scene.speeds[rows].T
    headings[:, inside] = scene.headings[rows].T
    valid[:, inside] = scene.present[rows].T
    # Only the run of presence that reaches ``step`` counts.
    valid = np.flip(np.cumprod(np.flip(valid, axis=1), axis=1), axis=1).astype(bool)
    absent = ~valid[:, -1]
    positions[absent, -1], speeds[absent, -1], headings[absent, -1] = ABSENT_M, 0.0, 0.0
    valid[absent, -1] = True
    padded_positions, padded_speeds = _pad(positions, speeds, headings, valid)
    return padded_positions, padded_speeds, headings[:, -1]


def future_mask(scene: Scene, step: int, horizon: int) -> np.ndarray:
    """``(N,)`` vehicles present at ``step`` and over the next ``horizon`` steps."""
    if step + horizon >= scene.num_steps:
        return np.zeros(scene.num_vehicles, dtype=bool)
    return np.all(scene.present[step : step + horizon + 1], axis=0)


@dataclass(frozen=True)
class Samples:
    """Training samples: ``features`` ``(S, F)``, ``targets`` ``(S, H, 2)`` in each vehicle's frame,
    ``speeds`` ``(S,)`` (for the constant-velocity base of the decoder) and ``scene`` ``(S,)`` index."""

    features: np.ndarray
    targets: np.ndarray
    speeds: np.ndarray
    scene: np.ndarray


def make_samples(scenes: Sequence[Scene], settings: LearnedSettings, stride: int = 1) -> Samples:
    """Every ``stride``-th step's samples of every vehicle with a full future in ``scenes``."""
    horizon = settings.horizon_steps
    features, targets, speeds, owners = [], [], [], []
    for index, scene in enumerate(scenes):
        routes = RouteBatch.of(scene.routes)  # once per scene, not per step
        for step in range(0, scene.num_steps - horizon, stride):
            full = future_mask(scene, step, horizon)
            if not full.any():
                continue
            positions, hist_speeds, heading = history_at(scene, step, settings)
            present = scene.present[step]
            x = encode(settings, positions, hist_speeds, heading, routes, present)
            origin = positions[:, -1]
            c, s = np.cos(heading), np.sin(heading)
            rotation = np.stack((np.stack((c, s), -1), np.stack((-s, c), -1)), -2)
            future = np.swapaxes(scene.positions[step + 1 : step + horizon + 1], 0, 1) - origin[:, None]
            y = np.einsum("nij,nhj->nhi", rotation, future)
            features.append(x[full])
            targets.append(y[full])
            speeds.append(hist_speeds[full, -1])
            owners.append(np.full(int(full.sum()), index))
    if not features:
        raise LearnedPredictorError("no training samples: no vehicle of the scenes is present for 2 s in a row")
    return Samples(np.concatenate(features), np.concatenate(targets), np.concatenate(speeds), np.concatenate(owners))


# ---------------------------------------------------------------------------------------------- evaluation

#: A model under evaluation: ``(scene, step) -> (weights (N, M), mode means (N, M, H, 2), merged mean (N, H, 2))``.
ModeFunction = Callable[[Scene, int], tuple[np.ndarray, np.ndarray, np.ndarray]]


def learned_modes(network, horizon: int) -> Callable[[Scene], ModeFunction]:
    """The learned model on a scene (histories from the recording, as the closed loop would have them)."""

    def on_scene(scene: Scene) -> ModeFunction:
        model = LearnedRoadPredictor(scene.routes, horizon, scene.dt_s, network)

        def modes(scene: Scene, step: int):
            positions, speeds, heading = history_at(scene, step, network.settings)
            out = model.predict_from_history(positions, speeds, heading, scene.present[step])
            return out.mode_weights, out.all_mode_means, out.means

        return modes

    return on_scene


def rule_based_modes(
    horizon: int, config_for: Callable[[Scene], RoadPredictorConfig] = lambda scene: RoadPredictorConfig()
) -> Callable[[Scene], ModeFunction]:
    """The rule-based model on a scene (its two modes, go and yield)."""

    def on_scene(scene: Scene) -> ModeFunction:
        references = [
            ReferencePath(route, np.ones(len(route.vertices)), np.ones(len(route.vertices)), 0.5)
            for route in scene.routes
        ]
        model = RuleBasedRoadPredictor(
            references, scene.has_priority, float(np.max(scene.lengths_m)), horizon, scene.dt_s, config_for(scene)
        )

        def modes(scene: Scene, step: int):
            state = scene.joint_state(step)
            for i in np.nonzero(~scene.present[step])[0]:  # absent: far past the end of its lane, done
                position, heading = scene.routes[i].pose_at(np.array(scene.routes[i].length_m + 1000.0))
                state[i, :3] = (*position, float(heading))
            out = model.predict(state)
            weights = np.stack((out.go_weights, 1.0 - out.go_weights), axis=1)
            return weights, out.mode_means, out.means

        return modes

    return on_scene


def constant_velocity_modes(horizon: int) -> Callable[[Scene], ModeFunction]:
    """Constant velocity along the current heading (one mode)."""

    def on_scene(scene: Scene) -> ModeFunction:
        times = scene.dt_s * np.arange(1, horizon + 1)

        def modes(scene: Scene, step: int):
            state = scene.joint_state(step)
            direction = np.stack((np.cos(state[:, 2]), np.sin(state[:, 2])), -1)
            mean = state[:, None, :2] + (state[:, 3, None] * times)[..., None] * direction[:, None]
            return np.ones((len(state), 1)), mean[:, None], mean

        return modes

    return on_scene


def evaluate(scenes: Iterable[Scene], model: Callable[[Scene], ModeFunction], horizon: int) -> dict[str, float]:
    """minADE / minFDE (over the model's modes) and ADE / FDE of the merged mean, in metres, averaged over
    every step and vehicle of ``scenes`` with a full ``horizon``-step future; ``samples`` their count."""
    ade, fde, merged_ade, merged_fde = [], [], [], []
    for scene in scenes:
        modes = model(scene)
        for step in range(scene.num_steps - horizon):
            full = future_mask(scene, step, horizon)
            if not full.any():
                continue
            _, mode_means, mean = modes(scene, step)
            truth = np.swapaxes(scene.positions[step + 1 : step + horizon + 1], 0, 1)[full]  # (n, H, 2)
            errors = np.linalg.norm(mode_means[full][:, :, :horizon] - truth[:, None], axis=-1)  # (n, M, H)
            ade.append(errors.mean(axis=2).min(axis=1))
            fde.append(errors[:, :, -1].min(axis=1))
            merged = np.linalg.norm(mean[full][:, :horizon] - truth, axis=-1)
            merged_ade.append(merged.mean(axis=1))
            merged_fde.append(merged[:, -1])
    if not ade:
        raise LearnedPredictorError("no evaluation samples: no vehicle of the scenes is present for 2 s in a row")
    return {
        "minADE_m": float(np.mean(np.concatenate(ade))),
        "minFDE_m": float(np.mean(np.concatenate(fde))),
        "ADE_m": float(np.mean(np.concatenate(merged_ade))),
        "FDE_m": float(np.mean(np.concatenate(merged_fde))),
        "samples": int(sum(len(a) for a in ade)),
    }


def split_scenes(scenes: Sequence[Scene], held_out_fraction: float, seed: int) -> tuple[list[Scene], list[Scene]]:
    """A seeded split of whole scenes into training and held-out ones (at least one of each)."""
    if len(scenes) < 2:
        raise LearnedPredictorError(f"need at least 2 scenes to hold some out, got {len(scenes)}")
    order = np.random.default_rng(seed).permutation(len(scenes))
    held = max(1, int(round(held_out_fraction * len(scenes))))
    held_out = set(order[:held].tolist())
    return [s for k, s in enumerate(scenes) if k not in held_out], [s for k, s in enumerate(scenes) if k in held_out]

"""A learned, multi-modal road predictor: an MLP over each vehicle's history, lane and neighbours (docs/design.md,
"Learned road predictor").

Inference is pure numpy from the weights file (``weights/road_mlp.npz``, with ``road_mlp.json`` beside it
holding the data version, settings and metrics), so running experiments needs no torch; training is in
``learned_train.py`` (``pa-compare train-predictor``).

Per vehicle, in its own frame (origin at its position, x along its heading), the features are:

- its last ``history_steps`` positions and speeds (10 Hz; before the first observed step the history is
  continued backward at constant velocity, as at an episode's start);
- its lane: the route's centre line ahead, sampled at ``lane_arcs_m`` past its projection, and its
  lateral offset from it;
- the ``neighbours`` nearest other vehicles within ``neighbour_radius_m``: relative position,
  velocity, heading, arc length along and offset from this vehicle's lane, and a presence flag.

The network outputs ``modes`` modes of ``horizon_steps`` Gaussians (a mean offset from constant velocity
and the covariance's two standard deviations, in ``[min_std_m, max_std_m]``, and correlation, within
``+-max_correlation``, as a Cholesky factor) and the modes' logits. The closed
loop gets one Gaussian per step and vehicle, the moment-matched mixture, like the rule-based model's
merge; ``LearnedRoadPredictions`` carries the modes as well. For recordings made for the rule-based
model's two modes, the modes are split in two groups by distance travelled: "go" (at least the
mixture's mean distance) and "yield" (the others), ``go_weights`` the go group's weight and
``mode_means`` each group's weighted mean.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pa_compare.core.roads import Polyline
from pa_compare.core.types import Prediction
from pa_compare.core.validation import check_finite, check_positive
from pa_compare.prediction.road import RoadPredictions

#: The weights file format; a file of any other format is refused, naming the file and this version.
WEIGHTS_FORMAT = "pa-compare-road-mlp-v2"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "road_mlp.npz"
#: A remembered state farther than this from a vehicle's current one (m) is not its history (see ``predict``).
MAX_HISTORY_JUMP_M = 200.0


class LearnedPredictorError(ValueError):
    """A missing, corrupt or incompatible weights or data file; the message names the file and the expected version."""


@dataclass(frozen=True)
class LearnedSettings:
    """The features' and outputs' shape: fixed by the weights file they were trained with."""

    history_steps: int = 10  # past steps besides the current one (1 s at 10 Hz)
    horizon_steps: int = 20  # 2 s at 10 Hz
    dt_s: float = 0.1
    modes: int = 3
    lane_arcs_m: tuple[float, ...] = tuple(3.0 * k for k in range(16))
    neighbours: int = 4
    neighbour_radius_m: float = 50.0
    hidden: tuple[int, ...] = (128, 128)
    min_std_m: float = 0.05
    max_std_m: float = 50.0
    max_correlation: float = 0.95
    position_scale_m: float = 10.0  # features and mean offsets are in units of this

    @property
    def feature_count(self) -> int:
        return 2 * self.history_steps + (self.history_steps + 1) + 2 * len(self.lane_arcs_m) + 1 + 9 * self.neighbours

    @property
    def output_count(self) -> int:
        return self.modes * self.horizon_steps * 5 + self.modes

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> LearnedSettings:
        data = dict(data)
        for key in ("lane_arcs_m", "hidden"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)


# ---------------------------------------------------------------------------------------------- features


def pad_history(positions: np.ndarray, speeds: np.ndarray, headings: np.ndarray, valid: np.ndarray):
    """Histories ``(N, L, 2)``, ``(N, L)`` with invalid (not yet observed) leading entries continued backward
    at constant velocity from the earliest valid one; ``valid`` ``(N, L)`` must be true at the end and
    contiguous (true from some index on)."""
    positions, speeds = positions.copy(), speeds.copy()
    count, length = valid.shape
    first = length - np.sum(valid, axis=1)  # (N,) index of the earliest valid entry
    if not np.any(first > 0):
        return positions, speeds
    rows = np.arange(count)
    v, h = speeds[rows, first], headings[rows, first]  # (N,) at the earliest valid entry
    steps_back = first[:, None] - np.arange(length)  # (N, L) steps before the first valid one (dt = 0.1 s)
    before = steps_back > 0
    back = steps_back * v[:, None] * 0.1
    direction = np.array([[math.cos(value), math.sin(value)] for value in h])  # math's, as before: to the bit
    continued = positions[rows, first][:, None] - back[..., None] * direction[:, None]
    positions[before] = continued[before]
    speeds[before] = np.broadcast_to(v[:, None], (count, length))[before]
    return positions, speeds


@dataclass(frozen=True)
class RouteBatch:
    """Every vehicle's lane (route centre line) ready for one step's features of every vehicle at once.

    ``project`` is the compiled global projection (``pa_compare.compiled.projection.project``, to the bit
    ``Polyline.project``); ``points_at`` is ``Polyline.pose_at``'s arithmetic on padded arrays: ``R`` routes of
    up to ``P`` vertices, pads repeating the last vertex with arc length ``inf`` (never <= s).
    """

    routes: tuple[Polyline, ...]
    vertices: np.ndarray  # (R, P, 2)
    arcs: np.ndarray  # (R, P) arc length of every vertex, pads inf
    segments: np.ndarray  # (R,) number of segments of each route

    @classmethod
    def of(cls, routes: Sequence[Polyline]) -> RouteBatch:
        routes = tuple(routes)
        most = max((len(route.vertices) for route in routes), default=2)
        vertices = np.empty((len(routes), most, 2))
        arcs = np.full((len(routes), most), np.inf)
        for r, route in enumerate(routes):
            count = len(route.vertices)
            vertices[r, :count] = route.vertices
            vertices[r, count:] = route.vertices[-1]
            arcs[r, :count] = route.arc_lengths
        segments = np.array([len(route.vertices) - 1 for route in routes], dtype=int)
        return cls(routes, vertices, arcs, segments)

    def __len__(self) -> int:
        return len(self.routes)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s, d)`` of ``(N, 2)`` points on every route: ``(R, N)`` each (non-finite points: numpy's
        ``Polyline.project``, which the compiled one does not cover)."""
        from pa_compare.compiled.projection import project

        compiled = bool(np.all(np.isfinite(points)))
        s, d = np.empty((len(self.routes), len(points))), np.empty((len(self.routes), len(points)))
        for r, route in enumerate(self.routes):
            s[r], d[r] = project(points, route.vertices, route.arc_lengths) if compiled else route.project(points)
        return s, d

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """``(R, K, 2)`` positions at arc lengths ``s`` ``(R, K)`` along each route (``Polyline.pose_at``)."""
        found = np.stack(
            [np.searchsorted(route.arc_lengths, s[r], side="right") for r, route in enumerate(self.routes)]
        )
        segment = np.clip(found - 1, 0, self.segments[:, None] - 1)
        rows = np.arange(len(self.routes))[:, None]
        start = self.vertices[rows, segment]
        direction = self.vertices[rows, segment + 1] - start
        first = self.arcs[rows, segment]
        length = self.arcs[rows, segment + 1] - first
        fraction = (s - first) / length
        return start + fraction[..., None] * direction


def encode(
    settings: LearnedSettings,
    positions: np.ndarray,
    speeds: np.ndarray,
    headings: np.ndarray,
    routes: Sequence[Polyline] | RouteBatch,
    present: np.ndarray | None = None,
) -> np.ndarray:
    """``(N, F)`` features of every vehicle of one step, all vehicles at once.

    Args:
        positions: ``(N, L, 2)`` positions, oldest first, the current one last (``L = history_steps + 1``).
        speeds: ``(N, L)`` speeds; headings: ``(N,)`` current headings.
        routes: each vehicle's lane (route centre line, continued past its ends), or their ``RouteBatch``
            (built once per set of routes by the predictor).
        present: ``(N,)`` which vehicles exist now (absent ones are no one's neighbour); default all.
    """
    count = len(positions)
    batch = routes if isinstance(routes, RouteBatch) else RouteBatch.of(routes)
    present = np.ones(count, dtype=bool) if present is None else np.asarray(present, dtype=bool)
    scale = settings.position_scale_m
    origin = positions[:, -1]
    c, s = np.cos(headings), np.sin(headings)
    rotation = np.stack((np.stack((c, s), -1), np.stack((-s, c), -1)), -2)  # world -> frame, (N, 2, 2)
    transposed = np.swapaxes(rotation, -1, -2)
    history = np.einsum("nij,nlj->nli", rotation, positions[:, :-1] - origin[:, None]) / scale
    velocity = speeds[:, -1, None] * np.stack((c, s), -1)
    arcs = np.asarray(settings.lane_arcs_m)
    rows = np.arange(count)
    # (N, N): every vehicle on vehicle i's lane (row i). Compiled: the numpy projection of N points on N
    # lanes of ~600 segments each was half of a step's time.
    along, offsets = batch.project(origin)
    lateral = offsets[rows, rows]
    points = batch.points_at(along[rows, rows, None] + arcs)  # (N, A, 2)
    # Row vectors times each rotation's transpose, batched: the same products, to the bit, as one vehicle's
    # ``(points - origin[i]) @ rotation[i].T`` (numpy's matmul; an einsum or written-out sums round
    # differently, and the closed loop amplifies 1e-16 differences into other runs).
    lanes = np.matmul(points - origin[:, None], transposed) / scale
    # The nearest present others within the radius, nearest first (ties: the lower index).
    distance = np.linalg.norm(origin[None, :, :] - origin[:, None, :], axis=-1)  # (N, N), row i: from i
    candidate = present[None, :] & (distance < settings.neighbour_radius_m) & ~np.eye(count, dtype=bool)
    order = np.argsort(np.where(candidate, distance, np.inf), axis=1, kind="stable")[:, : settings.neighbours]
    used = candidate[rows[:, None], order]  # (N, K) slot holds a neighbour
    neighbour_features = np.zeros((count, settings.neighbours, 9))
    if order.shape[1]:
        slots = np.zeros((count, order.shape[1], 9))
        found = used.sum(axis=1)  # neighbours are the first slots, so the rows 0 .. found - 1
        for k in np.unique(found[found > 0]):  # matmul of k-row matrices: k = 1 rounds otherwise than k > 1
            group = np.nonzero(found == k)[0]
            chosen = order[group, :k]
            slots[group, :k, 0:2] = np.matmul(origin[chosen] - origin[group, None], transposed[group]) / scale
            slots[group, :k, 2:4] = np.matmul(velocity[chosen] - velocity[group, None], transposed[group]) / scale
        dh = headings[order] - headings[:, None]
        slots[..., 4], slots[..., 5] = np.cos(dh), np.sin(dh)
        own_along = along[rows, rows][:, None]
        slots[..., 6] = np.minimum(np.maximum((along[rows[:, None], order] - own_along) / scale, -5.0), 5.0)
        slots[..., 7] = np.minimum(np.maximum(offsets[rows[:, None], order] / 5.0, -2.0), 2.0)
        slots[..., 8] = 1.0
        neighbour_features[:, : order.shape[1]] = np.where(used[..., None], slots, 0.0)
    return np.concatenate(
        (
            history.reshape(count, -1),
            speeds / scale,
            lanes.reshape(count, -1),
            np.clip(lateral / 5.0, -2.0, 2.0)[:, None],
            neighbour_features.reshape(count, -1),
        ),
        axis=1,
    )


def _softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def decode(settings: LearnedSettings, raw: np.ndarray, speeds: np.ndarray):
    """The network's raw ``(N, output_count)`` outputs as, in each vehicle's frame, ``(N, M)`` mode weights,
    ``(N, M, H, 2)`` means and ``(N, M, H, 2, 2)`` Cholesky factors (the torch model decodes the same way)."""
    count, modes, horizon = len(raw), settings.modes, settings.horizon_steps
    logits = raw[:, -modes:]
    body = raw[:, :-modes].reshape(count, modes, horizon, 5)
    times = settings.dt_s * np.arange(1, horizon + 1)
    base = np.zeros((count, 1, horizon, 2))
    base[..., 0] = speeds[:, None, None] * times
    means = base + settings.position_scale_m * body[..., :2]
    # Standard deviations in [min_std, max_std] and a correlation within +-max_correlation: the covariance's
    # condition number stays below (max_std / min_std)^2 (1 + c) / (1 - c) whatever the input.
    std = np.minimum(settings.min_std_m + _softplus(body[..., 2:4]), settings.max_std_m)
    rho = settings.max_correlation * np.tanh(body[..., 4])
    chol = np.zeros((count, modes, horizon, 2, 2))
    chol[..., 0, 0] = std[..., 0]
    chol[..., 1, 0] = rho * std[..., 1]
    chol[..., 1, 1] = np.sqrt(1.0 - rho * rho) * std[..., 1]
    weights = np.exp(logits - logits.max(axis=1, keepdims=True))
    return weights / weights.sum(axis=1, keepdims=True), means, chol


# ---------------------------------------------------------------------------------------------- the network


@dataclass(frozen=True)
class RoadMLP:
    """The trained network: layers ``(W, b)`` (ReLU between), the feature normalisation and its settings."""

    settings: LearnedSettings
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    feature_mean: np.ndarray
    feature_std: np.ndarray
    metadata: dict = field(default_factory=dict)

    def forward(self, features: np.ndarray) -> np.ndarray:
        x = (features - self.feature_mean) / self.feature_std
        for index, (weight, bias) in enumerate(self.layers):
            x = x @ weight + bias
            if index < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return x

    def predict_frame(self, features: np.ndarray, speeds: np.ndarray):
        """Mode weights, means and Cholesky factors in each vehicle's frame (see ``decode``)."""
        return decode(self.settings, self.forward(features), speeds)

    def save(self, path: str | Path, metadata: dict | None = None) -> Path:
        """Write the weights (``.npz``) and, beside it, the metadata (``.json``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"weight_{k}": w.astype(np.float32) for k, (w, _) in enumerate(self.layers)}
        arrays |= {f"bias_{k}": b.astype(np.float32) for k, (_, b) in enumerate(self.layers)}
        metadata = dict(metadata if metadata is not None else self.metadata)
        metadata |= {"format": WEIGHTS_FORMAT, "settings": self.settings.to_json()}
        with path.open("wb") as handle:
            np.savez_compressed(
                handle,
                format=np.array(WEIGHTS_FORMAT),
                settings=np.array(json.dumps(self.settings.to_json())),
                layer_count=np.array(len(self.layers)),
                feature_mean=self.feature_mean.astype(np.float32),
                feature_std=self.feature_std.astype(np.float32),
                **arrays,
            )
        path.with_suffix(".json").write_text(json.dumps(metadata, indent=2, sort_keys=True) + "\n")
        return path


def load_weights(path: str | Path | None = None) -> RoadMLP:
    """The network of weights file ``path`` (default: the shipped one); ``LearnedPredictorError`` naming the
    file and ``WEIGHTS_FORMAT`` if it is missing, corrupt or of another format."""
    path = Path(path) if path else DEFAULT_WEIGHTS
    hint = "regenerate it with `pa-compare train-predictor`"
    if not path.is_file():
        raise LearnedPredictorError(f"{path}: weights file not found (expected format {WEIGHTS_FORMAT}); {hint}")
    try:
        with np.load(path, allow_pickle=False) as data:
            found = str(data["format"]) if "format" in data else "none"
            if found != WEIGHTS_FORMAT:
                raise LearnedPredictorError(
                    f"{path}: weights file of format {found!r}, expected format {WEIGHTS_FORMAT}; {hint}"
                )
            settings = LearnedSettings.from_json(json.loads(str(data["settings"])))
            layers = tuple(
                (data[f"weight_{k}"].astype(float), data[f"bias_{k}"].astype(float))
                for k in range(int(data["layer_count"]))
            )
            mean, std = data["feature_mean"].astype(float), data["feature_std"].astype(float)
    except LearnedPredictorError:
        raise
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise LearnedPredictorError(
            f"{path}: corrupt weights file ({type(error).__name__}: {error}); expected format {WEIGHTS_FORMAT}; {hint}"
        ) from error
    sizes = [settings.feature_count, *settings.hidden, settings.output_count]
    shapes_ok = len(layers) == len(sizes) - 1 and all(
        w.shape == (sizes[k], sizes[k + 1]) and b.shape == (sizes[k + 1],) for k, (w, b) in enumerate(layers)
    )
    if not shapes_ok or mean.shape != (settings.feature_count,) or std.shape != mean.shape:
        raise LearnedPredictorError(
            f"{path}: corrupt weights file (layer shapes do not match its settings); expected format {WEIGHTS_FORMAT}; "
            f"{hint}"
        )
    if not all(np.all(np.isfinite(a)) for layer in layers for a in layer) or not np.all(std > 0):
        raise LearnedPredictorError(
            f"{path}: corrupt weights file (non-finite values); expected format {WEIGHTS_FORMAT}"
        )
    metadata_path = path.with_suffix(".json")
    metadata = json.loads(metadata_path.read_text()) if metadata_path.is_file() else {}
    return RoadMLP(settings, layers, mean, std, metadata)


# ---------------------------------------------------------------------------------------------- mixtures


def to_world(means: np.ndarray, chol: np.ndarray, origin: np.ndarray, headings: np.ndarray):
    """Frame means ``(N, M, H, 2)`` and Cholesky factors ``(N, M, H, 2, 2)`` as world means and covariances."""
    c, s = np.cos(headings), np.sin(headings)
    rotation = np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)  # frame -> world, (N, 2, 2)
    world_means = np.einsum("nij,nmhj->nmhi", rotation, means) + origin[:, None, None]
    factor = np.einsum("nij,nmhjk->nmhik", rotation, chol)
    return world_means, factor @ np.swapaxes(factor, -1, -2)


def moment_match(weights: np.ndarray, means: np.ndarray, covariances: np.ndarray):
    """The one-Gaussian moment match of ``(N, M)`` weights, ``(N, M, H, 2)`` means, ``(N, M, H, 2, 2)``
    covariances: ``(N, H, 2)`` and ``(N, H, 2, 2)``."""
    mean = np.einsum("nm,nmhi->nhi", weights, means)
    spread = means - mean[:, None]
    covariance = np.einsum("nm,nmhij->nhij", weights, covariances + spread[..., :, None] * spread[..., None, :])
    return mean, 0.5 * (covariance + np.swapaxes(covariance, -1, -2))


#: ``gaussians`` skips ``Prediction``'s checks only for covariances this far inside what they accept: an
#: eigenvalue ratio below 1e10 (``MAX_COVARIANCE_CONDITION`` is 1e12), so rounding cannot flip the verdict.
_CLEARLY_CONDITIONED = 1e10
#: The fields ``gaussians`` fills; if ``Prediction`` ever has others, it uses the constructor instead.
_PREDICTION_FIELDS = ("weights", "means", "covariances")


def gaussians(means: np.ndarray, covariances: np.ndarray) -> tuple[Prediction, ...]:
    """``Prediction.gaussian(means[i], covariances[i])`` for every vehicle ``i`` of ``(N, H, 2)`` means and
    ``(N, H, 2, 2)`` covariances, checked once for the whole step.

    ``Prediction``'s own checks (finite, symmetric, positive definite, condition number, with ``eigvalsh``)
    run per object and took half of a step's time. Here all covariances are checked at once in closed
    form (a symmetric 2x2 block's eigenvalues); when every value is finite, every block exactly symmetric
    and its eigenvalues positive with a ratio below ``_CLEARLY_CONDITIONED``, ``Prediction`` would accept
    each, and each is filled as its constructor fills it (weights 1, read-only C-ordered float arrays).
    Anything else goes through the constructor, so a bad prediction raises ``Prediction``'s own error.
    """
    means = np.asarray(means, dtype=float)
    covariances = np.asarray(covariances, dtype=float)
    a, b, c = covariances[..., 0, 0], covariances[..., 0, 1], covariances[..., 1, 1]
    half_trace, half_gap = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
    low, high = half_trace - half_gap, half_trace + half_gap
    clear = (
        tuple(f.name for f in dataclasses.fields(Prediction)) == _PREDICTION_FIELDS
        and means.ndim == 3
        and covariances.shape == means.shape + (2,)
        and bool(np.all(np.isfinite(means)))
        and bool(np.all(np.isfinite(covariances)))
        and bool(np.all(b == covariances[..., 1, 0]))
        and bool(np.all(low * _CLEARLY_CONDITIONED > high))
        and bool(np.all(high > 0.0))
    )
    if not clear:
        return tuple(Prediction.gaussian(m, c) for m, c in zip(means, covariances))
    weights = np.ones((means.shape[1], 1))
    weights.flags.writeable = False
    predictions = []
    for mean, covariance in zip(means, covariances):
        prediction = object.__new__(Prediction)  # checked above: filled as Prediction.__post_init__ fills it
        for name, value in (("weights", weights), ("means", mean[:, None, :]), ("covariances", covariance[:, None])):
            value = np.array(value, dtype=float, order="C")
            value.flags.writeable = False
            object.__setattr__(prediction, name, value)
        predictions.append(prediction)
    return tuple(predictions)


@dataclass(frozen=True)
class LearnedRoadPredictions(RoadPredictions):
    """``RoadPredictions`` with the network's modes: ``mode_weights`` ``(N, M)``, ``all_mode_means``
    ``(N, M, H, 2)`` and ``all_mode_covariances`` ``(N, M, H, 2, 2)`` (world frame)."""

    mode_weights: np.ndarray = None  # type: ignore[assignment]
    all_mode_means: np.ndarray = None  # type: ignore[assignment]
    all_mode_covariances: np.ndarray = None  # type: ignore[assignment]


def _headings_along(start: np.ndarray, means: np.ndarray, current: np.ndarray) -> np.ndarray:
    """``(N, H)`` headings of the mean paths (the current heading while a vehicle barely moves)."""
    points = np.concatenate((start[:, None], means), axis=1)
    step = np.diff(points, axis=1)
    heading = np.arctan2(step[..., 1], step[..., 0])
    moving = np.linalg.norm(step, axis=-1) > 0.05
    # Each step takes the heading of the last moving step up to it (the current heading before any).
    padded = np.concatenate((current[:, None], heading), axis=1)
    index = np.maximum.accumulate(
        np.where(np.concatenate((np.ones((len(heading), 1), bool), moving), 1), np.arange(padded.shape[1]), 0), axis=1
    )
    return np.take_along_axis(padded, index, axis=1)[:, 1:]


def _go_yield(weights: np.ndarray, means: np.ndarray, origin: np.ndarray):
    """The modes in two groups by distance travelled (see the module docs): go weights and group means."""
    travelled = np.linalg.norm(means[:, :, -1] - origin[:, None], axis=-1)  # (N, M)
    go = travelled >= np.sum(weights * travelled, axis=1, keepdims=True) - 1e-9
    go_weight = np.sum(weights * go, axis=1)
    groups = np.empty((len(weights), 2) + means.shape[2:])
    for index, mask in enumerate((go, ~go)):
        w = weights * mask
        total = w.sum(axis=1)
        w = np.where(total[:, None] > 0, w / np.maximum(total[:, None], 1e-300), weights)  # empty: the mixture
        groups[:, index] = np.einsum("nm,nmhi->nhi", w, means)
    return go_weight, groups


class LearnedRoadPredictor:
    """The ``RoadPredictionModel`` of a trained ``RoadMLP``; it remembers the last second of joint states."""

    def __init__(
        self,
        routes: Sequence[Polyline],
        horizon_steps: int,
        dt_s: float,
        weights: RoadMLP | str | Path | None = None,
    ) -> None:
        self.network = weights if isinstance(weights, RoadMLP) else load_weights(weights)
        settings = self.network.settings
        self.routes = tuple(routes)
        self._batch = RouteBatch.of(self.routes)  # the lanes as padded arrays, built once
        self.horizon_steps = int(horizon_steps)
        check_positive("dt_s", dt_s)
        if abs(dt_s - settings.dt_s) > 1e-9:
            raise ValueError(f"dt_s: the learned road predictor was trained at {settings.dt_s} s steps, got {dt_s}")
        if not 1 <= self.horizon_steps <= settings.horizon_steps:
            raise ValueError(
                f"horizon_steps: the learned road predictor predicts 1..{settings.horizon_steps} steps, "
                f"got {horizon_steps}"
            )
        self._history: list[np.ndarray] = []

    def reset(self) -> None:
        self._history = []

    def predict(self, joint_state: np.ndarray) -> LearnedRoadPredictions:
        joint_state = check_finite("joint_state", np.asarray(joint_state, dtype=float))
        count = len(self.routes)
        if joint_state.shape != (count, 5):
            raise ValueError(f"joint_state: expected shape ({count}, 5), got {joint_state.shape}")
        length = self.network.settings.history_steps + 1
        self._history = [*self._history[-(length - 1) :], joint_state.copy()]
        history = np.stack(self._history, axis=1)  # (N, l, 5)
        known = history.shape[1]
        positions = np.zeros((count, length, 2))
        speeds = np.zeros((count, length))
        headings = np.zeros((count, length))
        positions[:, -known:], speeds[:, -known:], headings[:, -known:] = (
            history[..., :2],
            history[..., 3],
            history[..., 2],
        )
        valid = np.zeros((count, length), dtype=bool)
        # A remembered state far from the current one is not this vehicle's past: a replayed vehicle that
        # has just entered was parked at ``ABSENT_POSITION_M`` (10^6 m away) before. Only the run of
        # plausible states up to now counts; the rest is continued backward at constant velocity (as at an
        # episode's start). Without this its first second of predictions came from 10^6 m features.
        near = np.linalg.norm(history[..., :2] - joint_state[:, None, :2], axis=-1) <= MAX_HISTORY_JUMP_M
        valid[:, -known:] = np.cumprod(near[:, ::-1], axis=1)[:, ::-1].astype(bool)
        positions, speeds = pad_history(positions, speeds, headings, valid)
        return self.predict_from_history(positions, speeds, joint_state[:, 2])

    def predict_from_history(
        self, positions: np.ndarray, speeds: np.ndarray, headings: np.ndarray, present: np.ndarray | None = None
    ) -> LearnedRoadPredictions:
        """Predictions from padded histories (``encode``'s arguments)."""
        settings, horizon = self.network.settings, self.horizon_steps
        features = encode(settings, positions, speeds, headings, self._batch, present)
        weights, means, chol = self.network.predict_frame(features, speeds[:, -1])
        origin = positions[:, -1]
        world_means, covariances = to_world(means[:, :, :horizon], chol[:, :, :horizon], origin, headings)
        mean, covariance = moment_match(weights, world_means, covariances)
        go_weights, groups = _go_yield(weights, world_means, origin)
        return LearnedRoadPredictions(
            predictions=gaussians(mean, covariance),
            headings=_headings_along(origin, mean, headings),
            go_weights=go_weights,
            mode_means=groups,
            mode_weights=weights,
            all_mode_means=world_means,
            all_mode_covariances=covariances,
        )

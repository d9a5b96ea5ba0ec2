"""A road-aware, rule-based prediction model standing in for Wale-Net (docs/design.md, "Experiment settings" and "Calibration notes").

The paper's road experiment used Wale-Net, a learned predictor whose weights and training data
cannot be obtained here. This model keeps what the experiment depends on: one Gaussian per vehicle
and step, following the vehicle's lane, with a covariance that grows along the horizon, a speed
profile that follows the vehicle ahead, and a right-of-way convention. Any model with the
``RoadPredictionModel`` interface can replace it (a learned one included): the closed loop only
calls ``reset()`` and ``predict(joint_state)``.

For each vehicle, along its reference path, two modes:

- **go**: the speed moves toward ``go_speed_mps`` at ``go_acceleration_mps2``; behind a vehicle
  that shares the road downstream of a merge, the speed is capped at every step so that the gap to
  that vehicle's go mode stays at least ``min_gap_m + vehicle length + time_headway_s * speed``,
  with the capped speed itself (car following; the cap holds the gap whatever braking that takes, so
  a follower closing in on a standing leader is predicted to brake harder than ``max_braking_mps2``
  rather than to overlap it);
- **yield**: stop at a stop line ``stop_line_m`` before the first unresolved conflict point, braking
  as hard as needed but no harder than ``max_braking_mps2``.

The go weight is ``clip(sigmoid((t_other - t_self) / arrival_scale_s + bias), min, max)`` with the
arrival times ``t`` at the conflict point under the go profile, and the right-of-way bias
``+priority_bias`` for the vehicle with priority (main road), ``-priority_bias`` for the other
(taken over the vehicle's unresolved conflicts, the smallest). Once either vehicle of a pair is past
their conflict point, that conflict is resolved and both are predicted to go. The two modes are
merged into one Gaussian per step (moment matching), like Wale-Net's output; their own covariance is
``along_std = a + b t`` along the path and ``across_std = c + e t`` across it.

Conflict points are found from the reference paths alone: the first arc length at which one path
comes within ``conflict_distance_m`` of the other.

Variants of the rule model subclass ``RuleBasedRoadPredictor`` and override its two hooks,
``arrival_time`` (how the arrival times of the sigmoid are estimated) and ``yield_profile`` (the
yield mode of one vehicle); docs/studies/lane_merge_deadlock/study.py does so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pa_compare.core.roads import Polyline
from pa_compare.core.types import Prediction
from pa_compare.core.validation import check_finite, check_non_negative, check_positive
from pa_compare.costs.road import ReferencePath

NO_CONFLICT = math.nan
#: The road prediction models ``RoadPredictorConfig.model`` chooses between.
ROAD_PREDICTION_MODELS = ("rule_based", "learned", "constant_velocity")


@dataclass(frozen=True)
class RoadPredictorConfig:
    """Settings of the rule-based road predictor (docs/design.md, "Calibration notes", gives the measured ones).

    Attributes:
        go_speed_mps, go_acceleration_mps2: the go mode's speed target and how fast it is reached.
        max_braking_mps2: the yield mode's hardest braking.
        stop_line_m: the yield mode stops this far before the conflict point (along its path).
        priority_bias: added to the sigmoid's argument of the vehicle with priority, subtracted for the other.
        arrival_scale_s: the sigmoid's time scale.
        min_go_weight, max_go_weight: the go weight's clip range.
        along_std_m, along_std_growth_mps: ``along_std = along_std_m + along_std_growth_mps * t``.
        across_std_m, across_std_growth_mps: the same across the path.
        conflict_distance_m: paths closer than this are in conflict.
        lateral_time_constant_s: a vehicle's current lateral offset decays toward the centre line with it.
        time_headway_s, min_gap_m: the car-following gap (bumper to bumper: plus a vehicle length).
        model: which prediction model the road closed loop uses (``build_road_predictor``): ``rule_based``
            (this one), ``learned`` (``prediction/learned.py``, the MLP trained by ``pa-compare train-predictor``)
            or ``constant_velocity``; the settings above are the rule-based model's (constant velocity uses
            its covariance growth).
        weights: the learned model's weights file (``""``: the shipped ``prediction/weights/road_mlp.npz``).
    """

    go_speed_mps: float = 8.0
    go_acceleration_mps2: float = 2.0
    max_braking_mps2: float = 3.0
    stop_line_m: float = 8.0
    priority_bias: float = 0.5
    arrival_scale_s: float = 1.0
    min_go_weight: float = 0.02
    max_go_weight: float = 0.98
    along_std_m: float = 0.3
    along_std_growth_mps: float = 0.6
    across_std_m: float = 0.2
    across_std_growth_mps: float = 0.1
    conflict_distance_m: float = 0.5
    lateral_time_constant_s: float = 1.0
    time_headway_s: float = 1.0
    min_gap_m: float = 2.0
    model: str = "rule_based"
    weights: str = ""

    def __post_init__(self) -> None:
        if self.model not in ROAD_PREDICTION_MODELS:
            raise ValueError(
                f"model: unknown road prediction model {self.model!r}; valid: {', '.join(ROAD_PREDICTION_MODELS)}"
            )
        for name in (
            "go_speed_mps",
            "go_acceleration_mps2",
            "max_braking_mps2",
            "arrival_scale_s",
            "along_std_m",
            "across_std_m",
            "conflict_distance_m",
            "lateral_time_constant_s",
        ):
            check_positive(name, getattr(self, name))
        for name in (
            "stop_line_m",
            "priority_bias",
            "along_std_growth_mps",
            "across_std_growth_mps",
            "time_headway_s",
            "min_gap_m",
        ):
            check_non_negative(name, getattr(self, name))
        if not 0.0 <= self.min_go_weight <= self.max_go_weight <= 1.0:
            raise ValueError(
                f"min_go_weight, max_go_weight: need 0 <= min <= max <= 1, got "
                f"{self.min_go_weight}, {self.max_go_weight}"
            )


@dataclass(frozen=True)
class RoadPredictions:
    """One step's predictions of every vehicle over the horizon ``H``.

    Attributes:
        predictions: ``N`` one-Gaussian ``Prediction``s (positions at steps ``1..H``).
        headings: ``(N, H)`` predicted heading (rad), for the footprints.
        go_weights: ``(N,)`` the go mode's weight (1 once every conflict of the vehicle is resolved).
        mode_means: ``(N, 2, H, 2)`` the go and yield modes' means before merging (for recordings).
    """

    predictions: tuple[Prediction, ...]
    headings: np.ndarray
    go_weights: np.ndarray
    mode_means: np.ndarray

    @property
    def means(self) -> np.ndarray:
        """``(N, H, 2)`` the merged means."""
        return np.stack([prediction.means[:, 0] for prediction in self.predictions])

    @property
    def covariances(self) -> np.ndarray:
        """``(N, H, 2, 2)`` the merged covariances."""
        return np.stack([prediction.covariances[:, 0] for prediction in self.predictions])


class RoadPredictionModel(Protocol):
    """What the road closed loop needs from a prediction model (rule-based, learned, ...)."""

    def reset(self) -> None:
        """Forget any history, as before the first step of an episode."""
        ...

    def predict(self, joint_state: np.ndarray) -> RoadPredictions:
        """Predict every vehicle from the ``(N, 5)`` bicycle states of all vehicles."""
        ...


@dataclass(frozen=True)
class Conflict:
    """Where the paths of vehicles ``first`` and ``second`` first come close, in each one's arc length."""

    first: int
    second: int
    first_s_m: float
    second_s_m: float
    shared_downstream: bool  # the paths stay together after it (a merge), so one follows the other


def find_conflicts(
    references: Sequence[ReferencePath], conflict_distance_m: float, horizon_m: Sequence[float] | None = None
) -> tuple[Conflict, ...]:
    """Every pair's first conflict point (pairs whose paths never come close have none).

    Args:
        references: each vehicle's reference path.
        horizon_m: per vehicle, only arc lengths below this are searched (default: the whole path).
    """
    conflicts = []
    # Recorded traffic repeats routes: many pairs share their vertices, so each distinct pair of
    # vertex arrays is measured once (keyed by their bytes).
    near_paths: dict[tuple[bytes, bytes], np.ndarray] = {}
    for i in range(len(references)):
        for j in range(i + 1, len(references)):
            path_i, path_j = references[i].path, references[j].path
            limit_i = path_i.length_m if horizon_m is None else horizon_m[i]
            limit_j = path_j.length_m if horizon_m is None else horizon_m[j]
            # Only the part of path j up to its own limit can be in conflict.
            part_j = path_j.vertices[path_j.arc_lengths <= limit_j + 1e-9]
            key = (path_i.vertices.tobytes(), part_j.tobytes())
            if key not in near_paths:
                near_paths[key] = _near_vertices(path_i.vertices, part_j, conflict_distance_m)
            near = near_paths[key] & (path_i.arc_lengths <= limit_i)
            if not np.any(near):
                continue
            index = int(np.argmax(near))
            point = path_i.vertices[index]
            s_i = float(path_i.arc_lengths[index])
            s_j = float(path_j.project(point)[0])
            # A merge: 10 m further along both paths, they are still together.
            ahead_i, _ = path_i.pose_at(np.array(s_i + 10.0))
            shared = bool(path_j.distance(ahead_i) < conflict_distance_m)
            conflicts.append(Conflict(i, j, s_i, s_j, shared))
    return tuple(conflicts)


def _near_vertices(vertices: np.ndarray, other: np.ndarray, distance_m: float) -> np.ndarray:
    """``(V,)`` bool: which of ``vertices`` ``(V, 2)`` lie closer than ``distance_m`` to the polyline through
    ``other`` ``(W, 2)``. A vertex outside ``other``'s bounding box widened by ``distance_m`` is farther
    than that from every point of it, so only the vertices inside are measured (``Polyline.distance``,
    the same numbers as measuring all of them); paths that never come near cost no distance at all."""
    near = np.zeros(vertices.shape[0], dtype=bool)
    low, high = other.min(axis=0) - distance_m, other.max(axis=0) + distance_m
    inside = np.all((vertices >= low) & (vertices <= high), axis=1)
    if np.any(inside):
        near[inside] = Polyline(other).distance(vertices[inside]) < distance_m
    return near


class RuleBasedRoadPredictor:
    """The two-mode (go / yield) road predictor with a right-of-way convention; see the module docs."""

    def __init__(
        self,
        references: Sequence[ReferencePath],
        has_priority: Sequence[bool],
        vehicle_length_m: float,
        horizon_steps: int,
        dt_s: float,
        config: RoadPredictorConfig = RoadPredictorConfig(),
        goal_progress_m: Sequence[float] | None = None,
        conflicts: Sequence[Conflict] | None = None,
    ) -> None:
        if len(references) != len(has_priority):
            raise ValueError(
                f"has_priority: expected one flag per vehicle ({len(references)}), got {len(has_priority)}"
            )
        self.references = tuple(references)
        self.has_priority = np.asarray(has_priority, dtype=bool)
        self.vehicle_length_m = check_positive("vehicle_length_m", vehicle_length_m)
        self.horizon_steps = int(horizon_steps)
        self.dt_s = check_positive("dt_s", dt_s)
        self.config = config
        # Given when the caller has found them already (``RoadScenario.conflicts``), else found here.
        self.conflicts = (
            tuple(conflicts)
            if conflicts is not None
            else find_conflicts(self.references, config.conflict_distance_m, goal_progress_m)
        )
        times = self.dt_s * np.arange(1, self.horizon_steps + 1)
        along = config.along_std_m + config.along_std_growth_mps * times
        across = config.across_std_m + config.across_std_growth_mps * times
        self._mode_variances = np.stack((along**2, across**2), axis=1)  # (H, 2) in the path frame

    def reset(self) -> None:
        """Stateless: predictions depend only on the current joint state."""

    def predict(self, joint_state: np.ndarray) -> RoadPredictions:
        joint_state = check_finite("joint_state", np.asarray(joint_state, dtype=float))
        count = len(self.references)
        if joint_state.shape != (count, 5):
            raise ValueError(f"joint_state: expected shape ({count}, 5), got {joint_state.shape}")
        progress = np.empty(count)
        lateral = np.empty(count)
        for i, reference in enumerate(self.references):
            s, d = reference.path.project(joint_state[i, :2])
            progress[i], lateral[i] = float(s), float(d)
        speeds = joint_state[:, 3]
        go_s = np.stack([self._go_profile(progress[i], speeds[i]) for i in range(count)])  # (N, H)
        go_s = self._follow_leaders(go_s, progress, speeds)
        go_weights, stop_lines = self._go_weights_and_stop_lines(progress, speeds)
        yield_s = np.stack([self.yield_profile(i, progress[i], speeds[i], stop_lines[i]) for i in range(count)])
        predictions, headings, mode_means = (
            [],
            np.empty((count, self.horizon_steps)),
            np.empty((count, 2, self.horizon_steps, 2)),
        )
        decay = np.exp(-self.dt_s * np.arange(1, self.horizon_steps + 1) / self.config.lateral_time_constant_s)
        for i, reference in enumerate(self.references):
            modes = []
            for mode, arc in enumerate((go_s[i], yield_s[i])):
                position, heading = reference.path.pose_at(arc)
                normal = np.stack((-np.sin(heading), np.cos(heading)), axis=-1)
                mean = position + (lateral[i] * decay)[:, None] * normal
                modes.append((mean, self._mode_covariances(heading)))
                mode_means[i, mode] = mean
            mean, covariance = _merge_two(modes[0], modes[1], go_weights[i])
            predictions.append(Prediction.gaussian(mean, covariance))
            _, headings[i] = reference.path.pose_at(go_weights[i] * go_s[i] + (1.0 - go_weights[i]) * yield_s[i])
        return RoadPredictions(tuple(predictions), headings, go_weights, mode_means)

    def _go_profile(self, s: float, v: float) -> np.ndarray:
        """``(H,)`` arc lengths of the go mode: speed toward ``go_speed`` at ``go_acceleration``."""
        config = self.config
        arcs = np.empty(self.horizon_steps)
        for k in range(self.horizon_steps):
            change = np.clip(
                config.go_speed_mps - v,
                -config.go_acceleration_mps2 * self.dt_s,
                config.go_acceleration_mps2 * self.dt_s,
            )
            s += (v + 0.5 * change) * self.dt_s
            v += change
            arcs[k] = s
        return arcs

    def arrival_time(self, s: float, v: float, target_s: float) -> float:
        """Seconds until the go profile from ``(s, v)`` reaches ``target_s`` (0 if already there):
        constant acceleration (or deceleration) to ``go_speed``, then that speed. A subclass hook."""
        gap = target_s - s
        if gap <= 0.0:
            return 0.0
        target_v, rate = self.config.go_speed_mps, self.config.go_acceleration_mps2
        sign = 1.0 if target_v >= v else -1.0
        ramp_time = abs(target_v - v) / rate
        ramp_distance = 0.5 * (v + target_v) * ramp_time
        if ramp_distance >= gap:  # reached during the ramp: gap = v t + sign rate t^2 / 2
            discriminant = max(v * v + 2.0 * sign * rate * gap, 0.0)
            return (math.sqrt(discriminant) - v) / (sign * rate) if sign > 0 else (v - math.sqrt(discriminant)) / rate
        return ramp_time + (gap - ramp_distance) / target_v

    def yield_profile(self, vehicle: int, s: float, v: float, stop_s: float) -> np.ndarray:
        """``(H,)`` arc lengths of vehicle ``vehicle``'s yield mode from ``(s, v)``: brake to stand at
        ``stop_s`` (at most ``max_braking``); with no stop line (NaN) the go profile. A subclass hook."""
        if math.isnan(stop_s):
            return self._go_profile(s, v)
        gap = stop_s - s
        braking = self.config.max_braking_mps2 if gap <= 0.0 else min(v * v / (2.0 * gap), self.config.max_braking_mps2)
        arcs = np.empty(self.horizon_steps)
        for k in range(self.horizon_steps):
            change = -min(braking * self.dt_s, v)
            s += (v + 0.5 * change) * self.dt_s
            v += change
            arcs[k] = s
        return arcs

    def _passed(self, s: float, conflict_s: float) -> bool:
        return s > conflict_s + self.vehicle_length_m

    def _go_weights_and_stop_lines(self, progress: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per vehicle, the go weight and the yield mode's stop line (NaN: nothing to yield to)."""
        config = self.config
        count = len(progress)
        weights = np.ones(count)
        stop_lines = np.full(count, NO_CONFLICT)
        for conflict in self.conflicts:
            i, j = conflict.first, conflict.second
            if self._passed(progress[i], conflict.first_s_m) or self._passed(progress[j], conflict.second_s_m):
                continue
            t_i = self.arrival_time(progress[i], speeds[i], conflict.first_s_m)
            t_j = self.arrival_time(progress[j], speeds[j], conflict.second_s_m)
            bias = config.priority_bias * (float(self.has_priority[i]) - float(self.has_priority[j]))
            w_i = _sigmoid((t_j - t_i) / config.arrival_scale_s + bias)
            clipped = np.clip([w_i, 1.0 - w_i], config.min_go_weight, config.max_go_weight)
            for vehicle, weight, conflict_s in (
                (i, clipped[0], conflict.first_s_m),
                (j, clipped[1], conflict.second_s_m),
            ):
                weights[vehicle] = min(weights[vehicle], weight)
                stop = conflict_s - config.stop_line_m
                stop_lines[vehicle] = stop if math.isnan(stop_lines[vehicle]) else min(stop_lines[vehicle], stop)
        return weights, stop_lines

    def _follow_leaders(self, go_s: np.ndarray, progress: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Cap each go mode behind the go mode of the vehicle ahead, on paths that merge.

        Only once the merge is resolved (a vehicle is past it) is there a leader; before that the
        go and yield weights decide who goes first. The follower is integrated step by step as the
        go profile is, with its speed at the end of each step capped so that
        ``leader - s_k >= min_gap + length + time_headway * v_k`` (``s_k = s_{k-1} + (v_{k-1} + v_k) dt / 2``),
        and never below zero: a follower already too close brakes to a stand within the step.
        """
        config = self.config
        capped = go_s.copy()
        dt, headway = self.dt_s, config.time_headway_s
        for conflict in self.conflicts:
            if not conflict.shared_downstream:
                continue
            merge = {conflict.first: conflict.first_s_m, conflict.second: conflict.second_s_m}
            past = [vehicle for vehicle in merge if self._passed(progress[vehicle], merge[vehicle])]
            if not past:
                continue
            # Downstream coordinate: arc length past the merge point, comparable between the paths.
            leader = max(past, key=lambda vehicle: progress[vehicle] - merge[vehicle])
            follower = conflict.second if leader == conflict.first else conflict.first
            leader_arc = capped[leader] - merge[leader] + merge[follower]
            s, v = float(progress[follower]), float(speeds[follower])
            for k in range(self.horizon_steps):
                change = np.clip(
                    config.go_speed_mps - v, -config.go_acceleration_mps2 * dt, config.go_acceleration_mps2 * dt
                )
                room = leader_arc[k] - config.min_gap_m - self.vehicle_length_m - s - 0.5 * v * dt
                v_next = min(v + change, max(room / (0.5 * dt + headway), 0.0))
                # Another conflict may already hold this vehicle further back: keep the lower position.
                s_next = min(s + 0.5 * (v + v_next) * dt, capped[follower, k])
                v = max(2.0 * (s_next - s) / dt - v, 0.0) if s_next < s + 0.5 * (v + v_next) * dt else v_next
                s = max(s_next, s)  # never predicted to reverse
                capped[follower, k] = s
        return capped

    def _mode_covariances(self, headings: np.ndarray) -> np.ndarray:
        """``(H, 2, 2)`` the mode covariance rotated from the path frame into the world frame."""
        c, s = np.cos(headings), np.sin(headings)
        rotation = np.stack((np.stack((c, -s), axis=-1), np.stack((s, c), axis=-1)), axis=-2)  # (H, 2, 2)
        return np.einsum("hij,hj,hkj->hik", rotation, self._mode_variances, rotation)


def _sigmoid(value: float) -> float:
    # exp overflows beyond ~709: an absent (parked far away) vehicle gives such arguments. Capping at
    # 700 changes nothing else (the result is then below 1e-304 either way).
    return 1.0 / (1.0 + math.exp(min(-value, 700.0)))


def _merge_two(
    first: tuple[np.ndarray, np.ndarray], second: tuple[np.ndarray, np.ndarray], first_weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """The moment-matched Gaussian of a two-mode mixture: ``(H, 2)`` mean and ``(H, 2, 2)`` covariance."""
    (mean_a, cov_a), (mean_b, cov_b) = first, second
    w = float(first_weight)
    mean = w * mean_a + (1.0 - w) * mean_b
    spread = mean_a - mean_b
    covariance = w * cov_a + (1.0 - w) * cov_b + w * (1.0 - w) * np.einsum("hi,hj->hij", spread, spread)
    return mean, covariance


class ConstantVelocityRoadPredictor:
    """Every vehicle keeps its speed and heading; the covariance grows as the rule-based modes' do
    (``along_std`` along the heading, ``across_std`` across it). A baseline."""

    def __init__(
        self, count: int, horizon_steps: int, dt_s: float, config: RoadPredictorConfig = RoadPredictorConfig()
    ):
        self.count, self.horizon_steps, self.dt_s = int(count), int(horizon_steps), check_positive("dt_s", dt_s)
        times = self.dt_s * np.arange(1, self.horizon_steps + 1)
        along = config.along_std_m + config.along_std_growth_mps * times
        across = config.across_std_m + config.across_std_growth_mps * times
        self._variances = np.stack((along**2, across**2), axis=1)
        self._times = times

    def reset(self) -> None:
        """Stateless."""

    def predict(self, joint_state: np.ndarray) -> RoadPredictions:
        joint_state = check_finite("joint_state", np.asarray(joint_state, dtype=float))
        if joint_state.shape != (self.count, 5):
            raise ValueError(f"joint_state: expected shape ({self.count}, 5), got {joint_state.shape}")
        heading = joint_state[:, 2]
        c, s = np.cos(heading), np.sin(heading)
        means = (
            joint_state[:, None, :2]
            + (joint_state[:, 3, None] * self._times)[..., None] * np.stack((c, s), -1)[:, None]
        )
        rotation = np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)  # (N, 2, 2)
        covariances = np.einsum("nij,hj,nkj->nhik", rotation, self._variances, rotation)
        return RoadPredictions(
            tuple(Prediction.gaussian(means[i], covariances[i]) for i in range(self.count)),
            np.repeat(heading[:, None], self.horizon_steps, axis=1),
            np.ones(self.count),
            np.repeat(means[:, None], 2, axis=1),
        )


def build_road_predictor(
    references: Sequence[ReferencePath],
    has_priority: Sequence[bool],
    vehicle_length_m: float,
    horizon_steps: int,
    dt_s: float,
    config: RoadPredictorConfig = RoadPredictorConfig(),
    goal_progress_m: Sequence[float] | None = None,
    conflicts: Sequence[Conflict] | None = None,
) -> RoadPredictionModel:
    """The road prediction model ``config.model`` chooses, with ``RuleBasedRoadPredictor``'s arguments.

    The learned model is imported only when chosen (it needs no torch, only its weights file).
    """
    if config.model == "learned":
        from pa_compare.prediction.learned import LearnedRoadPredictor

        return LearnedRoadPredictor(
            [reference.path for reference in references], horizon_steps, dt_s, config.weights or None
        )
    if config.model == "constant_velocity":
        return ConstantVelocityRoadPredictor(len(references), horizon_steps, dt_s, config)
    return RuleBasedRoadPredictor(
        references, has_priority, vehicle_length_m, horizon_steps, dt_s, config, goal_progress_m, conflicts
    )

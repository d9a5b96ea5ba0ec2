"""The road planning problem and its cost (docs/design.md, "Experiment settings"), in numpy.

The cost of a plan of bicycle states (``pa_compare.core.dynamics``) is the sum of the terms declared
in ``pa_compare.costs.terms.ROAD_TERMS`` (progress, lateral, speed, boundary, collision,
predictability, effort; their formulas and units are written there and nowhere else), computed on
the Frenet coordinates ``(s_k, d_k)`` of the centre of gravity on the vehicle's reference path.

Footprints are covered by ``C`` equal circles along the body axis (``Footprint``). The collision
overlap of an ego circle with another vehicle's circle whose centre is uncertain is the expected
value of a Gaussian-shaped contact kernel (the formula is the ``collision`` declaration). It is
probability-like: 1 for coincident certain circles, and a wider prediction spreads the same
mass thinner instead of blocking more road (docs/design.md, "Calibration notes": an unnormalised term makes planners
silently more conservative as predictions widen). With the default fraction 0.5 the kernel is
``exp(-2) = 0.14`` where two circles touch, 0.31 for two cars side by side touching, and about 0.01
for two cars driving in adjacent 3.5 m lanes, so lane-keeping neighbours barely repel each other. The numba kernel of the road MPPI planner is the
hot path's twin of ``road_cost_terms``; ``tests/planners/mppi/test_road_mppi.py`` checks that they agree.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.kl import _inverse_and_logdet, gaussian_kl_quadratic_form
from pa_compare.core.roads import Polyline, RoadError, RoadNetwork
from pa_compare.core.types import Prediction
from pa_compare.core.validation import (
    check_covariance,
    check_discount,
    check_finite,
    check_non_negative,
    check_positive,
)
from pa_compare.costs.terms import ROAD_TERMS, term_names

ROAD_COST_TERMS: tuple[str, ...] = term_names(ROAD_TERMS)


@dataclass(frozen=True)
class ReferencePath:
    """A vehicle's reference path with the room to the road's edge on either side.

    Attributes:
        path: the centre line of the vehicle's route, resampled (``spacing_m``) and extended past its
            end so a plan near the goal still has a path under it.
        room_left_m, room_right_m: ``(P,)`` lateral distance (m) from each vertex to the left / right
            boundary of its lane; the extension repeats the last values.
        spacing_m: the resampling step (m); the planners' windowed projection relies on it.
    """

    path: Polyline
    room_left_m: np.ndarray
    room_right_m: np.ndarray
    spacing_m: float

    def __post_init__(self) -> None:
        count = len(self.path.vertices)
        for name in ("room_left_m", "room_right_m"):
            value = np.ascontiguousarray(getattr(self, name), dtype=float)
            if value.shape != (count,):
                raise ValueError(f"{name}: expected shape ({count},), got {value.shape}")
            check_finite(name, value)
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @classmethod
    def from_route(
        cls,
        network: RoadNetwork,
        route: tuple[int, ...],
        element: str,
        spacing_m: float = 0.5,
        extension_m: float = 60.0,
    ) -> ReferencePath:
        """The resampled centre line of ``route``; raises ``RoadError`` naming ``element`` if it leaves the road."""
        network.check_route(route, element)
        path = network.route_centre(route).resampled(spacing_m)
        left, right = network.route_half_widths(route, path.vertices, element)
        extension = int(math.ceil(extension_m / spacing_m))
        end, heading = path.vertices[-1], path.vertices[-1] - path.vertices[-2]
        heading = heading / np.linalg.norm(heading)
        extra = end + spacing_m * np.arange(1, extension + 1)[:, None] * heading
        extended = Polyline(np.vstack((path.vertices, extra)))
        return cls(
            extended,
            np.concatenate((left, np.full(extension, left[-1]))),
            np.concatenate((right, np.full(extension, right[-1]))),
            spacing_m,
        )

    def room_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Room (m) to the left and right at arc lengths ``s``, linearly interpolated (held past the ends)."""
        arc = self.path.arc_lengths
        return np.interp(s, arc, self.room_left_m), np.interp(s, arc, self.room_right_m)


@dataclass(frozen=True)
class Footprint:
    """A vehicle's box covered by ``count`` circles along its body axis."""

    length_m: float
    width_m: float
    count: int = 3

    def __post_init__(self) -> None:
        check_positive("length_m", self.length_m)
        check_positive("width_m", self.width_m)
        if not isinstance(self.count, int) or self.count < 1:
            raise ValueError(f"count: must be a positive integer, got {self.count!r}")

    @classmethod
    def of(cls, parameters: BicycleParameters, count: int = 3) -> Footprint:
        return cls(parameters.length_m, parameters.width_m, count)

    @property
    def radius_m(self) -> float:
        """Radius of each circle: it covers its ``length / count`` slice of the box."""
        return math.hypot(self.length_m / (2 * self.count), self.width_m / 2)

    @property
    def offsets_m(self) -> np.ndarray:
        """``(C,)`` circle centres along the body axis, from the centre (m)."""
        slice_m = self.length_m / self.count
        return -self.length_m / 2 + slice_m * (np.arange(self.count) + 0.5)

    def circles(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """``(..., C, 2)`` circle centres of vehicles at ``(..., 2)`` positions and ``(...)`` headings."""
        axis = np.stack((np.cos(headings), np.sin(headings)), axis=-1)
        return np.asarray(positions)[..., None, :] + self.offsets_m[:, None] * axis[..., None, :]

    def corners(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """``(..., 4, 2)`` box corners, counter-clockwise from rear right."""
        along = np.stack((np.cos(headings), np.sin(headings)), axis=-1)[..., None, :]
        across = np.stack((-np.sin(headings), np.cos(headings)), axis=-1)[..., None, :]
        signs = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        return (
            np.asarray(positions)[..., None, :]
            + signs[:, :1] * self.length_m / 2 * along
            + signs[:, 1:] * self.width_m / 2 * across
        )


@dataclass(frozen=True)
class PredictedVehicles:
    """The other vehicles as the ego's collision term sees them over its horizon.

    Attributes:
        circles: ``(H, O, C, 2)`` predicted footprint circle centres (m), steps ``1..H``.
        covariances: ``(H, O, 2, 2)`` the uncertainty of each vehicle's predicted position (m^2).
        radius_m: their circles' radius.
    """

    circles: np.ndarray
    covariances: np.ndarray
    radius_m: float

    def __post_init__(self) -> None:
        circles = check_finite("circles", np.asarray(self.circles, dtype=float))
        if circles.ndim != 4 or circles.shape[-1] != 2:
            raise ValueError(f"circles: expected shape (H, O, C, 2), got {circles.shape}")
        covariances = np.asarray(self.covariances, dtype=float)
        if covariances.shape != circles.shape[:2] + (2, 2):
            raise ValueError(f"covariances: expected shape {circles.shape[:2] + (2, 2)}, got {covariances.shape}")
        if covariances.size:
            check_covariance("covariances", covariances)
        check_positive("radius_m", self.radius_m)
        object.__setattr__(self, "circles", circles)
        object.__setattr__(self, "covariances", covariances)

    @classmethod
    def none(cls, horizon_steps: int, circle_count: int = 3) -> PredictedVehicles:
        return cls(np.zeros((horizon_steps, 0, circle_count, 2)), np.zeros((horizon_steps, 0, 2, 2)), 1.0)

    @property
    def count(self) -> int:
        return self.circles.shape[1]


@dataclass(frozen=True)
class RoadCostConfig:
    """Weights of the road cost (``pa_compare.costs.terms.ROAD_TERMS`` gives the formulas); defaults are the
    authors' settings where they are known (docs/design.md, "Experiment settings").

    Attributes:
        progress_weight, lateral_weight, speed_weight, target_speed_mps: weights of the
            ``progress``, ``lateral`` and ``speed`` terms and the speed they pull toward (m/s).
        boundary_weight: weight of the squared hinges beyond the lane's edges.
        collision_weight: weight of the summed overlaps (each in [0, 1]) with the other vehicles.
        collision_length_fraction: the contact kernel's length as a fraction of the two circle radii.
        predictability_weight: lambda; discount: gamma in (0, 1]; planned_position_std_m: Sigma_q = std^2 I.
        acceleration_weight, steer_rate_weight: control effort (0: the authors' road cost has none).
    """

    progress_weight: float = 0.3
    lateral_weight: float = 5.0
    speed_weight: float = 0.05
    target_speed_mps: float = 6.0
    boundary_weight: float = 50.0
    collision_weight: float = 20.0
    collision_length_fraction: float = 0.5
    predictability_weight: float = 0.0
    discount: float = 0.9
    planned_position_std_m: float = 0.1
    acceleration_weight: float = 0.0
    steer_rate_weight: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "progress_weight",
            "lateral_weight",
            "speed_weight",
            "target_speed_mps",
            "boundary_weight",
            "collision_weight",
            "predictability_weight",
            "acceleration_weight",
            "steer_rate_weight",
        ):
            check_non_negative(name, getattr(self, name))
        check_discount("discount", self.discount)
        check_positive("collision_length_fraction", self.collision_length_fraction)
        check_positive("planned_position_std_m", self.planned_position_std_m)

    @property
    def planned_covariance(self) -> np.ndarray:
        return self.planned_position_std_m**2 * np.eye(2)


@dataclass(frozen=True)
class RoadPlanningProblem:
    """What a road planner is asked at one step.

    Attributes:
        state: ``(5,)`` the ego's bicycle state.
        reference: the ego's reference path.
        ego_prediction: the shared model's prediction of the ego (``H`` steps), or ``None``.
        others: the other vehicles' predicted footprints.
        footprint: the ego's footprint.
    """

    state: np.ndarray
    reference: ReferencePath
    ego_prediction: Prediction | None
    others: PredictedVehicles
    footprint: Footprint

    def __post_init__(self) -> None:
        state = check_finite("state", np.asarray(self.state, dtype=float))
        if state.shape != (5,):
            raise ValueError(f"state: expected a bicycle state of shape (5,), got {state.shape}")
        object.__setattr__(self, "state", state)


@dataclass(frozen=True)
class CollisionTables:
    """Per (step, other vehicle) constants of the overlap: ``S^-1`` ``(H, O, 2, 2)`` and ``r^2 / sqrt(det S)`` ``(H, O)``."""

    inverses: np.ndarray
    scales: np.ndarray

    @classmethod
    def build(
        cls, others: PredictedVehicles, ego_radius_m: float, config: RoadCostConfig, cache: dict | None = None
    ) -> CollisionTables:
        """The tables of ``others``; with ``cache`` (a dict the caller keeps, e.g. one per planner), the
        tables of exactly equal inputs are built once and returned again (read-only): the predictor
        repeats its covariances from step to step (a vehicle whose modes agree), and LAPACK's ``inv``
        and ``det`` of the same numbers give the same numbers. At most ``COLLISION_CACHE_SIZE`` entries,
        the oldest dropped first."""
        if cache is None:
            return cls._compute(others, ego_radius_m, config)
        covariances = others.covariances
        key = (config, float(ego_radius_m), float(others.radius_m), covariances.shape, covariances.tobytes())
        tables = cache.get(key)
        if tables is None:
            tables = cls._compute(others, ego_radius_m, config)
            _frozen(tables.inverses)
            _frozen(tables.scales)
            if len(cache) >= COLLISION_CACHE_SIZE:
                del cache[next(iter(cache))]
            cache[key] = tables
        return tables

    @classmethod
    def _compute(cls, others: PredictedVehicles, ego_radius_m: float, config: RoadCostConfig) -> CollisionTables:
        length_sq, planned, kernel = _collision_constants(config, ego_radius_m, others.radius_m)
        total = others.covariances + planned + kernel
        return cls(np.linalg.inv(total), length_sq / np.sqrt(np.linalg.det(total)))


#: Entries of a ``CollisionTables.build`` cache (a few seconds of one vehicle's predictions).
COLLISION_CACHE_SIZE = 64


def predictability_step_weights(config: RoadCostConfig, horizon_steps: int) -> np.ndarray:
    """``(H,)`` ``lambda gamma^k`` for ``k = 1..H``."""
    return config.predictability_weight * config.discount ** np.arange(1, horizon_steps + 1)


# What the tables need besides the predictions: a function of the (frozen, hashable) config and a few
# numbers, so built once per value and shared read-only by every planning step (a step then builds only
# what its predictions change). The cached arrays hold the very numbers the plain expressions give.


def _frozen(value: np.ndarray) -> np.ndarray:
    value.flags.writeable = False
    return value


@functools.lru_cache(maxsize=64)
def _collision_constants(
    config: RoadCostConfig, ego_radius_m: float, other_radius_m: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """``l^2``, ``Sigma_q`` and ``l^2 I`` of the contact kernel (``l`` = fraction x the two radii)."""
    length = config.collision_length_fraction * (ego_radius_m + other_radius_m)
    return length**2, _frozen(config.planned_covariance), _frozen(length**2 * np.eye(2))


@functools.lru_cache(maxsize=64)
def _kl_constants(config: RoadCostConfig, horizon_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(H, 2, 2)`` ``Sigma_q`` broadcast as ``gaussian_kl_quadratic_form`` broadcasts it, its ``(H,)``
    log-determinants there, and the ``(H,)`` step weights ``lambda gamma^k``."""
    planned = np.broadcast_to(np.asarray(config.planned_covariance, float), (horizon_steps, 2, 2))
    _, logdet = _inverse_and_logdet(planned)
    return planned, _frozen(logdet), _frozen(predictability_step_weights(config, horizon_steps))


@functools.lru_cache(maxsize=64)
def _kl_off(horizon_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The KL tables of a term that is off: zero weights, means and offsets, identity precisions."""
    return (
        _frozen(np.zeros(horizon_steps)),
        _frozen(np.zeros((horizon_steps, 2))),
        _frozen(np.broadcast_to(np.eye(2), (horizon_steps, 2, 2)).copy()),
        _frozen(np.zeros(horizon_steps)),
    )


def _kl_quadratic_form(config: RoadCostConfig, cov_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``gaussian_kl_quadratic_form(config.planned_covariance, cov_p)`` for ``(H, 2, 2)`` ``cov_p``, to the
    bit: the same operations on the same operands, with the planned covariance's half cached."""
    planned, logdet_q, _ = _kl_constants(config, cov_p.shape[0])
    cov_p = np.asarray(cov_p, float)
    if cov_p.shape != planned.shape:
        return gaussian_kl_quadratic_form(config.planned_covariance, cov_p)
    # Imported here: building scenarios and listing planners should not load numba.
    from pa_compare.compiled.kl import kl_quadratic_form_2d

    # The same numbers compiled (a dozen small numpy calls fewer per planning step), unless the 2x2
    # formulas fail and LAPACK takes over below.
    precision, offsets = np.empty(cov_p.shape), np.empty(cov_p.shape[0])
    if kl_quadratic_form_2d(cov_p, planned, logdet_q, precision, offsets):
        return precision, offsets
    precision, logdet_p = _inverse_and_logdet(cov_p)
    trace_term = np.einsum("...ij,...ji->...", precision, planned)
    return precision, 0.5 * (trace_term - 2 + logdet_p - logdet_q)


@dataclass(frozen=True)
class RoadCostTables:
    """Everything about one planning problem that does not depend on the plan, built once per call and
    shared by the numpy evaluator and the compiled kernel.

    Attributes:
        collision: the contact term's per (step, other vehicle) constants.
        kl_step_weights: ``(H,)`` ``lambda gamma^k`` (all zero when the term is off).
        kl_means: ``(H, 2)``; kl_precisions: ``(H, 2, 2)``; kl_offsets: ``(H,)``: the Gaussian KL as
            ``offset + 0.5 (p - mean)^T precision (p - mean)``.
    """

    collision: CollisionTables
    kl_step_weights: np.ndarray
    kl_means: np.ndarray
    kl_precisions: np.ndarray
    kl_offsets: np.ndarray

    @classmethod
    def build(
        cls,
        problem: RoadPlanningProblem,
        config: RoadCostConfig,
        horizon_steps: int,
        collision_cache: dict | None = None,
    ) -> RoadCostTables:
        """The tables of ``problem``; ``collision_cache``: see ``CollisionTables.build``."""
        others = problem.others
        if others.count and others.circles.shape[0] < horizon_steps:
            raise ValueError(f"others: predicted over {others.circles.shape[0]} steps, the plan needs {horizon_steps}")
        collision = CollisionTables.build(others, problem.footprint.radius_m, config, collision_cache)
        prediction = problem.ego_prediction
        if prediction is None or config.predictability_weight == 0:
            return cls(collision, *_kl_off(horizon_steps))
        if prediction.num_modes != 1 or prediction.horizon_steps < horizon_steps:
            raise ValueError(
                f"ego_prediction: expected one Gaussian over >= {horizon_steps} steps, got "
                f"{prediction.num_modes} modes over {prediction.horizon_steps}"
            )
        precisions, offsets = _kl_quadratic_form(config, prediction.covariances[:horizon_steps, 0])
        return cls(
            collision,
            _kl_constants(config, horizon_steps)[2],
            prediction.means[:horizon_steps, 0],
            precisions,
            offsets,
        )


def road_cost_terms(
    states: np.ndarray,
    controls: np.ndarray,
    problem: RoadPlanningProblem,
    config: RoadCostConfig,
    tables: RoadCostTables | None = None,
) -> dict[str, np.ndarray]:
    """Every term of the road cost, summed over the horizon.

    The Frenet coordinates come from the exact global projection; the compiled kernel's local search
    equals it for every state on the road (``tests/core/test_roads.py``). For samples several metres off the
    road inside a bend the two can pick different branches of the path; such samples carry a boundary
    cost of about 1e4 and never carry weight.

    Args:
        states: ``(..., H + 1, 5)`` bicycle states; ``states[..., 0, :]`` is the current state.
        controls: ``(..., H, 2)`` ``[acceleration, steering rate]``.
        tables: the problem's constants if already built (``RoadCostTables.build``).

    Returns:
        ``ROAD_COST_TERMS`` -> ``(...)`` arrays.
    """
    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float)
    horizon = controls.shape[-2]
    if states.shape[-2] != horizon + 1 or states.shape[-1] != 5:
        raise ValueError(f"states: expected shape (..., {horizon + 1}, 5), got {states.shape}")
    if tables is None:
        tables = RoadCostTables.build(problem, config, horizon)
    positions = states[..., :, :2]
    s, d = frenet(problem.reference.path, positions)  # (..., H + 1)
    room_left, room_right = problem.reference.room_at(s[..., 1:])
    half_width = problem.footprint.width_m / 2
    lateral = d[..., 1:]
    terms = {
        "progress": -config.progress_weight * (s[..., -1] - s[..., 0]),
        "lateral": config.lateral_weight * np.sum(lateral**2, axis=-1),
        "speed": config.speed_weight * np.sum((states[..., 1:, 3] - config.target_speed_mps) ** 2, axis=-1),
        "boundary": config.boundary_weight
        * np.sum(
            np.maximum(lateral + half_width - room_left, 0.0) ** 2
            + np.maximum(-lateral + half_width - room_right, 0.0) ** 2,
            axis=-1,
        ),
        "collision": config.collision_weight * np.sum(collision_overlaps(states, problem, tables.collision), axis=-1),
        "predictability": np.zeros(states.shape[:-2]),
        "effort": np.sum(
            config.acceleration_weight * controls[..., 0] ** 2 + config.steer_rate_weight * controls[..., 1] ** 2,
            axis=-1,
        ),
    }
    if np.any(tables.kl_step_weights > 0):
        diff = positions[..., 1:, :] - tables.kl_means
        step_kls = tables.kl_offsets + 0.5 * np.einsum("...i,...ij,...j->...", diff, tables.kl_precisions, diff)
        terms["predictability"] = np.sum(tables.kl_step_weights * step_kls, axis=-1)
    return terms


def frenet(path: Polyline, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``path.project(points)``, to the bit: compiled for finite points (a plan's 21 states in a few
    microseconds instead of numpy's ``(N, segments)`` temporaries), numpy's own otherwise."""
    if np.all(np.isfinite(points)):
        # Imported here: building scenarios and listing planners should not load numba.
        from pa_compare.compiled import projection as compiled_projection

        return compiled_projection.project(points, path.vertices, path.arc_lengths)
    return path.project(points)


def collision_overlaps(states: np.ndarray, problem: RoadPlanningProblem, tables: CollisionTables) -> np.ndarray:
    """``(..., H)`` per step, the sum over other vehicles of the largest circle-pair overlap."""
    others = problem.others
    horizon = states.shape[-2] - 1
    if others.count == 0:
        return np.zeros(states.shape[:-2] + (horizon,))
    ego = problem.footprint.circles(states[..., 1:, :2], states[..., 1:, 2])  # (..., H, C, 2)
    gap = ego[..., :, None, :, None, :] - others.circles[:horizon, :, None, :, :]  # (..., H, O, Ca, Cb, 2)
    inverse = tables.inverses[:horizon, :, None, None]
    quadratic = np.einsum("...i,...ij,...j->...", gap, inverse, gap)
    overlap = tables.scales[:horizon, :, None, None] * np.exp(-0.5 * quadratic)
    return np.sum(np.max(overlap, axis=(-1, -2)), axis=-1)


def check_on_road(network: RoadNetwork, corners: np.ndarray, element: str, margin_m: float = 0.05) -> None:
    """Raise ``RoadError`` naming ``element`` unless every ``(4, 2)`` footprint corner lies on a lane."""
    on_road = network.contains(corners, margin_m=margin_m)
    if not np.all(on_road):
        x, y = corners[np.flatnonzero(~on_road)[0]]
        raise RoadError(f"{element}: spawned off-road: footprint corner ({x:.2f}, {y:.2f}) m is on no lane")

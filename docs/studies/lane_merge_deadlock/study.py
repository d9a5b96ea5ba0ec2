"""The lane-merge deadlock study: can a defensible setting make the merge deadlock at lambda = 0?

One parameterised script over every setting of the study (README.md beside it has the question,
the table and the reading). It uses only the package's public API: the road scenarios and their
lanes (``pa_compare.families.road``, ``pa_compare.core.roads``), the rule-based predictor and its two
subclass hooks (``pa_compare.prediction.road``), the road planners, closed loop and metrics. It is
not part of the test suite.

Two kinds of setting:

- closed loop: the scenario's seeded starts (``RoadScenario.initial_states``), 15 s;
- standstill probe: both cars start at rest, a given distance before the conflict point, 8 s.

Usage (from the repository root)::

    .venv/bin/python docs/studies/lane_merge_deadlock/study.py --list
    .venv/bin/python docs/studies/lane_merge_deadlock/study.py --settings closed-loop \\
        --seeds 0-9 --lambdas 0,5 --out docs/studies/lane_merge_deadlock/results_10_seeds.jsonl
    .venv/bin/python docs/studies/lane_merge_deadlock/study.py --settings standstill --lambdas 0
    .venv/bin/python docs/studies/lane_merge_deadlock/study.py --settings default,no-convention --seeds 3 -v

Each setting appends one JSON line: ``{"setting": label, "name": name, "seeds": [...],
"lam0": {"deadlock_pct", "collisions", "priority_first_pct", "crossed", "n"}, ...}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from pa_compare.core.roads import Lane, RoadNetwork
from pa_compare.costs.road import RoadCostConfig
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.metrics import road_metrics
from pa_compare.families.road.scenario import LANE_WIDTH_M, RoadScenario, VehicleSpec, lane_merge, t_junction
from pa_compare.prediction.road import RoadPredictorConfig, RuleBasedRoadPredictor

# --- scene variants ------------------------------------------------------------------------------


def lane_around(lane_id: int, centre: np.ndarray, successors=(), predecessors=(), headings=None) -> Lane:
    """A lane of ``LANE_WIDTH_M`` around a centre polyline (boundaries offset along the normals)."""
    if headings is None:
        tangent = np.gradient(centre, axis=0)
        headings = np.arctan2(tangent[:, 1], tangent[:, 0])
    normal = np.stack((-np.sin(headings), np.cos(headings)), axis=1)
    half = LANE_WIDTH_M / 2
    return Lane(lane_id, centre + half * normal, centre - half * normal, tuple(successors), tuple(predecessors))


def straight_lane(lane_id: int, start, end, successors=(), predecessors=()) -> Lane:
    return lane_around(lane_id, np.linspace(start, end, 2), successors, predecessors)


def cosine_taper(taper_m: float, from_y: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre line and headings of a lane moving from ``y = from_y`` to ``y = 0`` over ``x in [0, taper_m]``."""
    x = np.linspace(0.0, taper_m, 31)
    y = from_y * 0.5 * (1.0 + np.cos(math.pi * x / taper_m))
    slope = -from_y * 0.5 * math.pi / taper_m * np.sin(math.pi * x / taper_m)
    return np.stack((x, y), axis=1), np.arctan(slope)


def merge_network(taper_m: float = 30.0) -> RoadNetwork:
    """The built-in lane merge with a configurable taper: a main lane along y = 0, and a lane at
    y = 3.5 that tapers onto it over ``x in [0, taper_m]``."""
    w = LANE_WIDTH_M
    taper, headings = cosine_taper(taper_m, w)
    return RoadNetwork(
        (
            straight_lane(1, (-80.0, 0.0), (0.0, 0.0), successors=(2,)),
            straight_lane(2, (0.0, 0.0), (taper_m, 0.0), successors=(3,), predecessors=(1,)),
            straight_lane(3, (taper_m, 0.0), (150.0, 0.0), predecessors=(2, 5)),
            straight_lane(4, (-80.0, w), (0.0, w), successors=(5,)),
            lane_around(5, taper, successors=(3,), predecessors=(4,), headings=headings),
        )
    )


def zipper_network(taper_m: float = 30.0) -> RoadNetwork:
    """A zipper: two lanes (centres y = -1.75 and +1.75) that both taper onto one lane at y = 0."""
    half = LANE_WIDTH_M / 2
    lanes = [straight_lane(3, (taper_m, 0.0), (150.0, 0.0), predecessors=(2, 5))]
    for sign, first, second in ((-1.0, 1, 2), (1.0, 4, 5)):
        taper, headings = cosine_taper(taper_m, sign * half)
        lanes.append(straight_lane(first, (-80.0, sign * half), (0.0, sign * half), successors=(second,)))
        lanes.append(lane_around(second, taper, successors=(3,), predecessors=(first,), headings=headings))
    return RoadNetwork(tuple(lanes))


def _side_by_side(name: str, network: RoadNetwork, stop_line_m: float, **overrides) -> RoadScenario:
    """``main`` (lanes 1, 2, 3; right of way) and ``merging`` (lanes 4, 5, 3) level at 60 m, 6 m/s."""
    vehicles = (
        VehicleSpec(
            "main", (1, 2, 3), start_progress_m=60.0, start_speed_mps=6.0, goal_progress_m=140.0, has_priority=True
        ),
        VehicleSpec(
            "merging", (4, 5, 3), start_progress_m=60.0, start_speed_mps=6.0, goal_progress_m=140.0, has_priority=False
        ),
    )
    overrides.setdefault("predictor", RoadPredictorConfig(stop_line_m=stop_line_m))
    return RoadScenario(name=name, network=network, vehicles=vehicles, **overrides)


def zipper(taper_m: float = 30.0, stop_line_m: float = 14.0, **overrides) -> RoadScenario:
    return _side_by_side("lane-merge-zipper", zipper_network(taper_m), stop_line_m, **overrides)


def short_merge(taper_m: float = 10.0, stop_line_m: float = 8.0, **overrides) -> RoadScenario:
    return _side_by_side("lane-merge-short", merge_network(taper_m), stop_line_m, **overrides)


def merge_with(**predictor) -> Callable[..., RoadScenario]:
    """``lane_merge`` with its predictor settings (stop line 14 m) changed."""
    return partial(lane_merge, predictor=replace(RoadPredictorConfig(stop_line_m=14.0), **predictor))


# --- predictor variants (the two subclass hooks of RuleBasedRoadPredictor) ------------------------


class CurrentSpeedArrival(RuleBasedRoadPredictor):
    """Arrival times at the current speed (floor ``min_speed_mps``) instead of under the go profile."""

    min_speed_mps = 0.2

    def arrival_time(self, s: float, v: float, target_s: float) -> float:
        gap = target_s - s
        return 0.0 if gap <= 0.0 else gap / max(v, self.min_speed_mps)


class MainSlowsToYield(RuleBasedRoadPredictor):
    """The priority vehicle's yield mode slows to ``yield_speed_mps`` (braking at most
    ``max_braking_mps2``) instead of stopping at its stop line."""

    yield_speed_mps = 3.0

    def yield_profile(self, vehicle: int, s: float, v: float, stop_s: float) -> np.ndarray:
        if not self.has_priority[vehicle] or math.isnan(stop_s):
            return super().yield_profile(vehicle, s, v, stop_s)
        arcs = np.empty(self.horizon_steps)
        for k in range(self.horizon_steps):
            change = -min(self.config.max_braking_mps2 * self.dt_s, max(v - self.yield_speed_mps, 0.0))
            s += (v + 0.5 * change) * self.dt_s
            v += change
            arcs[k] = s
        return arcs


def predictor_of(cls: type[RuleBasedRoadPredictor]) -> Callable[[RoadScenario], RuleBasedRoadPredictor]:
    """A factory of ``cls`` built from a scenario as the closed loop builds its default predictor."""

    def make(scenario: RoadScenario) -> RuleBasedRoadPredictor:
        return cls(
            scenario.references,
            [vehicle.has_priority for vehicle in scenario.vehicles],
            scenario.vehicle.length_m,
            scenario.horizon_steps,
            scenario.dt_s,
            scenario.predictor,
            scenario.goal_progress_m,
            scenario.conflicts,
        )

    return make


# --- the settings --------------------------------------------------------------------------------

LEVEL = {"start_progress_std_m": 0.2, "start_speed_std_mps": 0.1}
EXACTLY_LEVEL = {"start_progress_std_m": 0.0, "start_speed_std_mps": 0.0}
PINNED = {"priority_bias": 0.0, "arrival_scale_s": 1e6}  # go weights 0.5 whatever the arrival times


@dataclass(frozen=True)
class Setting:
    """One row of the study.

    Attributes:
        label: the row's label in the results (and the README's table).
        make_scenario: ``make_scenario(**overrides) -> RoadScenario``.
        make_predictor: ``make_predictor(scenario) -> RoadPredictionModel``, or None for the default.
        at_rest_before_m: for a standstill probe, how far (m) before the conflict point each vehicle
            starts at rest (``None``: a closed-loop setting from the scenario's seeded starts).
    """

    label: str
    make_scenario: Callable[..., RoadScenario]
    make_predictor: Callable[[RoadScenario], RuleBasedRoadPredictor] | None = None
    at_rest_before_m: tuple[float, float] | None = None

    @property
    def kind(self) -> str:
        return "closed-loop" if self.at_rest_before_m is None else "standstill"


def _contact(**cost) -> RoadCostConfig:
    return replace(RoadCostConfig(), **cost)


CLOSED_LOOP: dict[str, Setting] = {
    "default": Setting("lane-merge default", lane_merge),
    "level": Setting("lane-merge, level starts (std 0.2 m, 0.1 m/s)", partial(lane_merge, **LEVEL)),
    "exactly-level": Setting("lane-merge, exactly level (std 0, 0)", partial(lane_merge, **EXACTLY_LEVEL)),
    "zipper": Setting("zipper (both lanes taper), default perturbations", zipper),
    "zipper-level": Setting("zipper, level starts (std 0.2 m, 0.1 m/s)", partial(zipper, **LEVEL)),
    "current-speed-arrival": Setting(
        "lane-merge, arrival at current speed", lane_merge, predictor_of(CurrentSpeedArrival)
    ),
    "arrival-scale-3": Setting("lane-merge, arrival_scale_s 3", merge_with(arrival_scale_s=3.0)),
    "go-clip-0.3-0.7": Setting(
        "lane-merge, go weight clip [0.3, 0.7]", merge_with(min_go_weight=0.3, max_go_weight=0.7)
    ),
    "conflict-at-taper-start": Setting(
        "lane-merge, conflict_distance 3 m (taper start), stop line 8",
        merge_with(conflict_distance_m=3.0, stop_line_m=8.0),
    ),
    "across-std": Setting(
        "lane-merge, across std 0.5 + 0.3 t", merge_with(across_std_m=0.5, across_std_growth_mps=0.3)
    ),
    "taper-10": Setting("merge, taper 10 m, stop line 8", partial(short_merge, taper_m=10.0)),
    "zipper-taper-10": Setting("zipper, taper 10 m, stop line 8", partial(zipper, taper_m=10.0, stop_line_m=8.0)),
    "taper-15": Setting("merge, taper 15 m, stop line 8", partial(short_merge, taper_m=15.0)),
    "no-convention": Setting("lane-merge, priority_bias 0", merge_with(priority_bias=0.0)),
    "taper-10-no-convention": Setting(
        "merge taper 10, stop 8, priority_bias 0",
        partial(short_merge, predictor=RoadPredictorConfig(stop_line_m=8.0, priority_bias=0.0)),
    ),
    "taper-10-contact-50": Setting(
        "merge taper 10, stop 8, contact weight 50", partial(short_merge, cost=_contact(collision_weight=50.0))
    ),
    "contact-length-0.75": Setting(
        "lane-merge, contact length 0.75 (r_a+r_b)",
        partial(lane_merge, cost=_contact(collision_length_fraction=0.75)),
    ),
    "main-slows-to-yield": Setting(
        "lane-merge, main's yield mode slows to 3 m/s", lane_merge, predictor_of(MainSlowsToYield)
    ),
    "go-acceleration-4": Setting("lane-merge, go mode 4 m/s^2 (aggressive)", merge_with(go_acceleration_mps2=4.0)),
    "along-std": Setting("lane-merge, along std 0.3 + 1.5 t", merge_with(along_std_growth_mps=1.5)),
    "all-fear": Setting(
        "all fear: zipper, level, contact 50 x length 0.75, bias 0",
        partial(
            zipper,
            cost=_contact(collision_weight=50.0, collision_length_fraction=0.75),
            predictor=RoadPredictorConfig(stop_line_m=14.0, priority_bias=0.0),
            **LEVEL,
        ),
    ),
    "contact-100": Setting(
        "lane-merge, contact weight 100", partial(lane_merge, cost=_contact(collision_weight=100.0))
    ),
    "level-contact-50-0.75": Setting(
        "lane-merge, level, contact 50 x length 0.75",
        partial(lane_merge, cost=_contact(collision_weight=50.0, collision_length_fraction=0.75), **LEVEL),
    ),
    "go-floor-0.5": Setting(
        "lane-merge, go weight floor 0.5 (both may be predicted to go)", merge_with(min_go_weight=0.5)
    ),
    "go-floor-0.7": Setting("lane-merge, go weight floor 0.7", merge_with(min_go_weight=0.7)),
}

STANDSTILL: dict[str, Setting] = {
    "rest-t-junction-6": Setting("t-junction, at rest 6 m before the crossing", t_junction, None, (6.0, 6.0)),
    "rest-t-junction-6-pinned": Setting(
        "t-junction, at rest 6 m, go weights pinned at 0.5",
        partial(t_junction, predictor=RoadPredictorConfig(**PINNED)),
        None,
        (6.0, 6.0),
    ),
    "rest-merge-12": Setting(
        "lane-merge, at rest level 12 m before the conflict point", lane_merge, None, (12.0, 12.0)
    ),
    "rest-merge-14-pinned": Setting(
        "lane-merge, at rest level 14 m, go weights pinned at 0.5", merge_with(**PINNED), None, (14.0, 14.0)
    ),
    "rest-merge-10-pinned": Setting(
        "lane-merge, at rest level 10 m, go weights pinned at 0.5", merge_with(**PINNED), None, (10.0, 10.0)
    ),
    "rest-merge-main-12-merging-7": Setting(
        "lane-merge, at rest, main 12 m / merging 7 m before the conflict point", lane_merge, None, (12.0, 7.0)
    ),
    "rest-merge-main-16-merging-8": Setting(
        "lane-merge, at rest, main 16 m / merging 8 m before the conflict point", lane_merge, None, (16.0, 8.0)
    ),
}

SETTINGS: dict[str, Setting] = {**CLOSED_LOOP, **STANDSTILL}
GROUPS: dict[str, tuple[str, ...]] = {
    "closed-loop": tuple(CLOSED_LOOP),
    "standstill": tuple(STANDSTILL),
    "all": tuple(SETTINGS),
}
STANDSTILL_TIME_S = 8.0


# --- running -------------------------------------------------------------------------------------


def at_rest(scenario: RoadScenario, before_m: Sequence[float]) -> np.ndarray:
    """``(2, 5)`` states at rest on the centre lines: vehicle ``i`` ``before_m[i]`` before the first
    conflict point."""
    conflict = scenario.conflicts[0]
    states = np.zeros((scenario.num_vehicles, 5))
    for index, conflict_s in ((conflict.first, conflict.first_s_m), (conflict.second, conflict.second_s_m)):
        position, heading = scenario.references[index].path.pose_at(np.array(conflict_s - before_m[index]))
        states[index, :3] = float(position[0]), float(position[1]), float(heading)
    return states


def run_setting(name: str, lambdas: Sequence[float], seeds: Sequence[int], verbose: bool = False) -> dict[str, object]:
    """Run setting ``name`` at every lambda and seed; one result row (see the module docs)."""
    setting = SETTINGS[name]
    row: dict[str, object] = {"setting": setting.label, "name": name, "kind": setting.kind, "seeds": list(seeds)}
    for lam in lambdas:
        deadlocks, firsts, collisions = [], [], []
        for seed in seeds:
            if setting.at_rest_before_m is None:
                scenario = setting.make_scenario()
                starts = scenario.initial_states(seed)
            else:
                scenario = setting.make_scenario(max_time_s=STANDSTILL_TIME_S)
                starts = at_rest(scenario, setting.at_rest_before_m)
            model = setting.make_predictor(scenario) if setting.make_predictor else None
            planners = make_vehicle_planners(scenario, "mppi", lam, seed)
            log = simulate_road(scenario, planners, starts, prediction_model=model)
            metrics = road_metrics(log)
            deadlocks.append(metrics["deadlock"])
            firsts.append(metrics["priority_first"])
            collisions.append(metrics["collision"])
            if verbose:
                print(
                    f"  {name} lambda={lam:g} seed={seed}: deadlock {metrics['deadlock']:g}, "
                    f"collision {metrics['collision']:g}, priority first {metrics['priority_first']:g}, "
                    f"final progress {log.progress_m[-1].round(1).tolist()} m",
                    flush=True,
                )
        firsts = np.array(firsts, dtype=float)
        crossed = np.isfinite(firsts)
        row[f"lam{lam:g}"] = {
            "deadlock_pct": 100 * float(np.mean(deadlocks)),
            "collisions": int(np.sum(collisions)),
            "priority_first_pct": 100 * float(np.mean(firsts[crossed])) if crossed.any() else math.nan,
            "crossed": int(crossed.sum()),
            "n": len(firsts),
        }
    return row


def describe(row: dict[str, object], lambdas: Sequence[float]) -> str:
    parts = []
    for lam in lambdas:
        cell = row[f"lam{lam:g}"]
        parts.append(
            f"lambda {lam:g}: deadlock {cell['deadlock_pct']:.0f}%, collisions {cell['collisions']}, "
            f"right of way first {cell['priority_first_pct']:.0f}% of {cell['crossed']}"
        )
    return f"{row['setting']}: " + " | ".join(parts)


def _seeds(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or ``"4"`` (a count: seeds 0..3)."""
    if "-" in text:
        first, last = (int(part) for part in text.split("-"))
        return list(range(first, last + 1))
    if "," in text:
        return [int(part) for part in text.split(",")]
    return list(range(int(text)))


def _names(text: str) -> list[str]:
    names: list[str] = []
    for part in text.split(","):
        if part in GROUPS:
            names.extend(GROUPS[part])
        elif part in SETTINGS:
            names.append(part)
        else:
            raise argparse.ArgumentTypeError(
                f"unknown setting {part!r}; groups: {', '.join(GROUPS)}; settings: {', '.join(SETTINGS)}"
            )
    return list(dict.fromkeys(names))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--list", action="store_true", help="list the settings and exit")
    parser.add_argument(
        "--settings",
        type=_names,
        default="closed-loop",
        help="comma-separated setting names or groups (closed-loop, standstill, all); default closed-loop",
    )
    parser.add_argument(
        "--seeds", type=_seeds, default="0-9", help="'0-9' (a range), '0,3' (a list) or '5' (seeds 0-4); default 0-9"
    )
    parser.add_argument(
        "--lambdas",
        type=lambda text: [float(value) for value in text.split(",")],
        default="0,5",
        help="comma-separated predictability weights (default 0,5)",
    )
    parser.add_argument("--out", type=Path, help="append one JSON line per setting to this file")
    parser.add_argument("-v", "--verbose", action="store_true", help="print every run")
    args = parser.parse_args(argv)
    if args.list:
        for name, setting in SETTINGS.items():
            print(f"{name:30s} {setting.kind:12s} {setting.label}")
        return 0
    for name in args.settings:
        started = time.perf_counter()
        row = run_setting(name, args.lambdas, args.seeds, args.verbose)
        print(f"{describe(row, args.lambdas)} ({time.perf_counter() - started:.0f} s)", flush=True)
        if args.out is not None:
            with args.out.open("a") as handle:
                handle.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Scenario and predictor variants for the merge study."""
import math
from dataclasses import replace
import numpy as np
from pa_compare.prediction.road import RoadPredictorConfig, RuleBasedRoadPredictor
from pa_compare.core.roads import RoadNetwork
from pa_compare.families.road.scenario import LANE_WIDTH_M, RoadScenario, VehicleSpec, _lane_around, _straight_lane, lane_merge
from pa_compare.families.road.closed_loop import make_road_predictor


def zipper_network(taper_m=30.0):
    """Two lanes (centres y = -1.75 and +1.75) that both taper onto one lane at y = 0 over x in [0, taper]."""
    half = LANE_WIDTH_M / 2
    x = np.linspace(0.0, taper_m, 31)
    lanes = [_straight_lane(3, (taper_m, 0.0), (150.0, 0.0), predecessors=(2, 5))]
    for sign, first, second in ((-1.0, 1, 2), (1.0, 4, 5)):
        y = sign * half * 0.5 * (1.0 + np.cos(math.pi * x / taper_m))
        slope = -sign * half * 0.5 * math.pi / taper_m * np.sin(math.pi * x / taper_m)
        lanes.append(_straight_lane(first, (-80.0, sign * half), (0.0, sign * half), successors=(second,)))
        lanes.append(_lane_around(second, np.stack((x, y), axis=1), successors=(3,), predecessors=(first,),
                                  headings=np.arctan(slope)))
    return RoadNetwork(tuple(lanes))


def zipper(start=60.0, speed=6.0, taper_m=30.0, **overrides):
    vehicles = (
        VehicleSpec("main", (1, 2, 3), start_progress_m=start, start_speed_mps=speed, goal_progress_m=140.0, has_priority=True),
        VehicleSpec("merging", (4, 5, 3), start_progress_m=start, start_speed_mps=speed, goal_progress_m=140.0, has_priority=False),
    )
    overrides.setdefault("predictor", RoadPredictorConfig(stop_line_m=14.0))
    return RoadScenario(name="lane-merge-zipper", network=zipper_network(taper_m), vehicles=vehicles, **overrides)


class CurrentSpeedArrival(RuleBasedRoadPredictor):
    """Arrival time at the current speed (floor ``min_speed``) instead of the go profile."""
    min_speed = 0.2

    def _arrival_time(self, s, v, target_s):
        gap = target_s - s
        return 0.0 if gap <= 0.0 else gap / max(v, self.min_speed)


def predictor_of(cls):
    def make(scenario):
        base = make_road_predictor(scenario)
        return cls(base.references, base.has_priority, base.vehicle_length_m, base.horizon_steps, base.dt_s,
                   base.config, scenario.goal_progress_m)
    return make


def merge_network(taper_m=30.0):
    """lane_merge_network with a configurable taper length."""
    w = LANE_WIDTH_M
    x = np.linspace(0.0, taper_m, 31)
    taper = np.stack((x, w * 0.5 * (1.0 + np.cos(math.pi * x / taper_m))), axis=1)
    slope = -w * 0.5 * math.pi / taper_m * np.sin(math.pi * x / taper_m)
    lanes = (
        _straight_lane(1, (-80.0, 0.0), (0.0, 0.0), successors=(2,)),
        _straight_lane(2, (0.0, 0.0), (taper_m, 0.0), successors=(3,), predecessors=(1,)),
        _straight_lane(3, (taper_m, 0.0), (150.0, 0.0), predecessors=(2, 5)),
        _straight_lane(4, (-80.0, w), (0.0, w), successors=(5,)),
        _lane_around(5, taper, successors=(3,), predecessors=(4,), headings=np.arctan(slope)),
    )
    return RoadNetwork(lanes)


def short_merge(taper_m=10.0, start=60.0, speed=6.0, stop_line_m=8.0, **overrides):
    vehicles = (
        VehicleSpec("main", (1, 2, 3), start_progress_m=start, start_speed_mps=speed, goal_progress_m=140.0, has_priority=True),
        VehicleSpec("merging", (4, 5, 3), start_progress_m=start, start_speed_mps=speed, goal_progress_m=140.0, has_priority=False),
    )
    overrides.setdefault("predictor", RoadPredictorConfig(stop_line_m=stop_line_m))
    return RoadScenario(name="lane-merge-short", network=merge_network(taper_m), vehicles=vehicles, **overrides)


def short_zipper(taper_m=10.0, stop_line_m=8.0, **overrides):
    overrides.setdefault("predictor", RoadPredictorConfig(stop_line_m=stop_line_m))
    return zipper(taper_m=taper_m, **overrides)


class MainSlowsToYield(RuleBasedRoadPredictor):
    """The priority vehicle's yield mode slows to ``yield_speed`` (at most max braking) instead of stopping."""
    yield_speed = 3.0

    def predict(self, joint_state):
        self._priority_flags = list(self.has_priority)
        self._which = iter(range(len(self.references)))
        return super().predict(joint_state)

    def _yield_profile(self, s, v, stop_s):
        index = next(self._which)
        if not self._priority_flags[index] or math.isnan(stop_s):
            return super()._yield_profile(s, v, stop_s)
        arcs = np.empty(self.horizon_steps)
        for k in range(self.horizon_steps):
            change = -min(self.config.max_braking_mps2 * self.dt_s, max(v - self.yield_speed, 0.0))
            s += (v + 0.5 * change) * self.dt_s
            v += change
            arcs[k] = s
        return arcs

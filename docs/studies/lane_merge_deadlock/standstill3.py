"""Standstill probes: is "both at rest" a fixed point once the sigmoid feedback is switched off?"""
import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from dataclasses import replace
from functools import partial
from standstill import trial
from pa_compare.prediction.road import RoadPredictorConfig
from pa_compare.families.road.scenario import lane_merge, t_junction
flat = dict(priority_bias=0.0, arrival_scale_s=1e6)
trial("lane-merge, go weights pinned at 0.5", partial(lane_merge, predictor=RoadPredictorConfig(stop_line_m=14.0, **flat)), 10.0)
trial("lane-merge, go weights pinned at 0.5", partial(lane_merge, predictor=RoadPredictorConfig(stop_line_m=14.0, **flat)), 14.0)
trial("lane-merge, default, level rest", lane_merge, 12.0)
trial("t-junction, go weights pinned at 0.5", partial(t_junction, predictor=RoadPredictorConfig(**flat)), 6.0)

import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from dataclasses import replace
from functools import partial
from harness import run_setting
from variants import zipper
from pa_compare.prediction.road import RoadPredictorConfig
from pa_compare.families.road.scenario import lane_merge
out = "merge_study_results.jsonl"
base = RoadPredictorConfig(stop_line_m=14.0)
def lm(**predictor):
    return partial(lane_merge, predictor=replace(base, **predictor))
run_setting("lane-merge, arrival_scale_s 3", lm(arrival_scale_s=3.0), out=out)
run_setting("lane-merge, go weight clip [0.3, 0.7]", lm(min_go_weight=0.3, max_go_weight=0.7), out=out)
run_setting("lane-merge, conflict_distance 3 m (taper start), stop line 8", lm(conflict_distance_m=3.0, stop_line_m=8.0), out=out)
run_setting("lane-merge, across std 0.5 + 0.3 t", lm(across_std_m=0.5, across_std_growth_mps=0.3), out=out)

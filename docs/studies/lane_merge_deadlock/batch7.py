import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from functools import partial
from harness import run_setting
from pa_compare.prediction.road import RoadPredictorConfig
from pa_compare.families.road.scenario import lane_merge
out = "merge_study_results.jsonl"
run_setting("lane-merge, go weight floor 0.5 (both may be predicted to go)", partial(lane_merge, predictor=RoadPredictorConfig(stop_line_m=14.0, min_go_weight=0.5)), out=out)
run_setting("lane-merge, go weight floor 0.7", partial(lane_merge, predictor=RoadPredictorConfig(stop_line_m=14.0, min_go_weight=0.7)), out=out)

import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from functools import partial
from harness import run_setting
from pa_compare.prediction.road import RoadPredictorConfig
from pa_compare.families.road.scenario import lane_merge
out = "merge_study_results.jsonl"
run_setting("lane-merge, go mode 4 m/s^2 (aggressive)", partial(lane_merge, predictor=RoadPredictorConfig(stop_line_m=14.0, go_acceleration_mps2=4.0)), out=out)
run_setting("lane-merge, along std 0.3 + 1.5 t", partial(lane_merge, predictor=RoadPredictorConfig(stop_line_m=14.0, along_std_growth_mps=1.5)), out=out)

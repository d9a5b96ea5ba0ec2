import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from functools import partial
from harness import run_setting
from variants import zipper
from pa_compare.prediction.road import RoadPredictorConfig
from pa_compare.costs.road import RoadCostConfig
from pa_compare.families.road.scenario import lane_merge
out = "merge_study_results.jsonl"
level = dict(start_progress_std_m=0.2, start_speed_std_mps=0.1)
run_setting("all fear: zipper, level, contact 50 x length 0.75, bias 0", partial(zipper, cost=RoadCostConfig(collision_weight=50.0, collision_length_fraction=0.75), predictor=RoadPredictorConfig(stop_line_m=14.0, priority_bias=0.0), **level), out=out)
run_setting("lane-merge, contact weight 100", partial(lane_merge, cost=RoadCostConfig(collision_weight=100.0)), out=out)
run_setting("lane-merge, level, contact 50 x length 0.75", partial(lane_merge, cost=RoadCostConfig(collision_weight=50.0, collision_length_fraction=0.75), **level), out=out)

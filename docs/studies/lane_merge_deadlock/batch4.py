import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from dataclasses import replace
from functools import partial
from harness import run_setting
from variants import short_merge, MainSlowsToYield, predictor_of
from pa_compare.prediction.road import RoadPredictorConfig
from pa_compare.costs.road import RoadCostConfig
from pa_compare.families.road.scenario import lane_merge
out = "merge_study_results.jsonl"
base = RoadPredictorConfig(stop_line_m=14.0)
run_setting("lane-merge, priority_bias 0", partial(lane_merge, predictor=replace(base, priority_bias=0.0)), out=out)
run_setting("merge taper 10, stop 8, priority_bias 0", partial(short_merge, predictor=RoadPredictorConfig(stop_line_m=8.0, priority_bias=0.0)), out=out)
run_setting("merge taper 10, stop 8, contact weight 50", partial(short_merge, cost=RoadCostConfig(collision_weight=50.0)), out=out)
run_setting("lane-merge, contact length 0.75 (r_a+r_b)", partial(lane_merge, cost=RoadCostConfig(collision_length_fraction=0.75)), out=out)
run_setting("lane-merge, main's yield mode slows to 3 m/s", lane_merge, predictor_of(MainSlowsToYield), out=out)

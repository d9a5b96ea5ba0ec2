import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
from functools import partial
from harness import run_setting
from variants import zipper, CurrentSpeedArrival, predictor_of
from pa_compare.families.road.scenario import lane_merge
out = "merge_study_results.jsonl"
level = dict(start_progress_std_m=0.2, start_speed_std_mps=0.1)
exact = dict(start_progress_std_m=0.0, start_speed_std_mps=0.0)
run_setting("lane-merge, level starts (std 0.2 m, 0.1 m/s)", partial(lane_merge, **level), out=out)
run_setting("lane-merge, exactly level (std 0, 0)", partial(lane_merge, **exact), out=out)
run_setting("zipper (both lanes taper), default perturbations", zipper, out=out)
run_setting("zipper, level starts (std 0.2 m, 0.1 m/s)", partial(zipper, **level), out=out)
run_setting("lane-merge, arrival at current speed", lane_merge, predictor_of(CurrentSpeedArrival), out=out)

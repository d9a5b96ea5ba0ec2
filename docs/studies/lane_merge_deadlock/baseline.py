import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
import time
from harness import run_setting
from pa_compare.families.road.scenario import lane_merge
t = time.time()
run_setting("lane-merge default", lane_merge, out="merge_study_results.jsonl", verbose=True)
print("took", time.time() - t)

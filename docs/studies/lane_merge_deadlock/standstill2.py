import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
import numpy as np
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.metrics import road_metrics
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.prediction.road import find_conflicts
from pa_compare.families.road.scenario import lane_merge

def trial(make, before, lam=0.0, seeds=range(4)):
    out = []
    for seed in seeds:
        sc = make(max_time_s=8.0)
        c = find_conflicts(sc.references, 0.5, sc.goal_progress_m)[0]
        st = np.array([sc._state_at(0, c.first_s_m - before[0], 0, 0, 0), sc._state_at(1, c.second_s_m - before[1], 0, 0, 0)])
        log = simulate_road(sc, make_vehicle_planners(sc, "mppi", lam, seed), st)
        m = road_metrics(log); out.append((m["deadlock"], m["collision"], m["priority_first"]))
    print(f"main {before[0]} m, merging {before[1]} m before conflict, at rest, lam {lam}: (deadlock, collision, pf) {out}", flush=True)

for before in ((12.0, 7.0), (10.0, 7.0), (9.0, 8.0), (16.0, 8.0)):
    trial(lane_merge, before)

"""Is a standstill a fixed point? Both cars start at rest level with each other at a given distance before
the conflict point; do they stay (deadlock) at lambda 0?"""
import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
import numpy as np
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.metrics import road_metrics
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.scenario import lane_merge, t_junction
from variants import short_merge

def at_rest(scenario, before_m, seed, ahead=(0.0, 0.0)):
    conflict = __import__("pa_compare.prediction.road", fromlist=["x"]).find_conflicts(scenario.references, 0.5, scenario.goal_progress_m)[0]
    states = []
    for i, s_c in ((0, conflict.first_s_m), (1, conflict.second_s_m)):
        states.append(scenario._state_at(i, s_c - before_m + ahead[i], 0.0, 0.0, 0.0))
    return np.array(states)

def trial(label, make, before, lam=0.0, seeds=range(5)):
    dl = []; co = []
    for seed in seeds:
        sc = make(max_time_s=8.0)
        log = simulate_road(sc, make_vehicle_planners(sc, "mppi", lam, seed), at_rest(sc, before, seed))
        m = road_metrics(log); dl.append(m["deadlock"]); co.append(m["collision"])
    print(f"{label} at rest {before} m before conflict, lam {lam}: deadlock {np.mean(dl)*100:.0f}% collisions {int(np.sum(co))} "
          f"(pf {m['priority_first']}, last final s {log.progress_m[-1].round(1)})", flush=True)

if __name__ == "__main__":
    for before in (6.0,):
        trial("t-junction", t_junction, before)
    for before in (6.0, 10.0, 14.0):
        trial("lane-merge", lane_merge, before)
    for before in (4.0, 8.0):
        trial("merge taper 10", short_merge, before)

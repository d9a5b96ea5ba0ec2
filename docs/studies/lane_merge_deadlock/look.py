import sys; sys.path.insert(0, __import__("os").path.dirname(__import__("os").path.abspath(__file__)))
import numpy as np
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.scenario import lane_merge
def show(scenario, lam, seed, model=None, every=10):
    planners = make_vehicle_planners(scenario, "mppi", lam, seed)
    log = simulate_road(scenario, planners, scenario.initial_states(seed), prediction_model=model)
    print("conflicts", log.conflicts)
    for k in range(0, len(log.states), every):
        st = log.states[k]
        gw = log.go_weights[min(k, len(log.go_weights)-1)]
        print(f"t={k*0.1:4.1f} s={log.progress_m[k].round(1)} x={st[:,0].round(1)} y={st[:,1].round(2)} v={st[:,3].round(2)} go={gw.round(2)}")
    return log
if __name__ == "__main__":
    show(lane_merge(), float(sys.argv[1]), int(sys.argv[2]))

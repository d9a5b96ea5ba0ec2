"""Run a setting (scenario factory + optional predictor factory) at lambdas on seeds; print a row."""
import json, sys, time, math
import numpy as np
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.metrics import road_metrics
from pa_compare.families.road.closed_loop import simulate_road, make_road_predictor


def run_setting(label, make_scenario, make_model=None, lambdas=(0.0, 5.0), seeds=range(10), out=None, verbose=False):
    row = {"setting": label}
    for lam in lambdas:
        dl, pf, coll, finals = [], [], [], []
        for seed in seeds:
            scenario = make_scenario()
            planners = make_vehicle_planners(scenario, "mppi", lam, seed)
            model = make_model(scenario) if make_model else None
            log = simulate_road(scenario, planners, scenario.initial_states(seed), prediction_model=model)
            m = road_metrics(log)
            dl.append(m["deadlock"]); pf.append(m["priority_first"]); coll.append(m["collision"])
            finals.append(log.progress_m[-1].round(1).tolist())
            if verbose:
                print(f"  lam={lam} seed={seed} dl={m['deadlock']} pf={m['priority_first']} coll={m['collision']} "
                      f"final_s={finals[-1]} min_gap={m.get('min_gap_m', float('nan')):.2f}", flush=True)
        pf = np.array(pf)
        crossed = np.isfinite(pf)
        row[f"lam{lam:g}"] = {"deadlock_pct": 100 * float(np.mean(dl)), "collisions": int(np.sum(coll)),
                             "priority_first_pct": 100 * float(np.mean(pf[crossed])) if crossed.any() else math.nan,
                             "crossed": int(crossed.sum()), "n": len(pf)}
    parts = [f"{label}:"]
    for lam in lambdas:
        r = row[f"lam{lam:g}"]
        parts.append(f"lam {lam:g}: dlk {r['deadlock_pct']:.0f}% coll {r['collisions']} prio-first "
                     f"{r['priority_first_pct']:.0f}% of {r['crossed']}")
        
    print(" | ".join(parts), flush=True)
    if out:
        with open(out, "a") as f:
            f.write(json.dumps(row) + "\n")
    return row

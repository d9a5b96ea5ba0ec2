"""Milliseconds per MPPI planning step with the legibility stage term, and what the term costs.

What is measured
    One receding-horizon step (``MPPIPlanner.plan``, one iteration) on the single-agent problem of
    ``benchmarks/mppi_step.py`` at 800 samples x 20 steps, in three set-ups:

    - ``predictability``: the paper's planner (lambda = 10, weighted KL), the fused kernel alone;
    - ``legibility, numba``: the legible planner's cost (lambda = 0, the McPherson log-odds term): the
      fused kernel, then ``rollout_positions`` writes every sample's positions ``(M, H, 2)`` and the
      term is evaluated in vectorised numpy;
    - ``legibility, numpy``: the same cost on the numpy reference backend (rollout and every term in
      numpy), the alternative design.

    Plus the two pieces the stage-term path adds, timed alone: ``rollout_positions`` and the term's
    ``numpy`` evaluation on ``(800, 20, 2)``. Median and 90th percentile over interleaved rounds.

How to run
    ``python benchmarks/legibility_step.py [--json PATH] [--repeats N]``
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mppi_step import COST, machine_description, make_ours, make_problem, time_in_rounds  # noqa: E402

from legibility.objective import goal_legibility_term  # noqa: E402
from pa_compare.planning.interface import CandidateGoals  # noqa: E402
from planners.mppi.kernel import rollout_positions  # noqa: E402
from planners.mppi.planner import MPPIPlanner  # noqa: E402

SAMPLES, HORIZON = 800, 20
WARMUP_CALLS = 5
GOALS = CandidateGoals(((20.0, 10.0), (20.0, -10.0)), 1, (0.7, 0.3), (0.0, 0.0), 0.7)


def legible(planner: MPPIPlanner, backend: str) -> MPPIPlanner:
    cost = replace(COST, predictability_weight=0.0, stage_terms=(goal_legibility_term(GOALS),))
    return MPPIPlanner(replace(planner.config, backend=backend), cost)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per set-up")
    args = parser.parse_args(argv)
    # The planner pins its kernel to one thread; the pieces timed alone get the same.
    numba.set_num_threads(1)
    problem = make_problem(HORIZON)
    base = make_ours(SAMPLES, HORIZON, threads=1)
    planners = {
        "predictability": base,
        "legibility, numba": legible(base, "numba"),
        "legibility, numpy": legible(base, "numpy"),
    }
    term = goal_legibility_term(GOALS)
    controls = np.ascontiguousarray(base._controls)
    positions = np.empty((SAMPLES, HORIZON, 2))
    pieces = {
        "rollout_positions": lambda: rollout_positions(problem.state, controls, 0.2, True, positions),
        "term.numpy": lambda: term.numpy(positions),
    }
    for step in [*(lambda p=p: p.plan(problem) for p in planners.values()), *pieces.values()]:
        for _ in range(WARMUP_CALLS):
            step()
    steps = {name: ((lambda p=p: p.plan(problem)), args.repeats) for name, p in planners.items()}
    steps.update({name: (step, args.repeats) for name, step in pieces.items()})
    timings = time_in_rounds(steps)
    print(f"MPPI step at {SAMPLES} samples x {HORIZON} steps, one thread (median / p90 ms)")
    print(f"{'set-up':<20} {'median':>8} {'p90':>8}")
    for name, (median, p90) in timings.items():
        print(f"{name:<20} {median:>8.3f} {p90:>8.3f}")
    if args.json:
        cases = [{"setup": name, "median_ms": median, "p90_ms": p90} for name, (median, p90) in timings.items()]
        report = {"machine": machine_description(), "samples": SAMPLES, "horizon": HORIZON, "cases": cases}
        Path(args.json).write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Milliseconds per MPPI planning step: our fused-numba planner against pytorch_mppi.

What is measured
    The wall-clock time of one receding-horizon planning step (one MPPI iteration) on the
    single-agent problem (docs/design.md, "Experiment settings") with the ``weighted`` mixture KL switched on, at
    (800 samples, 20 steps) and (4000 samples, 30 steps). For ours a step is one call of
    ``MPPIPlanner.plan`` (predictability tables, sampling, rollout and cost of every sample, the
    importance update, the plan's cost breakdown, the logged best rollouts and the warm-start
    shift); for pytorch_mppi it is one call of ``MPPI.command``. Each planner is called repeatedly
    on the same state; a few warm-up calls (numba's cache load or compile, torch's first-call
    allocations) are excluded, and the median and 90th percentile of the timed calls are reported.
    The timed calls run in five rounds that alternate between the two planners (back to back within
    a round), because these shared 2-core machines have slow spells of a few hundred milliseconds.

The identical problem
    Both planners see the same problem, built once here:

    - unicycle ``x' = x + v cos(h) dt``, ``y' = y + v sin(h) dt``, ``h' = h + omega dt``,
      ``dt = 0.2 s``; controls clipped to ``v in [0, 1.6]``, ``omega in [-1.3, 1.3]``
      (pytorch_mppi ``u_min``/``u_max``);
    - start ``[0, 0, 0]``, goal ``B = [20, -10]``;
    - prediction of the ego: two Gaussian modes moving at 1.0 m/s from the start toward
      ``A = [20, 10]`` and ``B``, weights (0.7, 0.3), covariance ``0.3^2 I``;
    - running cost at step ``k = 1..H``: ``||p_k - goal|| + lambda gamma^k sum_g w_g KL_g(p_k)`` with
      ``KL_g = offset_gk + 0.5 (p - mu_gk)^T P_gk (p - mu_gk)``; pytorch_mppi's cost reads the same
      ``PredictabilityTables`` that our planner builds (lambda = 10, gamma = 0.6, Sigma_q = 0.1^2 I);
    - noise covariance ``diag(0.3, 0.3)``, temperature 3.0 (pytorch_mppi ``lambda_``), the same samples
      and horizon, one iteration per step, a zero initial control sequence and, as ours does, one
      zero-action sample (pytorch_mppi ``sample_null_action=True``).

    pytorch_mppi (``step_dependent_dynamics=True``) calls ``running_cost(state_after_step_t, u_t, t)``
    with ``t = 0..H-1``, so its ``t`` is row ``t`` of the tables (step ``k = t + 1``). Before timing,
    this is checked: pytorch_mppi's own rollout-cost routine and our numpy evaluator
    (``pa_compare.costs.unicycle.evaluate_cost_terms``) are given the same control sequences and must agree to
    float32 precision. Then both planners' nominal sequences after the warm-up calls are costed by
    the numpy evaluator and printed, and the first planned speed must be positive.

    What still differs belongs to each method: pytorch_mppi adds its information-theoretic
    perturbation cost ``lambda_ sum_t U_t^T Sigma^-1 eps_t`` to every sample's cost, fills the end
    of the shifted sequence with zeros and runs in float32; ours also keeps the unperturbed nominal
    as a sample, repeats the last control and runs in float64. The perturbation cost works like a
    control penalty ``(lambda_ / 2) u^T Sigma^-1 u`` per step (here 5 per (m/s)^2); it is zero
    while ``U = 0`` (the first call), but from then on pytorch_mppi settles on slower, costlier
    plans. To show that this term, not the running cost, makes the gap, the sanity
    check also prints the plan cost of a second pytorch_mppi controller with that term zeroed (it is
    never timed).

    Threads: ours runs its kernel on ``MPPIConfig.num_threads`` threads, the planner's default (one)
    unless ``--numba-threads`` says otherwise; torch runs on one thread, as two are slower on these
    machines (docs/design.md, "Recording"). Both counts, and numba's threading layer, are printed and stored. On
    the 2-core machines a two-thread kernel (``omp`` layer) waits about 8 ms whenever another process
    holds the second core; ``docs/benchmarks.md`` records it.

How to run
    ``python benchmarks/mppi_step.py [--json PATH] [--repeats N] [--numba-threads N]``

    ``--repeats`` is the number of timed calls of ours (default 200); pytorch_mppi, several times
    slower, gets a quarter of them (default 50). The comparison needs ``pip install -e '.[bench]'``;
    without torch or pytorch_mppi only ours is measured and their fields are null.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from machine import describe, package_version  # benchmarks/machine.py (the script's own folder is on sys.path)

from pa_compare.compiled.rollouts import unicycle_rollout
from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.types import PlanningProblem, Prediction
from pa_compare.costs.unicycle import CostConfig, PredictabilityTables, evaluate_cost_terms, total_cost
from planners.mppi.planner import MPPIConfig, MPPIPlanner

try:
    import torch
    from pytorch_mppi import MPPI

    TORCH_IMPORT_ERROR: str | None = None
except ImportError as error:  # the optional [bench] extra is not installed
    torch = None
    MPPI = None
    TORCH_IMPORT_ERROR = str(error)

CASES: tuple[tuple[int, int], ...] = ((800, 20), (4000, 30))
DT_S = 0.2
TEMPERATURE = 3.0
NOISE_VARIANCE = 0.3
START_STATE = np.array([0.0, 0.0, 0.0])
GOAL_A = np.array([20.0, 10.0])
GOAL_B = np.array([20.0, -10.0])
PREDICTION_SPEED_M_S = 1.0
PREDICTION_STD_M = 0.3
PRIOR_WEIGHTS = (0.7, 0.3)  # (A, B)
WARMUP_CALLS = 5
TIMING_ROUNDS = 5
TORCH_THREADS = 1
SEED = 0
COLUMN_WIDTHS = (8, 8, 9, 12, 16, 7)

COST = CostConfig(predictability_weight=10.0, discount=0.6, planned_position_std_m=0.1, kl_method="weighted")
BOUNDS = ControlBounds()


def make_problem(horizon_steps: int) -> PlanningProblem:
    """The single-agent problem with a two-mode constant-velocity prediction over ``horizon_steps``."""
    start = START_STATE[:2]
    steps = np.arange(1, horizon_steps + 1)
    means = np.empty((horizon_steps, 2, 2))
    for mode, goal in enumerate((GOAL_A, GOAL_B)):
        offset = goal - start
        distance = np.linalg.norm(offset)
        travelled = np.minimum(PREDICTION_SPEED_M_S * steps * DT_S, distance)
        means[:, mode] = start + travelled[:, None] * (offset / distance)
    covariances = np.broadcast_to(PREDICTION_STD_M**2 * np.eye(2), (horizon_steps, 2, 2, 2))
    prediction = Prediction(np.array(PRIOR_WEIGHTS), means, covariances)
    return PlanningProblem(state=START_STATE, goal=GOAL_B, ego_prediction=prediction)


def plan_cost(problem: PlanningProblem, controls: np.ndarray) -> float:
    """Total cost of one ``(H, 2)`` control sequence from ``problem.state`` (the numpy evaluator)."""
    states = unicycle_rollout(problem.state, controls, DT_S)
    return float(total_cost(evaluate_cost_terms(states, controls, problem, COST)))


def time_in_rounds(steps: dict[str, tuple[Callable[[], Any], int]]) -> dict[str, tuple[float, float]]:
    """Median and 90th-percentile milliseconds per call for each ``name: (step, calls)``.

    The calls of each step run back to back, split into ``TIMING_ROUNDS`` rounds that alternate
    between the steps, so a slow spell of a shared machine falls on every planner alike instead of
    on whichever happened to be running. The garbage collector is off while timing.
    """
    durations: dict[str, list[float]] = {name: [] for name in steps}
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for round_index in range(TIMING_ROUNDS):
            for name, (step, calls) in steps.items():
                share = calls // TIMING_ROUNDS + (round_index < calls % TIMING_ROUNDS)
                for _ in range(share):
                    started = time.perf_counter()
                    step()
                    durations[name].append(time.perf_counter() - started)
    finally:
        if gc_was_enabled:
            gc.enable()
    return {
        name: (float(np.median(values) * 1e3), float(np.percentile(values, 90) * 1e3))
        for name, values in durations.items()
    }


# --- ours ---------------------------------------------------------------------------------------


def make_ours(num_samples: int, horizon_steps: int, threads: int) -> MPPIPlanner:
    config = MPPIConfig(
        num_samples=num_samples,
        horizon_steps=horizon_steps,
        dt_s=DT_S,
        temperature=TEMPERATURE,
        noise_covariance=((NOISE_VARIANCE, 0.0), (0.0, NOISE_VARIANCE)),
        bounds=BOUNDS,
        warmup_iterations=1,
        seed=SEED,
        num_threads=threads,
    )
    return MPPIPlanner(config, COST)


# --- pytorch_mppi -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TorchProblem:
    """The same problem as torch float32 callables in pytorch_mppi's conventions.

    The weighted KL is expanded once per step into the coefficients of a quadratic in
    ``(dx, dy)`` per mode, scaled by ``lambda gamma^k w_gk``: the per-sample work is then the same
    handful of multiply-adds that our kernel does.
    """

    goal: torch.Tensor  # (2,)
    means: torch.Tensor  # (H, G, 2)
    quadratic: torch.Tensor  # (H, 3, G): coefficients of dx^2, dx dy, dy^2
    constant: torch.Tensor  # (H,) lambda gamma^k sum_g w_gk offset_gk

    @classmethod
    def build(cls, problem: PlanningProblem, tables: PredictabilityTables) -> TorchProblem:
        scale = tables.step_weights[:, None] * tables.weights  # (H, G)
        precisions = tables.precisions
        cross = precisions[..., 0, 1] + precisions[..., 1, 0]
        coefficients = np.stack((precisions[..., 0, 0], cross, precisions[..., 1, 1]), axis=1)  # (H, 3, G)
        quadratic = 0.5 * scale[:, None, :] * coefficients
        constant = np.sum(scale * tables.offsets, axis=1)

        def as_tensor(array: np.ndarray) -> torch.Tensor:
            return torch.tensor(np.array(array, dtype=np.float32))  # a writable copy

        return cls(*(as_tensor(array) for array in (problem.goal, tables.means, quadratic, constant)))

    def dynamics(self, state: torch.Tensor, control: torch.Tensor, t: int) -> torch.Tensor:
        """Unicycle step: ``(K, 3)`` states, ``(K, 2)`` clipped controls -> ``(K, 3)``."""
        x, y, heading = state.unbind(1)
        speed, turn_rate = control.unbind(1)
        return torch.stack(
            (
                x + speed * torch.cos(heading) * DT_S,
                y + speed * torch.sin(heading) * DT_S,
                heading + turn_rate * DT_S,
            ),
            dim=1,
        )

    def running_cost(self, state: torch.Tensor, control: torch.Tensor, t: int) -> torch.Tensor:
        """Cost of the ``(K, 3)`` states reached after step ``t`` (0-based, so step ``k = t + 1``)."""
        position = state[:, :2]
        cost = torch.linalg.vector_norm(position - self.goal, dim=1)
        offset = position[:, None, :] - self.means[t]  # (K, G, 2)
        dx, dy = offset[..., 0], offset[..., 1]
        a, b, c = self.quadratic[t]
        return cost + self.constant[t] + torch.sum(a * dx * dx + b * dx * dy + c * dy * dy, dim=1)


def make_pytorch_mppi(torch_problem: TorchProblem, num_samples: int, horizon_steps: int) -> MPPI:
    torch.manual_seed(SEED)
    return MPPI(
        torch_problem.dynamics,
        torch_problem.running_cost,
        nx=3,
        noise_sigma=NOISE_VARIANCE * torch.eye(2, dtype=torch.float32),
        num_samples=num_samples,
        horizon=horizon_steps,
        device="cpu",
        lambda_=TEMPERATURE,
        u_min=torch.tensor(BOUNDS.low, dtype=torch.float32),
        u_max=torch.tensor(BOUNDS.high, dtype=torch.float32),
        U_init=torch.zeros((horizon_steps, 2), dtype=torch.float32),
        step_dependent_dynamics=True,
        sample_null_action=True,
    )


def check_same_cost(controller: MPPI, problem: PlanningProblem, controls: np.ndarray) -> float:
    """Largest relative gap between pytorch_mppi's rollout cost and our evaluator on ``controls``.

    Uses pytorch_mppi's own (private, version-pinned) rollout routine, so the step index it hands
    to the running cost is the one it really passes during planning.
    """
    controller.state = torch.as_tensor(problem.state, dtype=torch.float32)
    theirs, _, _ = controller._compute_rollout_costs(torch.as_tensor(controls, dtype=torch.float32))
    ours = np.array([plan_cost(problem, sequence) for sequence in controls])
    return float(np.max(np.abs(theirs.numpy() - ours) / np.abs(ours)))


def plan_cost_without_perturbation_cost(
    torch_problem: TorchProblem, problem: PlanningProblem, num_samples: int, horizon_steps: int
) -> float:
    """Plan cost after the warm-up calls of a pytorch_mppi controller without its perturbation cost.

    Diagnostic only: it replaces the (private, version-pinned) per-sample action-cost function.
    """
    controller = make_pytorch_mppi(torch_problem, num_samples, horizon_steps)
    controller._compute_action_cost = torch.zeros_like
    state = torch.as_tensor(problem.state, dtype=torch.float32)
    for _ in range(WARMUP_CALLS):
        controller.command(state)
    return plan_cost(problem, controller.U.numpy().astype(float))


# --- the run ------------------------------------------------------------------------------------


def machine_description() -> dict[str, Any]:
    return {
        **describe(("numpy",)),
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "torch": torch.__version__ if torch is not None else None,
        "torch_threads": torch.get_num_threads() if torch is not None else None,
        "pytorch_mppi": package_version("pytorch_mppi") if TORCH_IMPORT_ERROR is None else None,
    }


def report_plan(name: str, problem: PlanningProblem, controls: np.ndarray) -> None:
    cost = plan_cost(problem, controls)
    print(f"  {name + ':':<13} first control {np.round(controls[0], 3)}, plan cost {cost:.2f}")


def run_case(num_samples: int, horizon_steps: int, repeats: int, threads: int) -> dict[str, Any]:
    problem = make_problem(horizon_steps)
    tables = PredictabilityTables.build(problem.ego_prediction, COST, horizon_steps)
    zero_cost = plan_cost(problem, BOUNDS.clip(np.zeros((horizon_steps, 2))))
    print(f"\n{num_samples} samples x {horizon_steps} steps (cost of the zero-action plan: {zero_cost:.2f})")

    ours = make_ours(num_samples, horizon_steps, threads)
    for _ in range(WARMUP_CALLS):
        plan = ours.plan(problem)
    report_plan("ours", problem, plan.controls)
    if not plan.controls[0, 0] > 0.0:
        raise RuntimeError("ours: the first planned speed is not positive; the plan is not sane")
    steps = {"ours": (lambda: ours.plan(problem), repeats)}
    result: dict[str, Any] = {"samples": num_samples, "horizon": horizon_steps}
    if TORCH_IMPORT_ERROR is not None:
        result["ours_ms"], result["ours_p90_ms"] = time_in_rounds(steps)["ours"]
        return result | {"pytorch_mppi_ms": None, "pytorch_mppi_p90_ms": None, "ratio": None}

    torch_problem = TorchProblem.build(problem, tables)
    controller = make_pytorch_mppi(torch_problem, num_samples, horizon_steps)
    probe = BOUNDS.clip(np.random.default_rng(SEED).normal(0.8, 0.6, (256, horizon_steps, 2)))
    gap = check_same_cost(controller, problem, probe)
    print(f"  cost parity:  pytorch_mppi rollout cost vs numpy evaluator, max relative gap {gap:.1e}")
    if gap > 1e-4:
        raise RuntimeError(f"pytorch_mppi and ours do not cost the same problem (relative gap {gap:.1e})")

    state = torch.as_tensor(problem.state, dtype=torch.float32)
    for _ in range(WARMUP_CALLS):
        action = controller.command(state)
    report_plan("pytorch_mppi", problem, controller.U.numpy().astype(float))
    if not float(action[0]) > 0.0:
        raise RuntimeError("pytorch_mppi: the first planned speed is not positive; the plan is not sane")
    without = plan_cost_without_perturbation_cost(torch_problem, problem, num_samples, horizon_steps)
    print(f"  pytorch_mppi without its perturbation cost: plan cost {without:.2f}")
    steps["pytorch_mppi"] = (lambda: controller.command(state), max(1, repeats // 4))
    timings = time_in_rounds(steps)
    result["ours_ms"], result["ours_p90_ms"] = timings["ours"]
    result["pytorch_mppi_ms"], result["pytorch_mppi_p90_ms"] = timings["pytorch_mppi"]
    result["ratio"] = result["pytorch_mppi_ms"] / result["ours_ms"]
    return result


def print_table(cases: list[dict[str, Any]]) -> None:
    def cell(value: float | None, digits: int, unit: str = "") -> str:
        return "n/a" if value is None else f"{value:.{digits}f}{unit}"

    header = ("samples", "horizon", "ours_ms", "ours_p90_ms", "pytorch_mppi_ms", "ratio")
    print("\n" + " ".join(f"{name:>{width}}" for name, width in zip(header, COLUMN_WIDTHS)))
    for case in cases:
        print(
            " ".join(
                f"{text:>{width}}"
                for text, width in zip(
                    (
                        str(case["samples"]),
                        str(case["horizon"]),
                        cell(case["ours_ms"], 3),
                        cell(case["ours_p90_ms"], 3),
                        cell(case["pytorch_mppi_ms"], 2),
                        cell(case["ratio"], 1, "x"),
                    ),
                    COLUMN_WIDTHS,
                )
            )
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON to PATH")
    parser.add_argument(
        "--repeats",
        type=int,
        default=200,
        metavar="N",
        help="timed calls of ours (default 200); pytorch_mppi gets N // 4",
    )
    parser.add_argument(
        "--numba-threads",
        type=int,
        metavar="N",
        default=MPPIConfig().num_threads,
        help=f"kernel threads for ours (default: the planner's default, {MPPIConfig().num_threads})",
    )
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats: must be >= 1")
    if not 1 <= args.numba_threads <= numba.config.NUMBA_NUM_THREADS:
        parser.error(f"--numba-threads: must be in [1, {numba.config.NUMBA_NUM_THREADS}]")
    numba.set_num_threads(args.numba_threads)  # so the machine description reports it
    if torch is not None:
        torch.set_num_threads(TORCH_THREADS)

    machine = machine_description()
    print(f"{machine['cpu']}, {machine['cores']} cores; python {machine['python']}, numpy {machine['numpy']}")
    print(f"ours: numba {machine['numba']}, {machine['numba_threads']} thread(s)")
    if TORCH_IMPORT_ERROR is None:
        print(
            f"pytorch_mppi {machine['pytorch_mppi']}: torch {machine['torch']}, float32, "
            f"{machine['torch_threads']} thread(s)"
        )
    else:
        print(
            "note: the pytorch_mppi comparison needs `pip install -e '.[bench]'` "
            f"({TORCH_IMPORT_ERROR}); measuring ours only, the pytorch_mppi fields are null"
        )

    cases = [run_case(samples, horizon, args.repeats, args.numba_threads) for samples, horizon in CASES]
    machine["numba_threading_layer"] = numba.threading_layer()  # known once a parallel kernel has run
    print_table(cases)
    print(f"(ratio = pytorch_mppi_ms / ours_ms; numba threading layer: {machine['numba_threading_layer']})")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump({"machine": machine, "cases": cases}, out, indent=2)
            out.write("\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

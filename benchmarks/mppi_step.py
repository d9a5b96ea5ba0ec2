"""Milliseconds per MPPI planning step: our fused-numba planner against pytorch_mppi and a jitted JAX MPPI.

What is measured
    The wall-clock time of one receding-horizon planning step (one MPPI iteration) on the
    single-agent problem (docs/design.md, "Experiment settings") with the ``weighted`` mixture KL switched on, at
    (800 samples, 20 steps) and (4000 samples, 30 steps). For ours a step is one call of
    ``MPPIPlanner.plan`` (predictability tables, sampling, rollout and cost of every sample, the
    importance update, the plan's cost breakdown, the logged best rollouts and the warm-start
    shift); for pytorch_mppi it is one call of ``MPPI.command``; for the JAX peer one call of the
    jitted step (below) and the transfer of the new plan to a numpy array. Ours is timed twice: with
    the default noise (``MPPIConfig.noise = "numpy"``) and with the counter-based ``"philox"`` option. Each planner is called repeatedly
    on the same state; a few warm-up calls (numba's cache load or compile, torch's first-call
    allocations) are excluded, and the median and 90th percentile of the timed calls are reported.
    The timed calls run in five rounds that alternate between the planners (back to back within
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
    machines (docs/design.md, "Machines"). Both counts, and numba's threading layer, are printed and stored. On
    the 2-core machines a two-thread kernel (``omp`` layer) waits about 8 ms whenever another process
    holds the second core; ``docs/benchmarks.md`` records it.

The JAX peer
    The same step as ours, written as a JAX user would (``JaxMPPI``): one ``jax.jit``-compiled
    function draws ``jax.random.normal`` float32 noise (threefry, JAX's default and here its fastest
    CPU generator; a fresh key split per call), clips, costs every sample with a ``lax.scan`` rollout
    over the horizon carrying all samples' states, samples on the last axis (faster here than
    ``jax.vmap`` of a per-sample scan; the same unicycle and the same running cost as ours:
    pseudo-Huber goal distance, control effort and the weighted KL as per-step quadratic
    coefficients), keeps ours' sample 0
    (the nominal) and sample 1 (the zero action), weights by ``softmax(-J / temperature)`` (non-finite
    costs get weight 0), takes the weighted mean and shifts it by one step, repeating the last
    control. No perturbation cost, as ours. It runs in float32 on one thread: ``XLA_FLAGS`` gets
    ``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`` before jax is imported.
    Its cost parity is checked like pytorch_mppi's: the jitted batch cost of the same probe
    sequences must match the numpy evaluator to float32 precision.

How to run
    ``python benchmarks/mppi_step.py [--json PATH] [--repeats N] [--numba-threads N]``

    ``--repeats`` is the number of timed calls of ours (default 200); pytorch_mppi, several times
    slower, gets a quarter of them (default 50); the JAX peer gets half. The comparison needs
    ``pip install -e '.[bench]'``; without torch or pytorch_mppi (jax) their fields are null.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

# benchmarks/machine.py (the script's own folder is on sys.path)
from machine import describe, load_average, package_version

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

# One XLA thread, set before jax is imported (XLA reads the flags once).
JAX_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {JAX_XLA_FLAGS}".strip()
os.environ.setdefault("JAX_PLATFORMS", "cpu")
try:
    import jax
    import jax.numpy as jnp

    JAX_IMPORT_ERROR: str | None = None
except ImportError as error:
    jax = None
    jnp = None
    JAX_IMPORT_ERROR = str(error)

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
COLUMN_WIDTHS = (8, 8, 9, 12, 8, 16, 7, 10, 10, 10)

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


def make_ours(num_samples: int, horizon_steps: int, threads: int, noise: str = "numpy") -> MPPIPlanner:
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
        noise=noise,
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


# --- JAX ----------------------------------------------------------------------------------------


def quadratic_kl_tables(tables: PredictabilityTables) -> tuple[np.ndarray, np.ndarray]:
    """The weighted KL of step ``k`` as ``constant[k] + sum_g a dx^2 + b dx dy + c dy^2``: returns the
    ``(H, 3, G)`` coefficients (scaled by ``lambda gamma^k w_gk``) and the ``(H,)`` constants."""
    scale = tables.step_weights[:, None] * tables.weights  # (H, G)
    precisions = tables.precisions
    cross = precisions[..., 0, 1] + precisions[..., 1, 0]
    coefficients = np.stack((precisions[..., 0, 0], cross, precisions[..., 1, 1]), axis=1)  # (H, 3, G)
    return 0.5 * scale[:, None, :] * coefficients, np.sum(scale * tables.offsets, axis=1)


class JaxMPPI:
    """Our MPPI step in JAX, float32: ``command()`` runs one jitted iteration and returns the plan."""

    def __init__(self, problem: PlanningProblem, tables: PredictabilityTables, num_samples: int, horizon_steps: int):
        quadratic, constant = quadratic_kl_tables(tables)

        def f32(array) -> jax.Array:
            return jnp.asarray(np.asarray(array, dtype=np.float32))

        goal, means, quadratic, constant = f32(problem.goal), f32(tables.means), f32(quadratic), f32(constant)
        effort = f32(COST.control_effort_weights)
        chol = f32(np.linalg.cholesky(NOISE_VARIANCE * np.eye(2)))
        low, high = f32(BOUNDS.low), f32(BOUNDS.high)
        goal_weight, delta = np.float32(COST.goal_weight), np.float32(COST.goal_smoothing_m)

        def rollout_costs(state: jax.Array, controls: jax.Array) -> jax.Array:
            """Costs ``(M,)`` of ``(H, 2, M)`` sequences: a ``lax.scan`` over the horizon whose carry is
            every sample's state (samples on the last axis, so each step is contiguous vector work;
            ``jax.vmap`` of a per-sample scan over ``(M, H, 2)`` took 11.3 ms instead of 8.3 ms here
            at 4000 x 30)."""

            def advance(carry, step_inputs):
                x, y, heading, cost = carry
                control, mode_means, coefficients, offset = step_inputs
                speed, turn_rate = control[0], control[1]
                cost = cost + effort[0] * speed * speed + effort[1] * turn_rate * turn_rate
                x = x + speed * jnp.cos(heading) * DT_S
                y = y + speed * jnp.sin(heading) * DT_S
                heading = heading + turn_rate * DT_S
                distance = jnp.sqrt((x - goal[0]) ** 2 + (y - goal[1]) ** 2 + delta * delta) - delta
                dx, dy = x - mode_means[:, 0, None], y - mode_means[:, 1, None]  # (G, M)
                a, b, c = (coefficient[:, None] for coefficient in coefficients)
                kl = offset + jnp.sum(a * dx * dx + b * dx * dy + c * dy * dy, axis=0)
                return (x, y, heading, cost + goal_weight * distance + kl), None

            count = controls.shape[2]
            start = tuple(jnp.full(count, state[i]) for i in range(3)) + (jnp.zeros(count, jnp.float32),)
            (_, _, _, cost), _ = jax.lax.scan(advance, start, (controls, means, quadratic, constant))
            return cost

        lower, upper = low[None, :, None], high[None, :, None]

        def step(nominal: jax.Array, key: jax.Array, state: jax.Array):
            key, subkey = jax.random.split(key)
            z = jax.random.normal(subkey, (horizon_steps, 2, num_samples - 2), jnp.float32)
            noise = jnp.einsum("ij,kjm->kim", chol, z)
            # Sample 0 is the nominal, sample 1 the zero action, as in ours.
            column = nominal[:, :, None]
            samples = jnp.concatenate((column, jnp.zeros_like(column), column + noise), axis=2)  # (H, 2, M)
            samples = jnp.clip(samples, lower, upper)
            costs = rollout_costs(state, samples)
            costs = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
            weights = jax.nn.softmax(-(costs - jnp.min(costs)) / TEMPERATURE)
            plan = samples @ weights
            warm_start = jnp.concatenate((plan[1:], plan[-1:]))
            return plan, warm_start, key

        self._step = jax.jit(step)
        # (M, H, 2) sequences -> (M,) costs, for the parity check.
        self.batch_cost = jax.jit(lambda state, controls: rollout_costs(state, jnp.transpose(controls, (1, 2, 0))))
        self.state = f32(problem.state)
        self._key = jax.random.key(SEED)
        self._warm_start = jnp.clip(jnp.zeros((horizon_steps, 2), jnp.float32), low, high)
        self.plan = np.asarray(self._warm_start)

    def command(self) -> np.ndarray:
        plan, self._warm_start, self._key = self._step(self._warm_start, self._key, self.state)
        self.plan = np.asarray(plan)  # waits for the result
        return self.plan


def check_jax_same_cost(controller: JaxMPPI, problem: PlanningProblem, controls: np.ndarray) -> float:
    """Largest relative gap between the JAX peer's batch cost and our evaluator on ``controls``."""
    theirs = np.asarray(controller.batch_cost(controller.state, jnp.asarray(controls, dtype=jnp.float32)))
    ours = np.array([plan_cost(problem, sequence) for sequence in controls])
    return float(np.max(np.abs(theirs - ours) / np.abs(ours)))


# --- the run ------------------------------------------------------------------------------------


def machine_description() -> dict[str, Any]:
    return {
        **describe(("numpy",)),
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
        "torch": torch.__version__ if torch is not None else None,
        "torch_threads": torch.get_num_threads() if torch is not None else None,
        "pytorch_mppi": package_version("pytorch_mppi") if TORCH_IMPORT_ERROR is None else None,
        "jax": jax.__version__ if jax is not None else None,
        "jaxlib": package_version("jaxlib") if jax is not None else None,
        "jax_backend": jax.default_backend() if jax is not None else None,
        "xla_flags": os.environ.get("XLA_FLAGS") if jax is not None else None,
        "load_average_before": load_average(),
    }


def report_plan(name: str, problem: PlanningProblem, controls: np.ndarray) -> None:
    cost = plan_cost(problem, controls)
    print(f"  {name + ':':<13} first control {np.round(controls[0], 3)}, plan cost {cost:.2f}")


def ratio(numerator: float | None, denominator: float | None) -> float | None:
    return None if numerator is None or denominator is None else numerator / denominator


def run_case(num_samples: int, horizon_steps: int, repeats: int, threads: int) -> dict[str, Any]:
    problem = make_problem(horizon_steps)
    tables = PredictabilityTables.build(problem.ego_prediction, COST, horizon_steps)
    zero_cost = plan_cost(problem, BOUNDS.clip(np.zeros((horizon_steps, 2))))
    print(f"\n{num_samples} samples x {horizon_steps} steps (cost of the zero-action plan: {zero_cost:.2f})")
    probe = BOUNDS.clip(np.random.default_rng(SEED).normal(0.8, 0.6, (256, horizon_steps, 2)))

    steps: dict[str, tuple[Callable[[], Any], int]] = {}
    for name, noise in (("ours", "numpy"), ("ours_philox", "philox")):
        ours = make_ours(num_samples, horizon_steps, threads, noise)
        for _ in range(WARMUP_CALLS):
            plan = ours.plan(problem)
        report_plan(name, problem, plan.controls)
        if not plan.controls[0, 0] > 0.0:
            raise RuntimeError(f"{name}: the first planned speed is not positive; the plan is not sane")
        steps[name] = ((lambda planner=ours: planner.plan(problem)), repeats)

    if JAX_IMPORT_ERROR is None:
        jax_peer = JaxMPPI(problem, tables, num_samples, horizon_steps)
        gap = check_jax_same_cost(jax_peer, problem, probe)
        print(f"  cost parity:  JAX batch cost vs numpy evaluator, max relative gap {gap:.1e}")
        if gap > 1e-4:
            raise RuntimeError(f"the JAX peer and ours do not cost the same problem (relative gap {gap:.1e})")
        for _ in range(WARMUP_CALLS):  # the first call compiles
            jax_peer.command()
        report_plan("jax", problem, jax_peer.plan.astype(float))
        if not jax_peer.plan[0, 0] > 0.0:
            raise RuntimeError("jax: the first planned speed is not positive; the plan is not sane")
        steps["jax"] = (jax_peer.command, max(1, repeats // 2))

    if TORCH_IMPORT_ERROR is None:
        torch_problem = TorchProblem.build(problem, tables)
        controller = make_pytorch_mppi(torch_problem, num_samples, horizon_steps)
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
        steps["pytorch_mppi"] = ((lambda: controller.command(state)), max(1, repeats // 4))

    timings = time_in_rounds(steps)
    result: dict[str, Any] = {"samples": num_samples, "horizon": horizon_steps}
    for name in ("ours", "ours_philox", "jax", "pytorch_mppi"):
        result[f"{name}_ms"], result[f"{name}_p90_ms"] = timings.get(name, (None, None))
    # Every ratio is peer_ms / ours_ms: both sides are in the record.
    result["ratio"] = ratio(result["pytorch_mppi_ms"], result["ours_ms"])
    result["jax_ratio"] = ratio(result["jax_ms"], result["ours_ms"])
    result["philox_ratio"] = ratio(result["pytorch_mppi_ms"], result["ours_philox_ms"])
    result["philox_jax_ratio"] = ratio(result["jax_ms"], result["ours_philox_ms"])
    return result


def print_table(cases: list[dict[str, Any]]) -> None:
    def cell(value: float | None, digits: int, unit: str = "") -> str:
        return "n/a" if value is None else f"{value:.{digits}f}{unit}"

    header = (
        "samples",
        "horizon",
        "ours_ms",
        "ours_philox",
        "jax_ms",
        "pytorch_mppi_ms",
        "ratio",
        "jax_ratio",
        "ph_ratio",
        "ph_jax_r",
    )
    print("\n" + " ".join(f"{name:>{width}}" for name, width in zip(header, COLUMN_WIDTHS)))
    for case in cases:
        texts = (
            str(case["samples"]),
            str(case["horizon"]),
            cell(case["ours_ms"], 3),
            cell(case["ours_philox_ms"], 3),
            cell(case["jax_ms"], 3),
            cell(case["pytorch_mppi_ms"], 2),
            cell(case["ratio"], 1, "x"),
            cell(case["jax_ratio"], 2, "x"),
            cell(case["philox_ratio"], 1, "x"),
            cell(case["philox_jax_ratio"], 2, "x"),
        )
        print(" ".join(f"{text:>{width}}" for text, width in zip(texts, COLUMN_WIDTHS)))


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
            f"({TORCH_IMPORT_ERROR}); its fields are null"
        )
    if JAX_IMPORT_ERROR is None:
        print(f"jax {machine['jax']} ({machine['jax_backend']}), float32, XLA_FLAGS={machine['xla_flags']!r}")
    else:
        print(f"note: the JAX peer needs `pip install -e '.[bench]'` ({JAX_IMPORT_ERROR}); its fields are null")

    cases = [run_case(samples, horizon, args.repeats, args.numba_threads) for samples, horizon in CASES]
    machine["numba_threading_layer"] = numba.threading_layer()  # known once a parallel kernel has run
    machine["load_average_after"] = load_average()
    print_table(cases)
    print(
        "(ratio = pytorch_mppi_ms / ours_ms, jax_ratio = jax_ms / ours_ms; ph_ratio and ph_jax_r the same "
        f"over ours_philox_ms; numba threading layer: {machine['numba_threading_layer']}; "
        f"load average {machine['load_average_before']} -> {machine['load_average_after']})"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump({"machine": machine, "cases": cases}, out, indent=2)
            out.write("\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The road MPC's closed-form collision derivatives (``planners.casadi_mpc.road``, ``analytic_collision_derivatives``).

Oracles: CasADi's AD of the twin's own collision expression (``pa_compare.costs.road_symbolic``), a
second implementation of the same derivatives, at points where the ego's circles overlap the other
vehicles' (every pair's weight matters, ties of the max included); central finite differences of the
twin's value; and the whole NLP's solver functions (objective, gradient, Lagrangian Hessian) and the
closed-loop plans, with the option on against off.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from pa_compare.compiled.rollouts import bicycle_rollout
from pa_compare.core.dynamics import BicycleParameters
from pa_compare.core.roads import Polyline
from pa_compare.core.types import Prediction
from pa_compare.costs.road import (
    Footprint,
    PredictedVehicles,
    ReferencePath,
    RoadCostConfig,
    RoadCostTables,
    RoadPlanningProblem,
)
from pa_compare.costs.road_symbolic import FRENET_COLUMNS, collision_rows, frenet_segments, symbolic_road_cost_terms
from pa_compare.families.road.closed_loop import simulate_road
from pa_compare.families.road.episode import make_vehicle_planners
from pa_compare.families.road.scenario import t_junction
from pa_compare.planning.interface import RoadPlannerSpec
from planners.casadi_mpc.road import RoadCasadiMPCConfig, _RoadNLP, _Structure, collision_derivatives

HORIZON = 20
DT = 0.1
VEHICLE = BicycleParameters()
FOOTPRINT = Footprint.of(VEHICLE)
OFFSETS = list(FOOTPRINT.offsets_m)
ROW = 2 * 3 + 4  # 3 circles per other vehicle


def twin_block(tau: float) -> ca.Function:
    """``(p_x, p_y, yaw), row -> (value, AD gradient, AD Hessian)`` of the twin's collision term for one
    step and one other vehicle, at unit weight."""
    position_yaw, row = ca.SX.sym("z", 3), ca.SX.sym("row", ROW)
    states = ca.vertcat(ca.SX.zeros(1, 5), ca.horzcat(position_yaw.T, ca.SX.zeros(1, 2)))
    value = symbolic_road_cost_terms(
        states,
        ca.SX.zeros(1, 2),
        RoadCostConfig(collision_weight=1.0),
        [[0.0] * FRENET_COLUMNS] * 2,
        0.0,
        OFFSETS,
        [[[row[i] for i in range(ROW)]]],
        None,
        tau,
    )["collision"]
    hessian, gradient = ca.hessian(value, position_yaw)
    return ca.Function("twin", [position_yaw, row], [value, gradient, hessian])


def closed_form(tau: float) -> ca.Function:
    position_yaw, row = ca.SX.sym("z", 3), ca.SX.sym("row", ROW)
    gradient, hessian = collision_derivatives(position_yaw, row, OFFSETS, tau)
    return ca.Function("closed_form", [position_yaw, row], [ca.vertcat(*gradient), ca.blockcat(hessian)])


def overlapping_point(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An ego pose and a row whose circles lie within 2 m of the ego's (large overlaps), with a random
    positive-definite ``S^-1`` and scale in (0, 1]."""
    position_yaw = np.array([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)])
    centres = position_yaw[:2] + rng.normal(scale=1.0, size=(3, 2))
    a = rng.normal(size=(2, 2))
    inverse = 0.3 * a @ a.T + 0.2 * np.eye(2)
    row = np.concatenate((centres.ravel(), [inverse[0, 0], inverse[0, 1], inverse[1, 1], rng.uniform(0.2, 1.0)]))
    return position_yaw, row


@pytest.mark.parametrize("tau", [0.005, 0.05, 0.5])
def test_the_closed_form_equals_ad_of_the_twin(tau):
    twin, closed = twin_block(tau), closed_form(tau)
    rng = np.random.default_rng(7)
    for _ in range(40):
        position_yaw, row = overlapping_point(rng)
        _, gradient, hessian = (np.asarray(out) for out in twin(position_yaw, row))
        gradient_cf, hessian_cf = (np.asarray(out) for out in closed(position_yaw, row))
        scale = max(1.0, np.max(np.abs(hessian)))
        np.testing.assert_allclose(gradient_cf, gradient, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(hessian_cf, hessian, rtol=0, atol=1e-11 * scale)
        np.testing.assert_array_equal(hessian_cf, hessian_cf.T)


def test_the_closed_form_gradient_is_the_twins_finite_difference_at_a_tie():
    """Two circle pairs at exactly the same overlap (the max's kink): the smooth maximum has no kink,
    and the closed form's gradient is the central difference of the twin's value."""
    tau = 0.005
    twin, closed = twin_block(tau), closed_form(tau)
    position_yaw = np.array([0.3, -0.2, 0.0])
    rear = position_yaw[:2] + np.array([OFFSETS[0], 0.0])  # the rearmost ego circle (yaw 0)
    # Two other circles 0.6 m behind and 0.6 m to the right of it (isotropic S^-1: equal overlaps, the
    # largest of the nine), the third far away.
    centres = [rear + [-0.6, 0.0], rear + [0.0, -0.6], [50.0, 50.0]]
    row = np.concatenate((np.ravel(centres), [2.0, 0.0, 2.0, 0.9]))
    step = 1e-6
    difference = np.array(
        [
            (float(twin(position_yaw + step * e, row)[0]) - float(twin(position_yaw - step * e, row)[0])) / (2 * step)
            for e in np.eye(3)
        ]
    )
    gradient_cf = np.asarray(closed(position_yaw, row)[0]).ravel()
    np.testing.assert_allclose(gradient_cf, difference, rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(gradient_cf)) > 1e-2  # the overlaps matter here


def crossing_problem(seed: int = 0) -> RoadPlanningProblem:
    """A straight lane and two other vehicles driving across and along the ego's path within the horizon."""
    path = Polyline(np.array([[0.0, 0.0], [300.0, 0.0]])).resampled(0.5)
    count = len(path.vertices)
    reference = ReferencePath(path, np.full(count, 3.5), np.full(count, 3.5), 0.5)
    steps = np.arange(1, HORIZON + 1) * DT
    rng = np.random.default_rng(seed)
    centres = np.stack(
        (
            np.column_stack((np.full(HORIZON, 26.0), -6.0 + 6.0 * steps)),  # crossing
            np.column_stack((22.0 + 3.0 * steps, np.full(HORIZON, 0.8))),  # alongside
        ),
        axis=1,
    )  # (H, 2, 2)
    offsets = np.array([[-1.5, 0.0], [0.0, 0.0], [1.5, 0.0]])
    circles = centres[:, :, None, :] + offsets[None, None, :, :]
    covariances = np.broadcast_to(np.diag([0.2, 0.1]) + 0.05 * rng.random() * np.eye(2), (HORIZON, 2, 2, 2))
    others = PredictedVehicles(circles, covariances.copy(), FOOTPRINT.radius_m)
    prediction = Prediction.gaussian(
        np.column_stack((20.0 + 4.0 * steps, np.zeros(HORIZON))), np.broadcast_to(np.diag([0.3, 0.2]), (HORIZON, 2, 2))
    )
    return RoadPlanningProblem(np.array([20.0, 0.0, 0.0, 4.0, 0.0]), reference, prediction, others, FOOTPRINT)


def nlp_pair(problem: RoadPlanningProblem, solver: str):
    cost = RoadCostConfig(predictability_weight=2.5)
    config = RoadCasadiMPCConfig(solver=solver)
    structure = _Structure(problem.others.count, problem.others.circles.shape[2], problem.footprint.count)
    analytic = _RoadNLP(structure, config, cost, problem.footprint)
    ad = _RoadNLP(structure, replace(config, analytic_collision_derivatives=False), cost, problem.footprint)
    return analytic, ad, cost


def lagrangian_hessian(solver, decision, parameters, multipliers) -> np.ndarray:
    """The dense Hessian output of ``solver``'s ``nlp_hess_l`` (its last output) at lam_f = 1.7."""
    out = solver.get_function("nlp_hess_l")(decision, parameters, 1.7, multipliers)
    return np.asarray(ca.densify(out[-1] if isinstance(out, tuple) else out))


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_the_nlp_functions_are_the_ad_nlps(solver):
    problem = crossing_problem()
    analytic, ad, cost = nlp_pair(problem, solver)
    assert analytic.analytic and not ad.analytic
    rng = np.random.default_rng(3)
    controls = np.column_stack((rng.uniform(-1, 1, HORIZON), rng.uniform(-0.1, 0.1, HORIZON)))
    states = bicycle_rollout(problem.state, controls, DT, VEHICLE)
    decision = analytic.pack(states, controls)
    tables = RoadCostTables.build(problem, cost, HORIZON)
    parameters = analytic.parameters(problem, frenet_segments(problem.reference, states[:, :2]), tables, HORIZON)
    assert np.max(collision_rows(problem, tables, HORIZON)[..., -1]) > 0
    multipliers = rng.normal(size=5 * HORIZON)
    for name, arguments in (
        ("nlp_f", [decision, parameters]),
        ("nlp_grad_f", [decision, parameters]),
        ("nlp_hess_l", [decision, parameters, 1.7, multipliers]),
    ):
        got = analytic.cold.get_function(name)(*arguments)
        want = ad.cold.get_function(name)(*arguments)
        got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
        for a, b in zip(got, want):
            assert a.sparsity() == b.sparsity(), name
            a, b = np.asarray(ca.densify(a)), np.asarray(ca.densify(b))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(b))), err_msg=name)
    # The collision term is active there: its Hessian is a visible part of the Lagrangian's.
    collision_free = _RoadNLP(_Structure(0, 3, 3), RoadCasadiMPCConfig(solver=solver), cost, problem.footprint).cold
    free_parameters = np.concatenate((parameters[: (HORIZON + 1) * FRENET_COLUMNS], parameters[-7 * HORIZON :]))
    difference = lagrangian_hessian(ad.cold, decision, parameters, multipliers) - lagrangian_hessian(
        collision_free, decision, free_parameters, multipliers
    )
    assert np.max(np.abs(difference)) > 1.0


def test_a_road_episode_plans_the_same_with_and_without_the_closed_form():
    scenario = t_junction(max_time_s=1.5)
    plans = []
    for analytic in (True, False):
        options = {**scenario.planner_options.get("casadi_mpc", {}), "analytic_collision_derivatives": analytic}
        planners = make_vehicle_planners(
            replace(scenario, planner_options={"casadi_mpc": options}), "casadi_mpc", 5.0, 1
        )
        plans.append(simulate_road(scenario, planners, scenario.initial_states(1)))
    with_closed_form, with_ad = plans
    assert with_closed_form.controls.shape == with_ad.controls.shape
    np.testing.assert_allclose(with_closed_form.controls, with_ad.controls, rtol=0, atol=1e-6)
    np.testing.assert_allclose(with_closed_form.plan_states, with_ad.plan_states, rtol=0, atol=1e-6)


def test_without_other_vehicles_or_smoothing_the_ad_nlp_is_kept():
    footprint = FOOTPRINT
    cost = RoadCostConfig()
    assert not _RoadNLP(_Structure(0, 3, 3), RoadCasadiMPCConfig(), cost, footprint).analytic
    exact_max = RoadCasadiMPCConfig(collision_smoothing=0.0)
    assert not _RoadNLP(_Structure(1, 3, 3), exact_max, cost, footprint).analytic
    assert _RoadNLP(_Structure(1, 3, 3), RoadCasadiMPCConfig(), cost, footprint).analytic


def test_a_road_planner_spec_accepts_the_option():
    from pa_compare.planning.registry import make_planner

    spec = RoadPlannerSpec(cost=RoadCostConfig(), vehicle=VEHICLE, horizon_steps=HORIZON, dt_s=DT, seed=0)
    planner = make_planner("casadi_mpc", spec, analytic_collision_derivatives=False)
    assert planner.config.analytic_collision_derivatives is False

"""CasADi cost twins: parity with the numpy evaluator, and KL derivatives against finite differences."""

import zlib

import casadi as ca
import numpy as np
import pytest

from pa_compare.core.kl import gaussian_kl, mixture_kl
from pa_compare.core.types import Obstacles, PlanningProblem, Prediction
from pa_compare.costs.symbolic import gaussian_kl_2d, mixture_kl_2d, symbolic_cost_terms
from pa_compare.costs.terms import UNICYCLE_TERMS, term_names, with_only
from pa_compare.costs.unicycle import CostConfig, evaluate_cost_terms
from planners.casadi_mpc.planner import _NLP, CasadiMPCConfig, _Structure


def random_spd(rng, batch=(), scale=1.0):
    a = rng.normal(size=batch + (2, 2))
    return scale * (a @ np.swapaxes(a, -1, -2) + 0.2 * np.eye(2))


def entries(cov):
    return (cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1])


def random_mixture(rng, modes, extreme_weights=False):
    if extreme_weights:  # one mode near 1, the others near 0 (and one exactly 0 when possible)
        weights = np.full(modes, 1e-9)
        if modes > 2:
            weights[-1] = 0.0
        weights[0] = 1.0 - weights[1:].sum()
    else:
        weights = rng.dirichlet(np.ones(modes))
    return weights, rng.normal(scale=2.0, size=(modes, 2)), random_spd(rng, (modes,), scale=0.5)


def symbolic_function(method, cov_q, weights, means, covs):
    position = ca.SX.sym("p", 2)
    if method == "gaussian":
        expression = gaussian_kl_2d(position, cov_q, means[0], entries(covs[0]))
    else:
        expression = mixture_kl_2d(
            position, cov_q, list(weights), [m for m in means], [entries(c) for c in covs], method
        )
    gradient = ca.gradient(expression, position)
    hessian = ca.hessian(expression, position)[0]
    return ca.Function("kl", [position], [expression, gradient, hessian])


def reference_kl(method, cov_q, weights, means, covs):
    """The numpy KL module (an independent implementation) as a function of the planned position."""
    if method == "gaussian":
        return lambda p: float(gaussian_kl(p, cov_q, means[0], covs[0]))
    return lambda p: float(mixture_kl(p, cov_q, weights, means, covs, method=method))


def central_gradient(f, x, h=1e-5):
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def central_hessian(f, x, h=1e-4):
    out = np.empty((x.size, x.size))
    for i, ei in enumerate(np.eye(x.size)):
        for j, ej in enumerate(np.eye(x.size)):
            out[i, j] = (
                f(x + h * ei + h * ej) - f(x + h * ei - h * ej) - f(x - h * ei + h * ej) + f(x - h * ei - h * ej)
            ) / (4 * h * h)
    return out


def assert_derivatives_match(symbolic, reference, point):
    """Value, gradient and Hessian of a casadi expression against the numpy function and central differences."""
    value, gradient, hessian = (np.asarray(v, float) for v in symbolic(point))
    scale = 1.0 + abs(reference(point))
    np.testing.assert_allclose(value.item(), reference(point), rtol=1e-10, atol=1e-10 * scale)
    np.testing.assert_allclose(gradient.ravel(), central_gradient(reference, point), rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(hessian, central_hessian(reference, point), rtol=1e-4, atol=1e-5 * scale)


@pytest.mark.parametrize("method", ["gaussian", "variational", "weighted"])
@pytest.mark.parametrize("extreme_weights", [False, True])
def test_kl_gradient_and_hessian_match_finite_differences(method, extreme_weights):
    # crc32, not hash(): str hashes are salted per process, so hash() would draw other cases on every run.
    rng = np.random.default_rng(zlib.crc32(f"{method}/{extreme_weights}".encode()))
    for case in range(30):
        modes = 1 if method == "gaussian" else int(rng.integers(2, 5))
        weights, means, covs = random_mixture(rng, modes, extreme_weights)
        cov_q = random_spd(rng, scale=0.05)
        point = means[case % modes] + rng.normal(scale=1.5, size=2)
        assert_derivatives_match(
            symbolic_function(method, cov_q, weights, means, covs),
            reference_kl(method, cov_q, weights, means, covs),
            point,
        )


def test_gaussian_kl_gradient_in_the_mean_is_the_precision_times_the_offset():
    rng = np.random.default_rng(7)
    for _ in range(50):
        mean_q, mean_p = rng.normal(size=(2, 2))
        cov_q, cov_p = random_spd(rng, scale=0.1), random_spd(rng)
        position = ca.SX.sym("m", 2)
        gradient = ca.Function(
            "g", [position], [ca.gradient(gaussian_kl_2d(position, cov_q, mean_p, entries(cov_p)), position)]
        )
        np.testing.assert_allclose(
            np.asarray(gradient(mean_q)).ravel(), np.linalg.solve(cov_p, mean_q - mean_p), rtol=1e-10, atol=1e-12
        )


def test_a_deliberately_wrong_kl_term_fails_the_derivative_check():
    """The check above can fail: a KL whose quadratic uses Sigma_p instead of its inverse."""
    rng = np.random.default_rng(3)
    weights, means, covs = random_mixture(rng, 1)
    cov_q = random_spd(rng, scale=0.05)
    position = ca.SX.sym("p", 2)
    diff = position - means[0]
    correct = gaussian_kl_2d(position, cov_q, means[0], entries(covs[0]))
    quadratic_right = 0.5 * ca.mtimes([diff.T, ca.DM(np.linalg.inv(covs[0])), diff])
    quadratic_wrong = 0.5 * ca.mtimes([diff.T, ca.DM(covs[0]), diff])
    wrong = correct - quadratic_right + quadratic_wrong
    symbolic = ca.Function("kl", [position], [wrong, ca.gradient(wrong, position), ca.hessian(wrong, position)[0]])
    with pytest.raises(AssertionError):
        assert_derivatives_match(symbolic, reference_kl("gaussian", cov_q, weights, means, covs), means[0] + 1.0)


def active_problem(rng, horizon=6, modes=3):
    """Random states near obstacles, so every term (collision hinge included) is active."""
    controls = np.column_stack((rng.uniform(0.2, 1.5, horizon), rng.uniform(-1.0, 1.0, horizon)))
    states = np.cumsum(np.vstack((rng.normal(size=(1, 3)), rng.normal(scale=0.3, size=(horizon, 3)))), axis=0)
    centres = states[1:, None, :2] + rng.normal(scale=0.3, size=(horizon, 2, 2))
    weights, means, covs = random_mixture(rng, modes)
    prediction = Prediction(
        np.broadcast_to(weights, (horizon, modes)),
        states[1:, None, :2] + means[None] * 0.5,
        np.broadcast_to(covs, (horizon, modes, 2, 2)),
    )
    problem = PlanningProblem(
        state=states[0],
        goal=rng.normal(size=2) * 5,
        ego_prediction=prediction,
        obstacles=Obstacles(centres, np.array([0.8, 1.2])),
    )
    return states, controls, problem


@pytest.mark.parametrize("method", ["variational", "weighted"])
@pytest.mark.parametrize("goal_smoothing_m", [1e-3, 0.3, 0.0])
def test_nlp_objective_equals_the_numpy_evaluator_with_every_term_active(method, goal_smoothing_m):
    rng = np.random.default_rng(11)
    cost = CostConfig(
        goal_weight=0.7,
        control_effort_weights=(0.3, 0.2),
        collision_weight=50.0,
        predictability_weight=4.0,
        discount=0.8,
        planned_position_covariance=((0.02, 0.005), (0.005, 0.01)),
        kl_method=method,
        goal_smoothing_m=goal_smoothing_m,
    )
    for _ in range(10):
        states, controls, problem = active_problem(rng)
        expected = evaluate_cost_terms(states, controls, problem, cost)
        assert all(float(value) > 0 for value in expected.values()), expected
        nlp = _NLP(_Structure(modes=3, obstacles=2), CasadiMPCConfig(horizon_steps=6), cost)
        objective = ca.Function("f", [nlp.decision, nlp.parameter_vector], [nlp.objective])
        got = float(objective(nlp.pack(controls, states), nlp.parameters(problem, 6)))
        assert got == pytest.approx(sum(float(v) for v in expected.values()), rel=1e-10)
        symbolic = symbolic_terms(states, controls, problem, cost)
        # Both twins compute exactly the declared terms, in the declared order: no term missing in
        # either, none computed beyond the declaration.
        assert tuple(expected) == tuple(symbolic) == term_names(UNICYCLE_TERMS)
        for term in UNICYCLE_TERMS:
            got = float(ca.evalf(symbolic[term.name]))
            assert got == pytest.approx(float(expected[term.name]), rel=1e-10, abs=1e-12), term.name


@pytest.mark.parametrize("name", term_names(UNICYCLE_TERMS))
def test_each_declared_term_alone_is_the_whole_symbolic_cost(name):
    """With every other declared weight zero, the CasADi terms other than ``name`` vanish and
    ``name`` equals the evaluator's (a weight read by the wrong term would show here)."""
    rng = np.random.default_rng(13)
    cost = CostConfig(
        goal_weight=0.7,
        control_effort_weights=(0.3, 0.2),
        collision_weight=50.0,
        predictability_weight=4.0,
        discount=0.8,
        kl_method="variational",
    )
    alone = with_only(cost, UNICYCLE_TERMS, name)
    for _ in range(5):
        states, controls, problem = active_problem(rng)
        expected = evaluate_cost_terms(states, controls, problem, alone)
        symbolic = {
            key: float(ca.evalf(value)) for key, value in symbolic_terms(states, controls, problem, alone).items()
        }
        assert float(expected[name]) > 0
        assert symbolic[name] == pytest.approx(float(expected[name]), rel=1e-10, abs=1e-12)
        assert all(value == 0.0 for key, value in symbolic.items() if key != name), symbolic


def symbolic_terms(states, controls, problem, cost):
    """``symbolic_cost_terms`` of one numeric trajectory (casadi DM expressions)."""
    return symbolic_cost_terms(
        ca.DM(states),
        ca.DM(controls),
        ca.DM(problem.goal),
        cost,
        _numeric_prediction(problem),
        _numeric_obstacles(problem),
    )


def test_objective_gradient_matches_finite_differences_of_the_numpy_evaluator():
    rng = np.random.default_rng(12)
    cost = CostConfig(
        goal_weight=0.7,
        control_effort_weights=(0.3, 0.2),
        collision_weight=50.0,
        predictability_weight=4.0,
        discount=0.8,
        kl_method="variational",
    )
    states, controls, problem = active_problem(rng)
    nlp = _NLP(_Structure(modes=3, obstacles=2), CasadiMPCConfig(horizon_steps=6), cost)
    gradient = ca.Function("g", [nlp.decision, nlp.parameter_vector], [ca.gradient(nlp.objective, nlp.decision)])
    decision = nlp.pack(controls, states)
    got = np.asarray(gradient(decision, nlp.parameters(problem, 6))).ravel()

    def numpy_total(vector):
        u = nlp.unpack_controls(vector, 6)
        x = np.vstack((states[:1], vector[12:].reshape((6, 3), order="F")))
        return float(sum(evaluate_cost_terms(x, u, problem, cost).values()))

    np.testing.assert_allclose(got, central_gradient(numpy_total, decision), rtol=1e-6, atol=1e-6)


def _numeric_prediction(problem):
    p = problem.ego_prediction
    return (
        [list(p.weights[k]) for k in range(p.horizon_steps)],
        [[p.means[k, i] for i in range(p.num_modes)] for k in range(p.horizon_steps)],
        [[entries(p.covariances[k, i]) for i in range(p.num_modes)] for k in range(p.horizon_steps)],
    )


def _numeric_obstacles(problem):
    o = problem.obstacles
    return [[o.centres[k, j] for j in range(o.radii.size)] for k in range(o.centres.shape[0])], list(o.radii)

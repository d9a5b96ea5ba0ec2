"""The structure-exploiting interior point of ``pa_compare.prediction.game_newton``.

Oracles: CasADi's derivatives of the reference NLP (``game.reference_problem``) for every value,
gradient, Jacobian and Hessian entry ``_evaluate`` writes; a dense solve of the whole condensed
Newton system (numpy) for the Riccati step and its multipliers; the eigenvalues of the null-space
reduced Hessian for the inertia test; a fresh code generation for the generated module. The KKT
conditions at the returned solutions are checked for every solver in ``test_game.py``.
"""

from itertools import combinations

import casadi as ca
import numpy as np
import pytest

from pa_compare.core.dynamics import ControlBounds
from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.prediction import game, game_newton
from pa_compare.prediction.game import GameConfig, GamePredictionModel, VariableLayout
from pa_compare.prediction.game_newton_codegen import GENERATED_PATH, rotation_function, term_module_source
from pa_compare.prediction.game_newton_terms import rotation_derivatives

HORIZON, DT = 6, 0.2


def _solver(num_agents=3, config=GameConfig()):
    layout = VariableLayout(num_agents, HORIZON, tuple(combinations(range(num_agents), 2)))
    return layout, game_newton.build_newton_solvers(config, layout, DT, ControlBounds())


def _random_point(layout, solver, seed):
    """A reference-layout point with controls inside the box and positive slacks, parameters, multipliers."""
    rng = np.random.default_rng(seed)
    z = rng.normal(scale=1.0, size=layout.num_variables)
    z[solver.u_index] = rng.uniform(solver.bounds_low + 0.05, solver.bounds_high - 0.05, solver.u_index.shape)
    z[solver.s_index[1:]] = rng.uniform(0.1, 1.0, solver.s_index[1:].shape)
    parameters = rng.normal(scale=2.0, size=5 * layout.num_agents)
    lam_g = rng.normal(size=layout.num_constraints)
    lam_g[solver.sep_row[1:]] = -rng.uniform(0.1, 5.0, solver.sep_row[1:].shape)  # -y_c
    return z, parameters, lam_g


def _stage(solver, z, parameters):
    n = solver.layout.num_agents
    X = np.empty((HORIZON + 1, 3 * n))
    X[0] = parameters[: 3 * n]
    X[1:] = z[solver.x_index[1:]]
    Sl = np.ones((HORIZON + 1, len(solver.layout.pairs)))
    Sl[1:] = z[solver.s_index[1:]]
    return X, z[solver.u_index].copy(), Sl, parameters[3 * n :].reshape(n, 2).copy()


def _outputs(solver):
    n, num_pairs = solver.layout.num_agents, len(solver.layout.pairs)
    nx, nu = 3 * n, 2 * n
    return (
        np.zeros((HORIZON + 1, nx)),
        np.zeros((HORIZON, nu)),
        np.zeros((HORIZON + 1, num_pairs)),
        np.zeros((HORIZON, nx)),
        np.zeros((HORIZON + 1, num_pairs)),
        np.zeros((HORIZON + 1, nx, nx)),
        np.zeros((HORIZON, nu, nu)),
        np.zeros((HORIZON, nu, nx)),
        np.zeros((HORIZON, nx, nx)),
        np.zeros((HORIZON, nu, nu)),
        np.zeros((HORIZON, nx, nx)),
        np.zeros((HORIZON, nx, nu)),
        np.zeros((HORIZON + 1, num_pairs, nx)),
    )


def _evaluate(solver, z, parameters, lam_g):
    X, U, Sl, goals = _stage(solver, z, parameters)
    out = _outputs(solver)
    lam = lam_g[solver.dyn_row]
    y_c = np.ones((HORIZON + 1, len(solver.layout.pairs)))
    y_c[1:] = -lam_g[solver.sep_row[1:]]
    f = game_newton._evaluate(
        X, U, Sl, goals, solver.weights, DT, solver.separation_sq, solver.pair_i, solver.pair_j, lam, y_c, out, True
    )
    return f, out


def _dense_hessian(solver, out):
    """The Lagrangian Hessian in the reference layout, assembled from the stage blocks."""
    Q, R, S, C, E = out[5:10]
    n = solver.layout.num_variables
    hessian = np.zeros((n, n))
    xi, ui = solver.x_index, solver.u_index
    for k in range(1, HORIZON + 1):
        hessian[np.ix_(xi[k], xi[k])] += Q[k]
    for k in range(HORIZON):
        hessian[np.ix_(ui[k], ui[k])] += R[k]
    for k in range(1, HORIZON):
        hessian[np.ix_(ui[k], xi[k])] += S[k]
        hessian[np.ix_(xi[k], ui[k])] += S[k].T
        hessian[np.ix_(xi[k], xi[k + 1])] += C[k]
        hessian[np.ix_(xi[k + 1], xi[k])] += C[k].T
        hessian[np.ix_(ui[k], ui[k - 1])] += E[k]
        hessian[np.ix_(ui[k - 1], ui[k])] += E[k].T
    return hessian


@pytest.mark.parametrize("seed", [0, 1])
def test_every_derivative_equals_casadis_of_the_reference_nlp(seed):
    layout, solver = _solver()
    problem = game.reference_problem(GameConfig(), layout, DT)
    z_sym, p_sym, f_sym, g_sym = problem["x"], problem["p"], problem["f"], problem["g"]
    lam_sym = ca.SX.sym("lam", g_sym.numel())
    lagrangian = f_sym + ca.dot(lam_sym, g_sym)
    reference = ca.Function(
        "reference",
        [z_sym, p_sym, lam_sym],
        [f_sym, ca.gradient(f_sym, z_sym), g_sym, ca.jacobian(g_sym, z_sym), ca.hessian(lagrangian, z_sym)[0]],
    )
    z, parameters, lam_g = _random_point(layout, solver, seed)
    f_ref, grad_ref, g_ref, jac_ref, hess_ref = (np.asarray(v) for v in reference(z, parameters, lam_g))
    f, out = _evaluate(solver, z, parameters, lam_g)
    gx, gu, gs, defects, sep = out[:5]
    A, B, J = out[10:13]
    np.testing.assert_allclose(f, f_ref.item(), rtol=1e-12)
    gradient = np.zeros(layout.num_variables)
    gradient[solver.x_index[1:]] = gx[1:]
    gradient[solver.u_index] = gu
    gradient[solver.s_index[1:]] = gs[1:]
    np.testing.assert_allclose(gradient, grad_ref.ravel(), atol=1e-11)
    g_ref = g_ref.ravel()
    np.testing.assert_allclose(defects, g_ref[solver.dyn_row], atol=1e-12)
    np.testing.assert_allclose(sep[1:], g_ref[solver.sep_row[1:]] - solver.separation_sq, atol=1e-12)
    for k in range(HORIZON):  # the dynamics rows hold -A_k, -B_k (and the identity on x_k+1)
        rows = solver.dyn_row[k]
        np.testing.assert_allclose(jac_ref[np.ix_(rows, solver.u_index[k])], -B[k], atol=1e-12)
        if k >= 1:
            np.testing.assert_allclose(jac_ref[np.ix_(rows, solver.x_index[k])], -A[k], atol=1e-12)
            np.testing.assert_allclose(jac_ref[np.ix_(solver.sep_row[k], solver.x_index[k])], J[k], atol=1e-12)
    np.testing.assert_allclose(_dense_hessian(solver, out), hess_ref, atol=1e-10)


def test_the_generated_rotation_code_is_current_and_equals_casadi():
    assert GENERATED_PATH.read_text() == term_module_source(), "run python -m pa_compare.prediction.game_newton_codegen"
    function = rotation_function()
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, w = rng.normal(size=4), np.array([rng.uniform(0.5, 3.0), rng.uniform(1.0, 4.0)])
        gradient, hessian = np.empty(4), np.empty((4, 4))
        value = rotation_derivatives(x, w, gradient, hessian)
        expected = [np.asarray(v) for v in function(x, w)]
        np.testing.assert_allclose(value, expected[0].item(), rtol=1e-13)
        np.testing.assert_allclose(gradient, expected[1].ravel(), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(hessian, expected[2], rtol=1e-12, atol=1e-14)


def _dense_newton(solver, z, parameters, out, y, mu, delta):
    """The condensed primal-dual Newton system in every reference variable, solved densely.

    ``(W + delta I + sum sigma_i grad h_i grad h_i^T) dz + J_D^T lam_new = -(grad f - mu sum grad h_i / h_i)``,
    ``J_D dz = -D``, for the box, slack and separation inequalities ``h_i``.
    """
    layout = solver.layout
    lam, y_lo, y_hi, y_s, y_c = y
    n, m = layout.num_variables, len(solver.dyn_row.ravel())
    gx, gu, gs, defects, sep = out[:5]
    A, B, J = out[10:13]
    hessian = _dense_hessian(solver, out) + delta * np.eye(n)
    hessian[solver.s_index[1:].ravel(), solver.s_index[1:].ravel()] -= delta  # slacks are not regularised
    gradient = np.zeros(n)
    gradient[solver.x_index[1:]] = gx[1:]
    gradient[solver.u_index] = gu
    gradient[solver.s_index[1:]] = gs[1:]
    jac_d = np.zeros((m, n))
    rows = solver.dyn_row
    for k in range(HORIZON):
        jac_d[np.ix_(rows[k], solver.u_index[k])] = -B[k]
        jac_d[np.ix_(rows[k], solver.x_index[k + 1])] = np.eye(rows.shape[1])
        if k >= 1:
            jac_d[np.ix_(rows[k], solver.x_index[k])] = -A[k]
    u = z[solver.u_index]
    inequalities = []  # (gradient, value, multiplier)
    for k in range(HORIZON):
        for col in range(u.shape[1]):
            e = np.zeros(n)
            e[solver.u_index[k, col]] = 1.0
            inequalities.append((e, u[k, col] - solver.bounds_low[col], y_lo[k, col]))
            inequalities.append((-e, solver.bounds_high[col] - u[k, col], y_hi[k, col]))
    for k in range(1, HORIZON + 1):
        for p in range(len(layout.pairs)):
            e = np.zeros(n)
            e[solver.s_index[k, p]] = 1.0
            inequalities.append((e, z[solver.s_index[k, p]], y_s[k, p]))
            grad_c = e.copy()
            grad_c[solver.x_index[k]] += J[k, p]
            inequalities.append((grad_c, sep[k, p], y_c[k, p]))
    rhs_primal = -gradient
    for grad_h, value, multiplier in inequalities:
        hessian += (multiplier / value) * np.outer(grad_h, grad_h)
        rhs_primal += mu * grad_h / value
    kkt = np.block([[hessian, jac_d.T], [jac_d, np.zeros((m, m))]])
    residual = np.empty(m)
    residual[rows] = defects  # reference row order
    solution = np.linalg.solve(kkt, np.concatenate((rhs_primal, -residual)))
    dz, lam_new = solution[:n], solution[n:][rows]  # multipliers back in stage layout (H, 3N)
    dy = [mu / value - multiplier - (multiplier / value) * grad_h @ dz for grad_h, value, multiplier in inequalities]
    return dz, lam_new, np.array(dy), hessian, jac_d


def _near_solution_point(seed):
    """A solved 3-agent game, its point perturbed a little, with its multipliers (positive definite region)."""
    scenario = make_swap_scenario("swap-sym")
    goals = scenario.goal_positions[:3]
    model = GamePredictionModel(GameConfig(solver="newton"), goals, HORIZON, DT)
    state = scenario.initial_states(seed)[:3].copy()
    state[:, :2] = goals[::-1] + np.array([[0.3, -4.0], [4.0, 0.2], [-0.2, 4.0]])
    solution = model.solve(state)
    assert solution.status == "ok"
    return model, state, solution


@pytest.mark.parametrize("delta", [0.0, 0.5])
def test_the_riccati_step_equals_a_dense_solve_of_the_whole_newton_system(delta):
    model, state, solution = _near_solution_point(0)
    solver, layout = model._solvers, model.layout
    rng = np.random.default_rng(1)
    z = solution.primal.copy()
    z[solver.x_index[1:]] += rng.normal(scale=0.05, size=solver.x_index[1:].shape)
    z[solver.s_index[1:]] = np.maximum(z[solver.s_index[1:]], 0.0) + 0.05
    parameters = np.concatenate((state.ravel(), model.goals.ravel()))
    num_pairs = len(layout.pairs)
    lam = solution.constraint_multipliers[solver.dyn_row] + rng.normal(scale=0.1, size=solver.dyn_row.shape)
    y_lo = rng.uniform(0.01, 1.0, solver.u_index.shape)
    y_hi = rng.uniform(0.01, 1.0, solver.u_index.shape)
    y_s, y_c = np.ones((HORIZON + 1, num_pairs)), np.ones((HORIZON + 1, num_pairs))
    y_s[1:] = rng.uniform(0.01, 1.0, (HORIZON, num_pairs))
    y_c[1:] = rng.uniform(0.01, 1.0, (HORIZON, num_pairs))
    lam_g = np.zeros(layout.num_constraints)
    lam_g[solver.dyn_row] = lam
    lam_g[solver.sep_row[1:]] = -y_c[1:]
    _, out = _evaluate(solver, z, parameters, lam_g)
    X, U, Sl, _ = _stage(solver, z, parameters)
    mu = 1e-2
    nx, nu = 3 * layout.num_agents, 2 * layout.num_agents
    steps = (
        np.zeros((HORIZON + 1, nx)),
        np.zeros((HORIZON, nu)),
        np.zeros((HORIZON + 1, num_pairs)),
        np.zeros((HORIZON, nx)),
        np.zeros((HORIZON, nu)),
        np.zeros((HORIZON, nu)),
        np.zeros((HORIZON + 1, num_pairs)),
        np.zeros((HORIZON + 1, num_pairs)),
    )
    ok = game_newton._newton_step(
        tuple(out[5:13]), tuple(out[:3]), tuple(out[3:5]), solver.pair_i, solver.pair_j, U, Sl,
        solver.bounds_low, solver.bounds_high, (lam, y_lo, y_hi, y_s, y_c), mu, delta, steps,
    )  # fmt: skip
    dz_ref, lam_ref, dy_ref, hessian, jac_d = _dense_newton(
        solver, z, parameters, out, (lam, y_lo, y_hi, y_s, y_c), mu, delta
    )
    # inertia: positive definite on the null space of J_D exactly when the Riccati recursion succeeds
    null = np.linalg.svd(jac_d)[2][jac_d.shape[0] :].T
    reduced_min = np.min(np.linalg.eigvalsh(null.T @ hessian @ null))
    assert ok == (reduced_min > 0.0), reduced_min
    assert ok, f"this point is chosen near a solution, where the reduced Hessian is positive definite ({reduced_min})"
    dX, dU, dS, lam_new, dy_lo, dy_hi, dy_s, dy_c = steps
    dz = np.zeros(layout.num_variables)
    dz[solver.x_index[1:]] = dX[1:]
    dz[solver.u_index] = dU
    dz[solver.s_index[1:]] = dS[1:]
    scale = np.max(np.abs(dz_ref))
    np.testing.assert_allclose(dz, dz_ref, atol=1e-8 * scale)
    np.testing.assert_allclose(lam_new, lam_ref, atol=1e-7 * np.max(np.abs(lam_ref)))
    dy = []  # the dense oracle's order: per step, per control (lo, hi); then per step, per pair (s, c)
    for k in range(HORIZON):
        for col in range(nu):
            dy += [dy_lo[k, col], dy_hi[k, col]]
    for k in range(1, HORIZON + 1):
        for p in range(num_pairs):
            dy += [dy_s[k, p], dy_c[k, p]]
    np.testing.assert_allclose(dy, dy_ref, atol=1e-7 * np.max(np.abs(dy_ref)))


def test_the_riccati_recursion_reports_an_indefinite_reduced_hessian():
    """A large negative curvature on one state: the recursion must fail at delta = 0 and succeed with enough delta."""
    model, state, solution = _near_solution_point(1)
    solver, layout = model._solvers, model.layout
    parameters = np.concatenate((state.ravel(), model.goals.ravel()))
    num_pairs = len(layout.pairs)
    lam_g = solution.constraint_multipliers.copy()
    _, out = _evaluate(solver, solution.primal, parameters, lam_g)
    Q = out[5]
    Q[3, 0, 0] -= 1e3  # x of agent 0 at step 3
    U, Sl = _stage(solver, solution.primal, parameters)[1:3]
    y = (
        lam_g[solver.dyn_row],
        np.full(solver.u_index.shape, 1e-3),
        np.full(solver.u_index.shape, 1e-3),
        np.full((HORIZON + 1, num_pairs), 1e-3),
        np.full((HORIZON + 1, num_pairs), 1e-3),
    )
    nx, nu = 3 * layout.num_agents, 2 * layout.num_agents
    steps = tuple(np.zeros(shape) for shape in [(HORIZON + 1, nx), (HORIZON, nu), (HORIZON + 1, num_pairs),
                                                (HORIZON, nx), (HORIZON, nu), (HORIZON, nu),
                                                (HORIZON + 1, num_pairs), (HORIZON + 1, num_pairs)])  # fmt: skip
    Sl = np.maximum(Sl, 1e-3)
    results = [
        game_newton._newton_step(
            tuple(out[5:13]),
            tuple(out[:3]),
            tuple(out[3:5]),
            solver.pair_i,
            solver.pair_j,
            U,
            Sl,
            solver.bounds_low,
            solver.bounds_high,
            y,
            1e-3,
            delta,
            steps,
        )  # fmt: skip
        for delta in (0.0, 2e3)
    ]
    assert results == [False, True]


def test_warm_solves_match_the_reference_on_a_short_closed_loop():
    """Both solvers along the same states (the reference's own equilibria as the next states)."""
    scenario = make_swap_scenario("swap-unsym")
    models = {
        solver: GamePredictionModel(GameConfig(solver=solver), scenario.goal_positions, 20, DT)
        for solver in ("ipopt", "newton")
    }
    state = scenario.initial_states(4)
    for _ in range(6):
        solutions = {solver: model.solve(state) for solver, model in models.items()}
        assert all(solution.status == "ok" for solution in solutions.values())
        np.testing.assert_allclose(solutions["newton"].states, solutions["ipopt"].states, atol=1e-4)
        state = solutions["ipopt"].states[:, 1]


def test_bounds_without_an_interior_are_rejected():
    layout = VariableLayout(2, HORIZON, ((0, 1),))
    with pytest.raises(ValueError, match="bounds: the newton game solver needs low < high"):
        game_newton.build_newton_solvers(GameConfig(), layout, DT, ControlBounds(low=(0.0, 0.0), high=(1.0, 0.0)))


def _sequential_sum(values):
    """The oracle of the loop helpers: a sum in C order from 0.0 (numba's ``np.sum``), in Python."""
    total = 0.0
    for value in np.ravel(values):
        total += float(value)
    return total


@pytest.mark.parametrize("first", [0, 1])
def test_the_interior_points_loops_equal_the_array_expressions_they_replace_to_the_bit(first):
    rng = np.random.default_rng(first)
    a, b, c = rng.normal(size=(3, 7, 5))
    h = rng.uniform(0.1, 2.0, size=(7, 5))
    assert game_newton._sum_of_products(a, b, first) == _sequential_sum(a[first:] * b[first:])
    assert game_newton._sum_of_ratios(a, h, first) == _sequential_sum(a[first:] / h[first:])
    assert game_newton._sum_of_weighted_squares(c, h, a, first) == _sequential_sum(
        c[first:] / h[first:] * a[first:] ** 2
    )
    assert game_newton._sum_of_abs(a[first:].copy()) == _sequential_sum(np.abs(a[first:]))
    out = b.copy()
    game_newton._scaled_step(out, a, 0.37, c, first)
    np.testing.assert_array_equal(out[first:], a[first:] + 0.37 * c[first:])
    np.testing.assert_array_equal(out[:first], b[:first])  # rows before first untouched
    out = b.copy()
    game_newton._copy_rows(out, a, first)
    np.testing.assert_array_equal(out, np.concatenate([b[:first], a[first:]]))
    for sign in (1.0, -1.0):  # the largest alpha <= 1 keeping values + alpha sign step >= (1 - tau) values
        alpha = game_newton._step_to_boundary(h, c, 0.99, sign)
        shrinking = sign * c < 0.0
        expected = min(1.0, np.min(-0.99 * h[shrinking] / (sign * c[shrinking])))
        assert alpha == expected

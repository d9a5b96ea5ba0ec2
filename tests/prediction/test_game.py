"""The game-theoretic prediction model.

Oracles: every player's KKT conditions re-derived here, independently of the module (own cost
formulas, own constraint functions, derivatives by ``casadi.jacobian``), at the returned
primal/dual point; a separately solved single-agent optimum (single shooting, written here) for
players that do not interact; the square's rotational symmetry; the shifted-warm-start definition.
"""

import math

import casadi as ca
import numpy as np
import pytest

from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.prediction.game import (
    GAME_SOLVERS,
    GameConfig,
    GamePredictionModel,
    VariableLayout,
    shift_constraints,
    shift_variables,
)

HORIZON, DT = 20, 0.2
V_MAX, OMEGA_MAX = 1.6, 1.3


def _step(x, u):
    return ca.vertcat(x[0] + u[0] * ca.cos(x[2]) * DT, x[1] + u[0] * ca.sin(x[2]) * DT, x[2] + u[1] * DT)


def _player_cost(config, xs, us, goal):
    """Player's own cost, written out from the formula in the module docstring."""
    cost = 0
    for k in range(1, HORIZON + 1):
        cost += config.goal_weight * ca.sqrt(ca.sumsqr(xs[k][:2] - goal) + 0.1**2)
    for k in range(HORIZON):
        cost += config.speed_weight * us[k][0] ** 2 + config.turn_rate_weight * us[k][1] ** 2
    for k in range(1, HORIZON):
        dv, dw = (us[k][0] - us[k - 1][0]) / DT, (us[k][1] - us[k - 1][1]) / DT
        cost += config.acceleration_weight * dv**2 + config.turn_acceleration_weight * dw**2
    return cost


def _shared_cost(config, xs_i, xs_j, slack, rotation_reward):
    cost = config.slack_penalty * ca.sum1(slack)
    for k in range(HORIZON):
        a, b = xs_j[k][:2] - xs_i[k][:2], xs_j[k + 1][:2] - xs_i[k + 1][:2]
        sine = (a[0] * b[1] - a[1] * b[0]) / ca.sqrt((ca.sumsqr(a) + 1e-6) * (ca.sumsqr(b) + 1e-6))
        cost -= rotation_reward * ca.exp(-ca.sumsqr(a) / (2 * config.rotation_range_m**2)) * sine
    return cost


def kkt_residuals(model, joint_state, solution, rotation_reward=None):
    """Every player's stationarity residual and the joint primal/dual feasibility, from scratch.

    Uses only the documented variable/constraint layout and the returned primal and multipliers.
    """
    config, layout = model.config, model.layout
    rotation_reward = config.rotation_reward if rotation_reward is None else rotation_reward
    n = layout.num_agents
    z = ca.SX.sym("z", layout.num_variables)
    xs, us = [], []
    for i in range(n):
        block = z[layout.agent_slice(i)]
        xs.append([ca.DM(joint_state[i])] + [block[3 * k : 3 * k + 3] for k in range(HORIZON)])
        us.append([block[3 * HORIZON + 2 * k : 3 * HORIZON + 2 * k + 2] for k in range(HORIZON)])
    slacks = [z[layout.pair_slack_slice(p)] for p in range(len(layout.pairs))]
    rows = [xs[i][k + 1] - _step(xs[i][k], us[i][k]) for i in range(n) for k in range(HORIZON)]
    rows += [
        ca.sumsqr(xs[i][k + 1][:2] - xs[j][k + 1][:2]) + slacks[p][k]
        for p, (i, j) in enumerate(layout.pairs)
        for k in range(HORIZON)
    ]
    g = ca.vertcat(*rows)
    lam_g, lam_x, primal = solution.constraint_multipliers, solution.bound_multipliers, solution.primal
    stationarity = []
    for i in range(n):
        cost = _player_cost(config, xs[i], us[i], ca.DM(model.goals[i]))
        owned = list(range(*layout.agent_slice(i).indices(layout.num_variables)))
        for p, pair in enumerate(layout.pairs):
            if i in pair:
                cost += _shared_cost(config, xs[pair[0]], xs[pair[1]], slacks[p], rotation_reward)
                owned += list(range(*layout.pair_slack_slice(p).indices(layout.num_variables)))
        lagrangian = cost + ca.dot(ca.DM(lam_g), g) + ca.dot(ca.DM(lam_x), z)
        gradient = np.asarray(ca.Function("grad", [z], [ca.jacobian(lagrangian, z)])(primal)).ravel()
        stationarity.append(np.max(np.abs(gradient[owned])))
    g_value = np.asarray(ca.Function("g", [z], [g])(primal)).ravel()
    dynamics = g_value[: n * 3 * HORIZON]
    separation = g_value[n * 3 * HORIZON :] - config.separation_m**2
    sep_multipliers = lam_g[n * 3 * HORIZON :]
    # Bound multipliers (CasADi: lam_x < 0 at a lower bound, > 0 at an upper one). Without these
    # checks a made-up lam_x = -gradient would make every stationarity residual zero.
    low, high = np.asarray(model._solvers.lower_x), np.asarray(model._solvers.upper_x)
    at_low, at_high = np.minimum(lam_x, 0.0), np.maximum(lam_x, 0.0)
    finite_low, finite_high = np.isfinite(low), np.isfinite(high)
    bound_gaps = np.concatenate(
        [at_low[finite_low] * (primal - low)[finite_low], at_high[finite_high] * (high - primal)[finite_high]]
    )
    on_missing_bound = np.concatenate([at_low[~finite_low], at_high[~finite_high], [0.0]])
    return {
        "bound_complementarity": np.max(np.abs(bound_gaps)),
        "bound_multiplier_without_bound": np.max(np.abs(on_missing_bound)),
        "stationarity": np.array(stationarity),
        "dynamics": np.max(np.abs(dynamics)),
        "separation_violation": max(0.0, -np.min(separation)),
        "dual_sign": max(0.0, np.max(sep_multipliers)),  # lower-bounded rows need lam <= 0
        "complementarity": np.max(np.abs(sep_multipliers * separation)),
        "slack_negative": max(0.0, -np.min(primal[layout.slack_slice])),
    }


@pytest.fixture(scope="module")
def swap_sym_model():
    scenario = make_swap_scenario("swap-sym")
    return scenario, GamePredictionModel(GameConfig(), scenario.goal_positions, HORIZON, DT)


@pytest.mark.parametrize("solver", GAME_SOLVERS)
@pytest.mark.parametrize("name", ["swap-sym", "double-cross"])
def test_every_player_is_at_a_kkt_point_and_the_separation_holds(name, solver):
    scenario = make_swap_scenario(name)
    model = GamePredictionModel(GameConfig(solver=solver), scenario.goal_positions, HORIZON, DT)
    state = scenario.initial_states(1)
    solution = model.solve(state)
    assert solution.status == "ok"
    residuals = kkt_residuals(model, state, solution)
    assert np.all(residuals["stationarity"] < 1e-5), residuals
    assert residuals["dynamics"] < 1e-8
    assert residuals["separation_violation"] < 1e-6
    assert residuals["dual_sign"] < 1e-8 and residuals["complementarity"] < 1e-5
    assert residuals["slack_negative"] < 1e-8
    assert residuals["bound_complementarity"] < 1e-5 and residuals["bound_multiplier_without_bound"] < 1e-12
    # The collision constraints are met without slack: every pair keeps the separation.
    for i, j in solution.pairs:
        gaps = np.linalg.norm(solution.means[i] - solution.means[j], axis=-1)
        assert np.min(gaps) >= GameConfig().separation_m - 1e-6
    # The controls respect the box (up to the interior point's bound relaxation).
    assert np.all(solution.controls[..., 0] >= -1e-7) and np.all(solution.controls[..., 0] <= V_MAX + 1e-7)
    assert np.all(np.abs(solution.controls[..., 1]) <= OMEGA_MAX + 1e-7)


def test_the_kkt_check_fails_for_a_wrong_cost_or_a_moved_point(swap_sym_model):
    scenario, model = swap_sym_model
    model.reset()
    state = scenario.nominal_states()
    solution = model.solve(state)
    assert np.all(kkt_residuals(model, state, solution)["stationarity"] < 1e-5)
    # Without the rotation reward in the players' costs, the point is not stationary for them.
    assert np.max(kkt_residuals(model, state, solution, rotation_reward=0.0)["stationarity"]) > 1e-2
    moved_primal = solution.primal.copy()
    moved_primal[model.layout.agent_slice(0)][3 * HORIZON] += 0.05  # agent 0's first speed
    moved = type(solution)(**{**solution.__dict__, "primal": moved_primal})
    assert kkt_residuals(model, state, moved)["stationarity"][0] > 1e-3


def _own_optimum(config, start, goal):
    """A lone agent's optimum by single shooting (a different formulation from the game's)."""
    opti = ca.Opti()
    u = opti.variable(2, HORIZON)
    xs = [ca.DM(start)]
    for k in range(HORIZON):
        xs.append(_step(xs[-1], u[:, k]))
    opti.minimize(_player_cost(config, xs, [u[:, k] for k in range(HORIZON)], ca.DM(goal)))
    opti.subject_to(opti.bounded(0.0, u[0, :], V_MAX))
    opti.subject_to(opti.bounded(-OMEGA_MAX, u[1, :], OMEGA_MAX))
    opti.set_initial(u[0, :], 1.0)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-10})
    result = opti.solve()
    return np.asarray(ca.Function("x", [u], [ca.horzcat(*xs)])(result.value(u))).T


def test_players_that_never_meet_play_their_own_optimum():
    config = GameConfig(tolerance=1e-10)
    starts = np.array([[0.0, 0.0, 0.3], [200.0, 100.0, 2.0]])
    goals = np.array([[8.0, 2.0], [190.0, 104.0]])
    model = GamePredictionModel(config, goals, HORIZON, DT)
    solution = model.solve(starts)
    assert solution.status == "ok"
    for agent in range(2):
        np.testing.assert_allclose(solution.states[agent], _own_optimum(config, starts[agent], goals[agent]), atol=1e-5)


def test_the_symmetric_swap_is_broken_counter_clockwise_and_stays_symmetric(swap_sym_model):
    scenario, model = swap_sym_model
    model.reset()
    # The exactly symmetric state 4 m from the centre, everyone heading for the centre: the head-on
    # meeting is inside the horizon, and only the documented tie-break can choose a side.
    centre = np.array([7.5, 7.5])
    state = scenario.nominal_states()
    state[:, :2] = centre + 4.0 * (scenario.start_positions - centre) / np.linalg.norm(
        scenario.start_positions - centre, axis=1, keepdims=True
    )
    solution = model.solve(state)
    assert solution.status == "ok"
    quarter = np.array([[0.0, -1.0], [1.0, 0.0]])  # +90 degrees: agent k's corner to agent k+1's
    for agent in range(4):
        rotated = (solution.means[agent] - centre) @ quarter.T + centre
        np.testing.assert_allclose(rotated, solution.means[(agent + 1) % 4], atol=1e-5)
    for agent in range(4):
        # Every agent swerves right of its straight line to the goal...
        direction = (scenario.goal_positions[agent] - state[agent, :2]) / 8.0
        offsets = solution.means[agent] - state[agent, :2]
        lateral = direction[0] * offsets[:, 1] - direction[1] * offsets[:, 0]  # > 0: left of the line
        assert np.min(lateral) < -0.3 and np.max(lateral) < 1e-6
    for i, j in solution.pairs:
        # ...so every pair's relative vector turns counter-clockwise.
        relative = solution.states[j, :, :2] - solution.states[i, :, :2]
        a, b = relative[:-1], relative[1:]
        turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))
        assert np.sum(turn) > 0.1


@pytest.mark.parametrize("solver", GAME_SOLVERS)
def test_same_state_gives_the_same_bits(swap_sym_model, solver):
    scenario, model = swap_sym_model
    if solver != model.config.solver:
        model = GamePredictionModel(GameConfig(solver=solver), scenario.goal_positions, HORIZON, DT)
    state = scenario.initial_states(5)
    model.reset()
    first = model.solve(state)
    model.reset()
    second = model.solve(state)
    np.testing.assert_array_equal(first.states, second.states)


def test_warm_start_is_the_shifted_previous_solution_and_saves_iterations(swap_sym_model):
    scenario, model = swap_sym_model
    model.reset()
    cold = model.solve(scenario.initial_states(2))
    guess = model._initial_guess(cold.states[:, 1])
    layout = model.layout
    for agent in range(4):
        controls = guess[layout.agent_slice(agent)][3 * HORIZON :].reshape(HORIZON, 2)
        np.testing.assert_array_equal(controls[:-1], cold.controls[agent, 1:])
        np.testing.assert_array_equal(controls[-1], cold.controls[agent, -1])
    warm = model.solve(cold.states[:, 1])
    assert warm.status == "ok" and warm.iterations < cold.iterations
    # The primal-dual warm start reaches a KKT point too.
    residuals = kkt_residuals(model, cold.states[:, 1], warm)
    assert np.all(residuals["stationarity"] < 1e-5) and residuals["separation_violation"] < 1e-6
    assert residuals["bound_complementarity"] < 1e-5 and residuals["bound_multiplier_without_bound"] < 1e-12


def test_shifting_drops_the_first_step_of_every_block_and_repeats_the_last():
    layout = VariableLayout(num_agents=2, horizon_steps=3, pairs=((0, 1),))
    values = np.arange(layout.num_variables, dtype=float)
    shifted = shift_variables(values, layout)
    for block, width in (
        (slice(0, 9), 3),
        (slice(9, 15), 2),
        (slice(15, 24), 3),
        (slice(24, 30), 2),
        (slice(30, 33), 1),
    ):
        before, after = values[block].reshape(-1, width), shifted[block].reshape(-1, width)
        np.testing.assert_array_equal(after[:-1], before[1:])
        np.testing.assert_array_equal(after[-1], before[-1])
    rows = np.arange(layout.num_constraints, dtype=float)
    shifted_rows = shift_constraints(rows, layout)
    for block, width in ((slice(0, 9), 3), (slice(9, 18), 3), (slice(18, 21), 1)):
        before, after = rows[block].reshape(-1, width), shifted_rows[block].reshape(-1, width)
        np.testing.assert_array_equal(after[:-1], before[1:])
        np.testing.assert_array_equal(after[-1], before[-1])


@pytest.mark.parametrize("solver", GAME_SOLVERS)
def test_a_failed_solve_returns_the_shifted_previous_solution_and_says_so(solver):
    scenario = make_swap_scenario("swap-sym")
    good = GamePredictionModel(GameConfig(solver=solver), scenario.goal_positions, HORIZON, DT)
    previous = good.solve(scenario.initial_states(0))
    capped = GamePredictionModel(
        GameConfig(max_iterations=1, cold_start_restarts=0, solver=solver), scenario.goal_positions, HORIZON, DT
    )
    first = capped.solve(scenario.initial_states(0))
    assert first.status.startswith("solver failed") and "straight-line guess" in first.status
    capped._previous = previous
    fallback = capped.solve(previous.states[:, 1])
    assert "shifted previous solution" in fallback.status
    np.testing.assert_array_equal(fallback.controls[:, :-1], previous.controls[:, 1:])


def test_predictions_are_gaussians_around_the_equilibrium(swap_sym_model):
    scenario, model = swap_sym_model
    model.reset()
    solution = model.solve(scenario.initial_states(0))
    prediction = solution.prediction_of(2)
    np.testing.assert_array_equal(prediction.means[:, 0], solution.states[2, 1:, :2])
    np.testing.assert_allclose(prediction.covariances[:, 0], np.broadcast_to(0.2**2 * np.eye(2), (HORIZON, 2, 2)))
    assert prediction.horizon_steps == HORIZON and prediction.num_modes == 1


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="goals: expected shape"):
        GamePredictionModel(GameConfig(), np.zeros((1, 2)))
    model = GamePredictionModel(GameConfig(), np.array([[5.0, 0.0], [0.0, 0.0]]), 5, DT)
    with pytest.raises(ValueError, match="joint_state: expected shape"):
        model.solve(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="separation_m"):
        GameConfig(separation_m=0.0)
    with pytest.raises(ValueError, match="cold_start_restarts"):
        GameConfig(cold_start_restarts=-1)
    assert math.isfinite(GameConfig().slack_penalty)


@pytest.mark.parametrize("solver", GAME_SOLVERS)
def test_models_in_two_threads_give_the_serial_results(solver):
    """A Dask worker may run episodes in several threads: each must get its own compiled solver."""
    import threading

    scenario = make_swap_scenario("swap-sym")

    def series(seed, out=None):
        model = GamePredictionModel(GameConfig(solver=solver), scenario.goal_positions, 20, 0.2)
        states, trajectory = scenario.initial_states(seed), []
        for _ in range(5):
            result = model.solve(states)
            trajectory.append((result.status, result.states.copy()))
            states = result.states[:, 1]
        if out is not None:
            out[seed] = trajectory
        return trajectory

    serial = {seed: series(seed) for seed in (0, 7)}
    threaded: dict = {}
    workers = [threading.Thread(target=series, args=(seed, threaded)) for seed in (0, 7)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    for seed in (0, 7):
        for (status, states), (status_t, states_t) in zip(serial[seed], threaded[seed]):
            assert status == status_t
            np.testing.assert_array_equal(states, states_t)


def test_every_solver_returns_the_reference_equilibrium_and_the_same_prediction():
    """fatrop (stage-wise formulation), the Riccati interior point and the IPOPT reference reach the same local solution."""
    scenario = make_swap_scenario("swap-unsym")
    state = scenario.initial_states(3)
    solutions = {}
    for solver in GAME_SOLVERS:
        model = GamePredictionModel(GameConfig(solver=solver), scenario.goal_positions, HORIZON, DT)
        solutions[solver] = model.solve(state)
        assert solutions[solver].status == "ok"
        # and from a warm start one step later
        warm = model.solve(solutions[solver].states[:, 1])
        assert warm.status == "ok"
        residuals = kkt_residuals(model, solutions[solver].states[:, 1], warm)
        assert np.all(residuals["stationarity"] < 1e-5) and residuals["separation_violation"] < 1e-6
    reference = solutions["ipopt"]
    for solver in GAME_SOLVERS[1:]:
        other = solutions[solver]
        np.testing.assert_allclose(other.states, reference.states, atol=1e-3)
        np.testing.assert_allclose(other.controls, reference.controls, atol=1e-3)
        np.testing.assert_allclose(
            other.constraint_multipliers,
            reference.constraint_multipliers,
            atol=1e-2 * np.max(np.abs(reference.constraint_multipliers)),
        )


def test_the_stagewise_layout_is_a_permutation_plus_the_previous_controls():
    from pa_compare.prediction.game_stagewise import stagewise_layout

    layout = VariableLayout(num_agents=3, horizon_steps=4, pairs=((0, 1), (0, 2), (1, 2)))
    stages = stagewise_layout(layout)
    used = np.concatenate((stages.reference_of_stagewise, stages.previous_controls.ravel()))
    np.testing.assert_array_equal(np.sort(used), np.arange(stages.num_variables))
    assert stages.nx == (0, 15, 15, 15, 9) and stages.nu == (9, 9, 9, 9, 0) and stages.ng == (3, 3, 3, 3, 0)
    assert sum(stages.nx) + sum(stages.nu) == stages.num_variables
    assert stages.num_constraints == sum(stages.nx) + sum(stages.ng)


def test_an_unknown_solver_lists_the_valid_ones():
    with pytest.raises(ValueError, match="solver: unknown game solver 'mumps'; valid: ipopt, fatrop, newton"):
        GameConfig(solver="mumps")

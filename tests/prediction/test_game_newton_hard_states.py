"""Newton on closed-loop states where it used to fall back: continued past the cap, to a KKT point.

The two states of ``newton_hard_states.npz`` were captured from swap-sym, lambda = 0, seed 7,
with ``[game] solver = "newton"`` before the continuation existed: a warm solve that hit the
60-iteration cap, then the cold solve after that fallback, which hit it again (IPOPT converges from
both starts, in 23 and 29 iterations). Oracles: the independent KKT check of ``test_game.py``; IPOPT
from the same start (the same equilibrium); the iterates of one uninterrupted run (a converged solve is
bit for bit the same whatever the continuation budget).
"""

from pathlib import Path

import numpy as np
import pytest

from pa_compare.families.swapping.scenario import make_swap_scenario
from pa_compare.prediction.game import GameConfig, GamePredictionModel, GameSolution, continued_solver
from tests.prediction.test_game import kkt_residuals

DATA = Path(__file__).parent / "newton_hard_states.npz"
HORIZON, DT = 20, 0.2


def _captured(tag):
    """``(joint_state (4, 3), previous GameSolution)`` of one captured solve."""
    with np.load(DATA) as data:
        fields = {key[len(tag) + 1 :]: data[key] for key in data.files if key.startswith(tag + "_")}
    scenario = make_swap_scenario("swap-sym")
    model = GamePredictionModel(GameConfig(solver="newton"), scenario.goal_positions, HORIZON, DT)
    previous = GameSolution(
        states=fields["previous_states"],
        controls=fields["previous_controls"],
        slacks=fields["previous_slacks"],
        pairs=model.layout.pairs,
        prediction_std_m=model.config.prediction_std_m,
        status=str(fields["previous_status"]),
        iterations=0,
        solve_time_s=0.0,
        primal=fields.get("previous_primal"),
        constraint_multipliers=fields.get("previous_constraint_multipliers"),
        bound_multipliers=fields.get("previous_bound_multipliers"),
    )
    return fields["joint_state"], previous


def _solve(config, joint_state, previous):
    scenario = make_swap_scenario("swap-sym")
    model = GamePredictionModel(config, scenario.goal_positions, HORIZON, DT)
    model._previous = previous
    return model, model.solve(joint_state)


@pytest.mark.parametrize("tag", ["warm", "after_fallback"])
def test_a_state_newton_fell_back_on_now_converges_to_ipopts_kkt_point(tag):
    joint_state, previous = _captured(tag)
    assert (previous.primal is not None) == (tag == "warm")
    # the old behaviour (no continuation: cold_start_restarts = 0 gives no extra budget) falls back
    _, capped = _solve(GameConfig(solver="newton", cold_start_restarts=0), joint_state, previous)
    assert capped.status.startswith("solver failed (Maximum_Iterations_Exceeded)")
    model, solution = _solve(GameConfig(solver="newton"), joint_state, previous)
    assert solution.status == "ok" and 60 < solution.iterations <= 300
    residuals = kkt_residuals(model, joint_state, solution)
    assert np.all(residuals["stationarity"] < 1e-5), residuals
    assert residuals["dynamics"] < 1e-8 and residuals["separation_violation"] < 1e-6
    assert residuals["dual_sign"] < 1e-8 and residuals["complementarity"] < 1e-5
    assert residuals["slack_negative"] < 1e-8 and residuals["bound_complementarity"] < 1e-5
    _, reference = _solve(GameConfig(solver="ipopt"), joint_state, previous)
    assert reference.status == "ok"
    np.testing.assert_allclose(solution.states, reference.states, atol=1e-4)


def test_the_continuation_leaves_a_solve_within_the_cap_bit_for_bit_and_is_reported():
    scenario = make_swap_scenario("swap-sym")
    config = GameConfig(solver="newton")
    model = GamePredictionModel(config, scenario.goal_positions, HORIZON, DT)
    first = model.solve(scenario.initial_states(0))
    assert not continued_solver(config, None)  # an episode's first solve keeps the restart loop
    assert continued_solver(config, first) and not continued_solver(GameConfig(solver="ipopt"), first)
    state = first.states[:, 1]
    guess = model._initial_guess(state)
    parameters = np.concatenate((state.ravel(), model.goals.ravel()))
    plain = model._solvers.solve(guess, parameters, first)
    continued = model._solvers.solve(guess, parameters, first, continuations=4)
    assert plain.success and plain.iterations < config.max_iterations
    assert continued.iterations == plain.iterations
    for name in ("primal", "constraint_multipliers", "bound_multipliers"):
        np.testing.assert_array_equal(getattr(continued, name), getattr(plain, name))
    # a capped run that is continued is the uninterrupted run with the larger cap, iterate for iterate
    short = GamePredictionModel(GameConfig(solver="newton", max_iterations=1), scenario.goal_positions, HORIZON, DT)
    once = short._solvers.solve(guess, parameters, first, continuations=plain.iterations - 1)
    assert once.success and once.iterations == plain.iterations
    np.testing.assert_array_equal(once.primal, plain.primal)
    capped = short._solvers.solve(guess, parameters, first, continuations=0)
    assert capped.hit_iteration_cap and capped.iterations == 1
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="continuations"):
            model._solvers.solve(guess, parameters, first, continuations=bad)

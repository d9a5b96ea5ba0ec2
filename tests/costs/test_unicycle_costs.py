"""The unicycle cost evaluator (``evaluate_cost_terms``) against the paper's formula, written out by hand.

``evaluate_cost_terms`` is the oracle of the MPPI kernel, the CasADi expressions and the optimum
tests, so here it is checked itself: every declared term (``pa_compare.costs.terms.UNICYCLE_TERMS``)
is recomputed with explicit Python loops over steps, controls, obstacles and modes, on small
hand-made inputs, with no helper of ``pa_compare`` in the oracle (the Gaussian KL is the 2-D closed
form with the 2x2 inverse and determinant written out).

Step indexing, from the paper (eq. ``eq:cost``): ``J(tau_{0:K}) = sum_{k=0}^{K} J_k(x_k, u_k) +
gamma^k lambda KL(q(x_k) || p(x_k))`` with ``x_0 = x_init`` (problem ``ProblemFormulation``). So the
state reached after ``k`` controls carries ``gamma^k``: the first planned position ``p_1`` is weighted
``gamma^1``, and the prediction's row 0 (time ``t + dt``, ``pa_compare.core.types.Prediction``) is
compared with ``p_1``. The paper's ``k = 0`` terms (the goal distance and KL of the fixed ``x_0``) and
its ``u_K`` (no successor state) do not depend on the plan; the evaluator leaves them out, which
shifts the cost by a constant and moves no optimum (``tests/costs/test_terms.py`` and
``pa_compare.costs.terms`` state the sums ``k = 1..H`` and ``k = 0..H-1``).
"""

import math

import numpy as np
import pytest

from pa_compare.core.types import Obstacles, PlanningProblem, Prediction
from pa_compare.costs.terms import UNICYCLE_TERMS, with_only
from pa_compare.costs.unicycle import COST_TERMS, CostConfig, evaluate_cost_terms

# False-alarm rate of the Monte Carlo comparison: |error| > 5 standard errors has probability
# 5.7e-7 for a normal estimate (and the seeds are fixed, so the test repeats exactly).
MONTE_CARLO_STANDARD_ERRORS = 5.0


def only(term: str, **settings) -> CostConfig:
    """A cost with every declared weight but ``term``'s set to zero (the settings kept)."""
    return with_only(CostConfig(**settings), UNICYCLE_TERMS, term)


def hand_plan():
    """``(H + 1, 3)`` states and ``(H, 2)`` controls, H = 4 (not a rollout: the terms do not care)."""
    states = np.array(
        [
            [-7.0, 3.0, 0.1],  # x_0: far from everything, it must not count
            [0.0, 0.0, 0.2],
            [3.0, 4.0, -0.3],
            [6.0, 0.5, 1.0],
            [4.0, -2.0, 2.0],
        ]
    )
    controls = np.array([[1.5, -0.4], [0.0, 0.9], [-0.7, 0.0], [2.0, 1.1]])
    return states, controls


# --- hand-written oracles --------------------------------------------------------------------------


def det2(m) -> float:
    return m[0][0] * m[1][1] - m[0][1] * m[1][0]


def inv2(m) -> list[list[float]]:
    d = det2(m)
    return [[m[1][1] / d, -m[0][1] / d], [-m[1][0] / d, m[0][0] / d]]


def gaussian_kl_2d(mean_q, cov_q, mean_p, cov_p) -> float:
    """KL(N(mean_q, cov_q) || N(mean_p, cov_p)) = 0.5 [tr(S_p^-1 S_q) + dm^T S_p^-1 dm - 2 + ln(det S_p / det S_q)]."""
    precision = inv2(cov_p)
    trace = sum(precision[i][j] * cov_q[j][i] for i in range(2) for j in range(2))
    dm = [mean_q[0] - mean_p[0], mean_q[1] - mean_p[1]]
    quadratic = sum(dm[i] * precision[i][j] * dm[j] for i in range(2) for j in range(2))
    return 0.5 * (trace + quadratic - 2.0 + math.log(det2(cov_p) / det2(cov_q)))


def gaussian_log_density_2d(x, mean, cov) -> float:
    precision = inv2(cov)
    d = [x[0] - mean[0], x[1] - mean[1]]
    quadratic = sum(d[i] * precision[i][j] * d[j] for i in range(2) for j in range(2))
    return -0.5 * quadratic - 0.5 * math.log(det2(cov)) - math.log(2.0 * math.pi)


def hand_predictability(positions, prediction: Prediction, config: CostConfig, first_power: int = 1) -> float:
    """lambda * sum_{k=1..H} gamma^k KL(N(p_k, Sigma_q) || P_k), the mixture KL by ``config.kl_method``.

    ``first_power`` = 0 is the misreading ``gamma^(k-1)`` (the first planned step undiscounted).
    """
    cov_q = config.planned_covariance.tolist()
    total = 0.0
    for k in range(1, len(positions) + 1):  # p_1 .. p_H
        row = k - 1  # the prediction's row for step k (time t + k dt)
        kls = [
            gaussian_kl_2d(
                positions[k - 1], cov_q, prediction.means[row, g].tolist(), prediction.covariances[row, g].tolist()
            )
            for g in range(prediction.num_modes)
        ]
        weights = prediction.weights[row].tolist()
        if config.kl_method == "weighted":
            kl = sum(w * d for w, d in zip(weights, kls))
        elif config.kl_method == "variational":
            kl = -math.log(sum(w * math.exp(-d) for w, d in zip(weights, kls)))
        else:
            raise AssertionError(config.kl_method)
        total += config.discount ** (k - 1 + first_power) * kl
    return config.predictability_weight * total


def two_mode_prediction(horizon: int = 4) -> Prediction:
    """Two modes with anisotropic covariances, different per step, uneven weights."""
    weights, means, covariances = [], [], []
    for k in range(1, horizon + 1):
        weights.append([0.7 - 0.1 * k, 0.3 + 0.1 * k])
        means.append([[1.0 * k, 0.5 * k], [-0.5 * k, 2.0 - 0.3 * k]])
        covariances.append(
            [
                [[0.5 + 0.1 * k, 0.2], [0.2, 0.3 + 0.05 * k]],
                [[0.2 * k, -0.1], [-0.1, 0.4]],
            ]
        )
    return Prediction(np.array(weights), np.array(means), np.array(covariances))


def problem(states, **kwargs) -> PlanningProblem:
    return PlanningProblem(state=states[0], goal=np.array([5.0, 1.0]), **kwargs)


# --- goal ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("delta", [0.0, 1e-3, 0.5])
def test_goal_is_the_pseudo_huber_distance_summed_over_steps_1_to_h(delta):
    states, controls = hand_plan()
    goal = np.array([3.0, 4.0])  # p_2 sits exactly on the goal
    config = only("goal", goal_weight=0.7, goal_smoothing_m=delta)
    expected = 0.0
    for k in range(1, states.shape[0]):  # x_0 is not planned: it does not count
        dx, dy = states[k, 0] - goal[0], states[k, 1] - goal[1]
        expected += math.sqrt(dx * dx + dy * dy + delta * delta) - delta
    terms = evaluate_cost_terms(states, controls, PlanningProblem(states[0], goal), config)
    assert terms["goal"] == pytest.approx(0.7 * expected, rel=1e-13)
    assert sum(terms.values()) == pytest.approx(terms["goal"])
    # p_2 on the goal contributes exactly 0 (delta cancels), whatever delta.
    on_goal = evaluate_cost_terms(states[[0, 2]], controls[:1], PlanningProblem(states[0], goal), config)
    assert on_goal["goal"] == 0.0


def test_goal_smoothing_is_quadratic_near_the_goal_and_linear_far_away():
    delta = 0.5
    config = only("goal", goal_smoothing_m=delta)
    for distance in (1e-3, 100.0):
        states = np.array([[0.0, 0.0, 0.0], [distance, 0.0, 0.0]])
        cost = evaluate_cost_terms(states, np.zeros((1, 2)), PlanningProblem(states[0], np.zeros(2)), config)["goal"]
        assert cost == pytest.approx(math.sqrt(distance**2 + delta**2) - delta, rel=1e-12)
    near = evaluate_cost_terms(
        np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0]]),
        np.zeros((1, 2)),
        PlanningProblem(np.zeros(3), np.zeros(2)),
        config,
    )["goal"]
    assert near == pytest.approx(1e-6 / (2 * delta), rel=1e-5)  # d^2 / (2 delta) to first order


# --- control effort --------------------------------------------------------------------------------


def test_control_effort_uses_each_weight_on_its_own_channel_over_controls_0_to_h_minus_1():
    states, controls = hand_plan()
    config = only("control_effort", control_effort_weights=(0.3, 2.0))
    expected = 0.0
    for k in range(controls.shape[0]):  # u_0 .. u_{H-1}
        v, omega = controls[k]
        expected += 0.3 * v * v + 2.0 * omega * omega
    terms = evaluate_cost_terms(states, controls, problem(states), config)
    assert terms["control_effort"] == pytest.approx(expected, rel=1e-13)
    assert sum(terms.values()) == pytest.approx(expected)
    # The weights are per channel: swapping them changes the cost (sum v^2 != sum omega^2 here).
    swapped = evaluate_cost_terms(
        states, controls, problem(states), only("control_effort", control_effort_weights=(2.0, 0.3))
    )
    assert swapped["control_effort"] != pytest.approx(expected, rel=1e-3)
    speed_only = evaluate_cost_terms(
        states, controls, problem(states), only("control_effort", control_effort_weights=(1.0, 0.0))
    )
    assert speed_only["control_effort"] == pytest.approx(sum(v * v for v in controls[:, 0]), rel=1e-13)


# --- collision -------------------------------------------------------------------------------------


def obstacles_for_hand_plan() -> Obstacles:
    """Two discs per step, centres moving per step, plus an extra row past the horizon (ignored).

    Against ``hand_plan``: step 1 (p_1 = (0, 0)) has disc 0 at distance 5 = its radius (3-4-5: the
    hinge is exactly inactive) and disc 1 at distance 0.5 (active); step 2 (p_2 = (3, 4)) has disc 0 at
    0.6 (active) and disc 1 far; step 3 has both far; step 4 has disc 1 at 1.3 (active).
    """
    centres = np.array(
        [
            [[3.0, 4.0], [0.5, 0.0]],
            [[3.0, 3.4], [20.0, 20.0]],
            [[30.0, 0.0], [-30.0, 0.0]],
            [[40.0, 40.0], [4.0, -0.7]],
            [[4.0, -2.0], [4.0, -2.0]],  # step 5: beyond the plan, must not count
        ]
    )
    return Obstacles(centres, np.array([5.0, 2.0]))


def test_collision_is_the_squared_hinge_over_discs_and_steps_1_to_h():
    states, controls = hand_plan()
    obstacles = obstacles_for_hand_plan()
    config = only("collision", collision_weight=7.0)
    expected = 0.0
    active = 0
    for k in range(1, states.shape[0]):  # p_1 .. p_H, against the discs predicted for step k (row k - 1)
        for o in range(obstacles.radii.size):
            cx, cy = obstacles.centres[k - 1, o]
            distance = math.hypot(states[k, 0] - cx, states[k, 1] - cy)
            violation = max(0.0, obstacles.radii[o] - distance)
            active += violation > 0
            expected += violation**2
    assert active == 3  # disc 1 at step 1, disc 0 at step 2, disc 1 at step 4
    # By hand: (2 - 0.5)^2 + (5 - 0.6)^2 + (2 - 1.3)^2.
    assert expected == pytest.approx(1.5**2 + 4.4**2 + 0.7**2, rel=1e-12)
    terms = evaluate_cost_terms(states, controls, problem(states, obstacles=obstacles), config)
    assert terms["collision"] == pytest.approx(7.0 * expected, rel=1e-12)
    assert sum(terms.values()) == pytest.approx(terms["collision"])


def test_collision_hinge_is_zero_at_the_radius_and_quadratic_inside():
    config = only("collision", collision_weight=1.0)
    radius = 5.0
    for distance, expected in ((5.0, 0.0), (5.0 + 1e-9, 0.0), (4.0, 1.0), (2.0, 9.0), (0.0, 25.0)):
        # (3, 4) scaled: exact distances in floating point for the boundary case
        position = np.array([0.6, 0.8]) * distance
        states = np.array([[9.0, 9.0, 0.0], position.tolist() + [0.0]])
        obstacles = Obstacles(np.zeros((1, 1, 2)), np.array([radius]))
        cost = evaluate_cost_terms(states, np.zeros((1, 2)), problem(states, obstacles=obstacles), config)
        assert cost["collision"] == pytest.approx(expected, abs=1e-12), distance


def test_collision_pairs_step_k_with_the_discs_predicted_for_step_k():
    # One disc that sits on p_k at step k: zero clearance, a full hinge at every step. Paired with the
    # neighbouring step's centre instead, the hinge would be partly or wholly inactive.
    states, controls = hand_plan()
    centres = states[1:, None, :2].copy()
    obstacles = Obstacles(centres, np.array([1.0]))
    cost = evaluate_cost_terms(states, controls, problem(states, obstacles=obstacles), only("collision"))
    assert cost["collision"] == pytest.approx(100.0 * 4 * 1.0**2, rel=1e-12)


# --- predictability --------------------------------------------------------------------------------


def test_the_hand_written_gaussian_kl_is_right_in_one_dimension_per_axis():
    # Independent axes: the 2-D KL is the sum of two 1-D KLs, log(s_p/s_q) + (s_q^2 + dm^2)/(2 s_p^2) - 1/2.
    got = gaussian_kl_2d([0.3, -1.0], [[0.04, 0.0], [0.0, 0.25]], [1.0, 0.5], [[1.0, 0.0], [0.0, 4.0]])
    one_d = [
        math.log(sp / sq) + (sq**2 + dm**2) / (2 * sp**2) - 0.5 for sq, sp, dm in ((0.2, 1.0, 0.7), (0.5, 2.0, 1.5))
    ]
    assert got == pytest.approx(sum(one_d), rel=1e-13)


@pytest.mark.parametrize("discount", [0.6, 1.0])
@pytest.mark.parametrize("planned_covariance", [None, ((0.05, 0.01), (0.01, 0.02))])
def test_predictability_is_lambda_gamma_to_the_k_times_the_gaussian_kl_for_k_1_to_h(discount, planned_covariance):
    states, controls = hand_plan()
    horizon = controls.shape[0]
    rng = np.random.default_rng(0)
    means = rng.normal(size=(horizon + 2, 2))  # covers more steps than the plan: the rest is ignored
    covariances = np.array([[[0.3 + 0.1 * k, 0.05 * k], [0.05 * k, 0.2 + 0.2 * k]] for k in range(horizon + 2)])
    prediction = Prediction.gaussian(means, covariances)
    config = only(
        "predictability",
        predictability_weight=3.0,
        discount=discount,
        planned_position_std_m=0.2,
        planned_position_covariance=planned_covariance,
        kl_method="variational",
    )
    expected = hand_predictability(states[1:, :2].tolist(), prediction, config)
    terms = evaluate_cost_terms(states, controls, problem(states, ego_prediction=prediction), config)
    assert terms["predictability"] == pytest.approx(expected, rel=1e-12)
    assert sum(terms.values()) == pytest.approx(expected)
    weighted = evaluate_cost_terms(
        states,
        controls,
        problem(states, ego_prediction=prediction),
        CostConfig(**{**config.__dict__, "kl_method": "weighted"}),
    )
    assert weighted["predictability"] == pytest.approx(expected, rel=1e-12)  # one mode: every surrogate is exact


def test_the_discount_starts_at_gamma_to_the_1_on_the_first_planned_step():
    # The KL is zero at every step but the first (q = p there), so the term is lambda gamma^1 KL_1:
    # the reading gamma^(k-1) would give lambda KL_1, a factor 1/gamma more.
    states, controls = hand_plan()
    sigma_q = 0.1**2 * np.eye(2)
    means = states[1:, :2].copy()
    means[0] += [0.3, -0.4]  # off by 0.5 m at step 1 only
    prediction = Prediction.gaussian(means, np.broadcast_to(sigma_q, (4, 2, 2)))
    config = only("predictability", predictability_weight=2.0, discount=0.5, planned_position_std_m=0.1)
    kl_1 = 0.5 * 0.5**2 / 0.1**2  # equal covariances: only the Mahalanobis part, 12.5 nats
    assert hand_predictability(states[1:, :2].tolist(), prediction, config) == pytest.approx(2.0 * 0.5 * kl_1)
    got = evaluate_cost_terms(states, controls, problem(states, ego_prediction=prediction), config)["predictability"]
    assert got == pytest.approx(2.0 * 0.5**1 * kl_1, rel=1e-12)
    assert got != pytest.approx(hand_predictability(states[1:, :2].tolist(), prediction, config, first_power=0))
    # And the last planned step carries gamma^H: move the offset to step H = 4.
    means = states[1:, :2].copy()
    means[-1] += [0.3, -0.4]
    prediction = Prediction.gaussian(means, np.broadcast_to(sigma_q, (4, 2, 2)))
    got = evaluate_cost_terms(states, controls, problem(states, ego_prediction=prediction), config)["predictability"]
    assert got == pytest.approx(2.0 * 0.5**4 * kl_1, rel=1e-12)


def test_predictability_is_off_without_a_prediction_or_with_lambda_zero():
    states, controls = hand_plan()
    prediction = two_mode_prediction()
    assert (
        evaluate_cost_terms(states, controls, problem(states), only("predictability", predictability_weight=5.0))[
            "predictability"
        ]
        == 0.0
    )
    assert (
        evaluate_cost_terms(states, controls, problem(states, ego_prediction=prediction), CostConfig())[
            "predictability"
        ]
        == 0.0
    )


@pytest.mark.parametrize("method", ["weighted", "variational"])
def test_mixture_surrogates_by_hand(method):
    # weighted = sum_i w_i KL_i; variational = -log sum_i w_i exp(-KL_i); per step, then lambda gamma^k.
    states, controls = hand_plan()
    prediction = two_mode_prediction()
    config = only(
        "predictability", predictability_weight=1.5, discount=0.8, planned_position_std_m=0.3, kl_method=method
    )
    expected = hand_predictability(states[1:, :2].tolist(), prediction, config)
    got = evaluate_cost_terms(states, controls, problem(states, ego_prediction=prediction), config)
    assert got["predictability"] == pytest.approx(expected, rel=1e-12)


def test_the_two_closed_form_surrogates_differ_on_this_mixture_and_bound_in_order():
    # Guards the test above: on this input the two formulas really disagree (so neither passes for the other).
    states, controls = hand_plan()
    values = {
        method: evaluate_cost_terms(
            states,
            controls,
            problem(states, ego_prediction=two_mode_prediction()),
            only("predictability", predictability_weight=1.0, kl_method=method),
        )["predictability"]
        for method in ("weighted", "variational")
    }
    assert values["variational"] < values["weighted"] * 0.99


def test_monte_carlo_surrogate_matches_a_large_independent_sample_within_its_standard_error():
    """The evaluator's ``monte_carlo`` KL against a 400 000-sample estimate of E_q[log q - log p].

    Both estimates are unbiased for the true mixture KL; their difference has standard deviation
    ``sqrt(se_eval^2 + se_ref^2)``. The evaluator uses the same draws for every step (common random
    numbers), so its error over steps is bounded by the sum of the per-step errors:
    ``se_eval <= lambda sum_k gamma^k sd_k / sqrt(n)`` with ``sd_k`` the per-sample std of step k's
    log ratio, estimated from the reference sample. Tolerance: 5 of these standard errors.
    """
    states, controls = hand_plan()
    prediction = two_mode_prediction()
    samples_eval, samples_ref = 20_000, 400_000
    config = only(
        "predictability",
        predictability_weight=1.5,
        discount=0.8,
        planned_position_std_m=0.3,
        kl_method="monte_carlo",
        monte_carlo_samples=samples_eval,
    )
    cov_q = config.planned_covariance
    chol_q = np.linalg.cholesky(cov_q)
    rng = np.random.default_rng(12345)
    reference, se_ref, se_eval = 0.0, 0.0, 0.0
    for k in range(1, controls.shape[0] + 1):
        p_k = states[k, :2]
        x = p_k + rng.standard_normal((samples_ref, 2)) @ chol_q.T
        # log q(x) - log sum_g w_g N(x; mu_g, S_g), each density written out in 2-D (vectorised over samples)
        precision_q = np.array(inv2(cov_q.tolist()))
        dq = x - p_k
        log_q = (
            -0.5 * np.einsum("ni,ij,nj->n", dq, precision_q, dq)
            - 0.5 * math.log(det2(cov_q.tolist()))
            - math.log(2 * math.pi)
        )
        parts = []
        for g in range(prediction.num_modes):
            cov = prediction.covariances[k - 1, g].tolist()
            d = x - prediction.means[k - 1, g]
            parts.append(
                math.log(prediction.weights[k - 1, g])
                - 0.5 * np.einsum("ni,ij,nj->n", d, np.array(inv2(cov)), d)
                - 0.5 * math.log(det2(cov))
                - math.log(2 * math.pi)
            )
        log_ratios = log_q - np.logaddexp.reduce(np.stack(parts), axis=0)
        step_weight = config.predictability_weight * config.discount**k
        reference += step_weight * log_ratios.mean()
        sd = log_ratios.std(ddof=1)
        se_ref = math.hypot(se_ref, step_weight * sd / math.sqrt(samples_ref))  # independent draws per step
        se_eval += step_weight * sd / math.sqrt(samples_eval)  # common random numbers: bounded by the sum
    got = evaluate_cost_terms(
        states, controls, problem(states, ego_prediction=prediction), config, rng=np.random.default_rng(7)
    )
    tolerance = MONTE_CARLO_STANDARD_ERRORS * math.hypot(se_eval, se_ref)
    assert abs(got["predictability"] - reference) < tolerance
    # The tolerance is tight enough to matter: it is well below the gap to the closed-form surrogates.
    variational = hand_predictability(
        states[1:, :2].tolist(), prediction, CostConfig(**{**config.__dict__, "kl_method": "variational"})
    )
    weighted = hand_predictability(
        states[1:, :2].tolist(), prediction, CostConfig(**{**config.__dict__, "kl_method": "weighted"})
    )
    assert tolerance < 0.5 * (weighted - reference)
    assert reference <= variational + tolerance  # the variational surrogate bounds the true KL from above


# --- all terms together ----------------------------------------------------------------------------


def test_every_term_at_once_and_over_a_batch_equals_the_hand_sums():
    states, controls = hand_plan()
    prediction = two_mode_prediction()
    obstacles = obstacles_for_hand_plan()
    goal = np.array([5.0, 1.0])
    config = CostConfig(
        goal_weight=0.7,
        goal_smoothing_m=0.01,
        control_effort_weights=(0.3, 2.0),
        collision_weight=7.0,
        predictability_weight=1.5,
        discount=0.8,
        planned_position_std_m=0.3,
        kl_method="variational",
    )
    rng = np.random.default_rng(3)
    batch_states = states + np.concatenate((np.zeros((3, 1, 3)), rng.normal(scale=0.5, size=(3, 4, 3))), axis=1)
    batch_controls = controls + rng.normal(scale=0.5, size=(3, 4, 2))
    got = evaluate_cost_terms(
        batch_states, batch_controls, PlanningProblem(states[0], goal, prediction, obstacles), config
    )
    assert tuple(got) == COST_TERMS
    for b in range(3):
        s, u = batch_states[b], batch_controls[b]
        goal_cost = sum(
            0.7 * (math.sqrt((s[k, 0] - goal[0]) ** 2 + (s[k, 1] - goal[1]) ** 2 + 0.01**2) - 0.01) for k in range(1, 5)
        )
        effort = sum(0.3 * u[k, 0] ** 2 + 2.0 * u[k, 1] ** 2 for k in range(4))
        collision = 7.0 * sum(
            max(0.0, obstacles.radii[o] - math.dist(s[k, :2], obstacles.centres[k - 1, o])) ** 2
            for k in range(1, 5)
            for o in range(2)
        )
        predictability = hand_predictability(s[1:, :2].tolist(), prediction, config)
        for name, expected in zip(COST_TERMS, (goal_cost, effort, collision, predictability)):
            assert got[name][b] == pytest.approx(expected, rel=1e-12, abs=1e-14), (name, b)

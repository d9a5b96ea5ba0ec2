"""Issue 13: the predictability modes' weightings, their usage errors, and the fixed mode's bit-identity."""

from __future__ import annotations

import numpy as np
import pytest

from pa_compare.cli import main
from pa_compare.costs.predictability_modes import (
    DEFAULT_RHO,
    WEIGHT_SHIFT_BRACKET,
    WEIGHT_SHIFT_RESOLUTION,
    PredictabilityMode,
    adaptive_lambda,
    constrained_lambda,
    constrained_search,
    effective_sample_size,
    ess_temperature,
    lexicographic_feasible,
    lexicographic_weights,
    mixture_prediction_kl,
    mode_sample_weights,
    robust_spread,
    softmax_weights,
    weight_shift,
    weight_shift_lambda,
    weight_shift_search,
)
from pa_compare.experiment.request import RunRequest
from pa_compare.experiment.sweep import Run, plan_runs
from pa_compare.planning.interface import ProblemKind


def _samples(seed=0, count=400):
    rng = np.random.default_rng(seed)
    return rng.gamma(2.0, 3.0, count), rng.gamma(2.0, 5.0, count)


def test_lexicographic_weights_only_the_feasible_samples_and_peak_at_their_lowest_kl():
    task, kl = _samples()
    mode = PredictabilityMode("lexicographic", slack=0.2, lexicographic_rule="ess")
    weights = lexicographic_weights(mode, task, kl, task_temperature=1.0)
    feasible = lexicographic_feasible(task, 0.2)
    assert np.all(weights[~feasible] == 0)
    assert np.isclose(weights.sum(), 1.0)
    assert np.argmax(weights) == np.flatnonzero(feasible)[np.argmin(kl[feasible])]
    # the best task sample is always feasible; slack 1 keeps exactly the samples at or below the median
    assert feasible[np.argmin(task)]
    assert np.array_equal(lexicographic_feasible(task, 1.0), task <= np.median(task))


def test_lexicographic_without_kl_spread_falls_back_to_the_task():
    task, _ = _samples()
    mode = PredictabilityMode("lexicographic", lexicographic_rule="ess")
    weights = lexicographic_weights(mode, task, np.zeros_like(task), 1.0)
    assert np.argmax(weights) == np.argmin(task)


@pytest.mark.parametrize("scale", [0.01, 3.0, 1000.0])
def test_the_spread_rule_is_scale_free(scale):
    task, kl = _samples(1)
    mode = PredictabilityMode("adaptive", rho=0.5, adaptive_rule="spread")
    base = adaptive_lambda(mode, task, kl, closeness=0.3)
    assert np.isclose(base, 0.5 * robust_spread(task) / robust_spread(kl) * 1.3)
    assert np.isclose(adaptive_lambda(mode, scale * task, kl, 0.3), scale * base)
    assert np.isclose(adaptive_lambda(mode, task, scale * kl, 0.3), base / scale)
    assert adaptive_lambda(mode, task, kl, 1.0) > base  # raised in conflict


def test_effective_sample_size_by_hand():
    assert effective_sample_size(np.array([0.5, 0.5])) == 2.0
    assert effective_sample_size(np.array([1.0, 0.0, 0.0])) == 1.0
    assert np.isclose(effective_sample_size(np.array([0.5, 0.25, 0.25])), 1.0 / 0.375)
    assert np.isclose(effective_sample_size(np.full(7, 1.0 / 7.0)), 7.0)
    assert effective_sample_size(np.zeros(3)) == 0.0


def test_ess_temperature_of_two_samples_in_closed_form():
    # w = (1, e) / (1 + e), e = exp(-d / T): ESS = (1 + e)^2 / (1 + e^2) = 1.5 at e = 2 - sqrt(3).
    gap = 3.7
    temperature = ess_temperature(np.array([0.0, gap]), 0.75)
    assert np.isclose(temperature, gap / np.log(2.0 + np.sqrt(3.0)), rtol=1e-9)


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.5, 0.9])
def test_ess_temperature_meets_its_target(fraction):
    _, kl = _samples(2, count=57)
    excess = kl - kl.min()
    weights = softmax_weights(excess, ess_temperature(excess, fraction))
    assert np.isclose(effective_sample_size(weights), fraction * excess.size, rtol=1e-6)


def test_ess_temperature_when_the_ties_alone_reach_the_target():
    # three of four samples tie at the minimum: ESS >= 3 at any temperature, above 0.5 * 4
    excess = np.array([0.0, 0.0, 0.0, 2.0])
    weights = softmax_weights(excess, ess_temperature(excess, 0.5))
    np.testing.assert_allclose(weights, [1 / 3, 1 / 3, 1 / 3, 0.0], atol=1e-12)


def test_lexicographic_ess_weights_hold_the_target_share_of_the_feasible_set():
    task, kl = _samples(3)
    mode = PredictabilityMode("lexicographic", slack=0.5, lexicographic_rule="ess")
    feasible = lexicographic_feasible(task, 0.5)
    weights = lexicographic_weights(mode, task, kl, task_temperature=1.0)
    assert np.isclose(effective_sample_size(weights), mode.ess_fraction * feasible.sum(), rtol=1e-6)
    assert np.all(weights[~feasible] == 0)
    # the weights fall with the KL on the feasible set (a softmax of -K)
    order = np.argsort(kl[feasible])
    assert np.all(np.diff(weights[feasible][order]) <= 0)
    # the rule of before: temperature 0.1 of the KL's median - min on F, by hand
    before = PredictabilityMode("lexicographic", slack=0.5, lexicographic_rule="spread")
    on_f = kl[feasible]
    expected = np.zeros_like(kl)
    expected[feasible] = softmax_weights(on_f - on_f.min(), 0.1 * (np.median(on_f) - on_f.min()))
    np.testing.assert_allclose(lexicographic_weights(before, task, kl, 1.0), expected, rtol=1e-12)


def _two_sample_shift_lambda(a, b, temperature, rho):
    """J = (0, a), K = (b, 0) at an absolute temperature: w_0(lambda) = sigmoid((a - lambda b) / T), and
    the shift is w_0(0) - w_0(lambda) = rho at lambda = (a - T logit(w_0(0) - rho)) / b."""
    first = 1.0 / (1.0 + np.exp(-a / temperature)) - rho
    return (a - temperature * np.log(first / (1.0 - first))) / b


@pytest.mark.parametrize("rho", [0.05, 0.3, 0.6])
def test_weight_shift_lambda_in_closed_form(rho):
    a, b, temperature = 2.0, 5.0, 1.5
    task, kl = np.array([0.0, a]), np.array([b, 0.0])
    found = weight_shift_lambda(rho, task, kl, lambda _costs: temperature)
    exact = _two_sample_shift_lambda(a, b, temperature, rho)
    assert exact <= found <= exact * WEIGHT_SHIFT_RESOLUTION * (1 + 1e-12)


@pytest.mark.parametrize("relative", [False, True])
def test_weight_shift_lambda_is_the_smallest_that_moves_rho_of_the_mass(relative):
    task, kl = _samples(4)

    def temperature_of(costs):
        return 0.2 * (np.median(costs) - costs.min()) if relative else 3.0

    found = weight_shift_lambda(DEFAULT_RHO, task, kl, temperature_of)
    assert weight_shift(task, kl, found, temperature_of) >= DEFAULT_RHO
    assert weight_shift(task, kl, found / WEIGHT_SHIFT_RESOLUTION, temperature_of) < DEFAULT_RHO


@pytest.mark.parametrize("scale", [0.01, 1000.0])
def test_weight_shift_lambda_is_scale_free(scale):
    task, kl = _samples(5)
    mode = PredictabilityMode("adaptive")
    base = adaptive_lambda(mode, task, kl, 0.3, lambda _costs: 3.0)
    # the task cost and the temperature in other units: lambda_t in those units
    assert np.isclose(
        adaptive_lambda(mode, scale * task, kl, 0.3, lambda _costs: 3.0 * scale), scale * base, rtol=0.011
    )
    assert np.isclose(adaptive_lambda(mode, task, scale * kl, 0.3, lambda _costs: 3.0), base / scale, rtol=0.011)
    assert np.isclose(adaptive_lambda(mode, task, kl, 1.0, lambda _costs: 3.0), base * 2.0 / 1.3)  # conflict


def test_weight_shift_lambda_saturates_at_the_bracket_when_the_kl_agrees_with_the_task():
    # K proportional to J under a spread-relative temperature: no lambda changes the weights.
    task, _ = _samples(6)
    kl = 2.0 * task

    def temperature_of(costs):
        return 0.2 * (np.median(costs) - costs.min())

    assert weight_shift(task, kl, 50.0, temperature_of) < 1e-9
    found = weight_shift_lambda(0.3, task, kl, temperature_of)
    assert np.isclose(found, WEIGHT_SHIFT_BRACKET[1] * robust_spread(task) / robust_spread(kl))


def test_weight_shift_lambda_without_kl_spread_or_target_is_zero():
    task, kl = _samples(7)
    assert weight_shift_lambda(0.3, task, np.full_like(task, 2.0), lambda _costs: 1.0) == 0.0
    assert weight_shift_lambda(0.0, task, kl, lambda _costs: 1.0) == 0.0
    with pytest.raises(ValueError, match="temperature_of"):
        adaptive_lambda(PredictabilityMode("adaptive"), task, kl, 0.0)


def test_mode_sample_weights_adaptive_is_the_softmax_at_lambda_t():
    task, kl = _samples(8)
    mode = PredictabilityMode("adaptive")
    weights, weight = mode_sample_weights(mode, task, kl, 3.0)
    assert weight == weight_shift_lambda(mode.rho, task, kl, lambda _costs: 3.0)
    np.testing.assert_allclose(weights, softmax_weights(task + weight * kl, 3.0))


# --- the lexicographic ``constrained`` rule: lambda* of E_w(lambda)[J] <= E_w(0)[J] + slack * (median J - min J)


def _relative(costs):
    """A spread-relative temperature (the swapping MPPI's rule, 0.2 of ``median - min``)."""
    return 0.2 * (np.median(costs) - costs.min())


def _absolute(_costs):
    return 3.0


def _excess_task(task, kl, weight, temperature_of):
    """The constraint's left side minus its right, by hand: ``E_w(weight)[J] - E_w(0)[J] - slack * s``
    without the slack term (the caller subtracts it)."""
    combined = task + weight * kl
    shifted = np.exp(-(combined - combined.min()) / temperature_of(combined))
    base = np.exp(-(task - task.min()) / temperature_of(task))
    return float(shifted @ task / shifted.sum() - base @ task / base.sum())


def _correlated_samples(seed, correlation, count=300):
    """``(J, K)`` gamma-like marginals with the given correlation of their underlying normals."""
    rng = np.random.default_rng(seed)
    first, second = rng.standard_normal((2, count))
    mixed = correlation * first + np.sqrt(1.0 - correlation**2) * second
    return 10.0 + np.exp(0.6 * first) * 4.0, np.exp(0.8 * mixed) * 6.0


def _bracket(task, kl):
    unit = robust_spread(task) / robust_spread(kl)
    return WEIGHT_SHIFT_BRACKET[0] * unit, WEIGHT_SHIFT_BRACKET[1] * unit


@pytest.mark.parametrize("slack", [0.05, 0.2, 0.6])
def test_constrained_lambda_in_closed_form(slack):
    # J = (0, a), K = (b, 0) at an absolute temperature T: E_w[J] = a (1 - w_0), w_0 = sigmoid((a - lambda b) / T)
    # rises monotonically with lambda; median - min = a / 2, so the constraint binds at
    # w_0(lambda) = w_0(0) - slack / 2: the weight-shift closed form at rho = slack / 2.
    a, b, temperature = 2.0, 5.0, 1.5
    found = constrained_lambda(slack, np.array([0.0, a]), np.array([b, 0.0]), lambda _costs: temperature)
    exact = _two_sample_shift_lambda(a, b, temperature, slack / 2.0)
    assert exact / WEIGHT_SHIFT_RESOLUTION * (1 - 1e-12) <= found <= exact


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
def test_constrained_lambda_against_a_dense_grid(temperature_of):
    """Oracle: a log-grid over the bracket finer than the bisection's resolution. Where the grid's
    constraint holds on a prefix (E_w[J] crosses its budget once), its largest satisfying lambda
    brackets the bisection's answer to the resolution; always, the answer meets the constraint and a
    lambda within the resolution above it does not (a crossing), or the answer is the bracket's top
    where the top meets it, or 0 where the bottom does not."""
    single_crossings = 0
    for seed in range(12):
        task, kl = _correlated_samples(seed, correlation=(-0.8, -0.5, -0.3, -0.1)[seed % 4])
        slack = 0.2
        budget = slack * (np.median(task) - task.min())
        found = constrained_lambda(slack, task, kl, temperature_of)
        low, high = _bracket(task, kl)
        grid = np.geomspace(low, high, 1500)  # ratio 1.0093 per step, under the 1 % resolution
        holds = np.array([_excess_task(task, kl, weight, temperature_of) <= budget for weight in grid])
        if holds[-1]:
            assert found == high
            continue
        if not holds[0]:
            assert found == 0.0
            continue
        assert _excess_task(task, kl, found, temperature_of) <= budget
        above = np.geomspace(found, found * WEIGHT_SHIFT_RESOLUTION, 60)[1:]
        assert any(_excess_task(task, kl, weight, temperature_of) > budget for weight in above)
        last = int(np.flatnonzero(holds)[-1])
        if holds[: last + 1].all():  # a single crossing: the largest grid lambda is the answer's
            single_crossings += 1
            step = grid[1] / grid[0]
            assert grid[last] / WEIGHT_SHIFT_RESOLUTION <= found * (1 + 1e-12)
            assert found <= grid[last] * step * (1 + 1e-12)
    assert single_crossings >= 8  # the oracle's branch is exercised


def test_constrained_lambda_grows_with_the_slack_on_a_monotone_case():
    # K = 40 - J: the KL pulls toward the task's worse samples, and E_w[J] (w the softmax of
    # (1 - lambda) J / T) rises with lambda all the way (uniform at 1, then toward the worst).
    task = np.random.default_rng(9).gamma(2.0, 3.0, 400)
    kl = 40.0 - task
    low, high = _bracket(task, kl)
    expected = [_excess_task(task, kl, weight, _absolute) for weight in np.geomspace(low, high, 400)]
    assert np.all(np.diff(expected) >= -1e-12), "the case must be monotone"
    found = [constrained_lambda(slack, task, kl, _absolute) for slack in (0.01, 0.05, 0.1, 0.2, 0.5, 1.0)]
    assert np.all(np.diff(found) >= 0) and found[-1] > found[0]


def test_constrained_lambda_without_kl_spread_is_task_only_mppi():
    task, _ = _samples(10)
    mode = PredictabilityMode("lexicographic")
    assert constrained_lambda(0.2, task, np.full_like(task, 7.0), _absolute) == 0.0
    weights, weight = mode_sample_weights(mode, task, np.full_like(task, 7.0), 3.0)
    assert weight == 0.0
    np.testing.assert_array_equal(weights, softmax_weights(task, 3.0))


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
def test_constrained_lambda_is_the_brackets_top_when_the_kl_agrees_with_the_task(temperature_of):
    # K an increasing affine map of J: more weight on K only sharpens (absolute T) or keeps (relative
    # T) the task's own weights, so E_w[J] never rises above task-only MPPI's and no lambda is refused.
    task, _ = _samples(11)
    kl = 2.0 * task + 5.0
    assert constrained_lambda(0.2, task, kl, temperature_of) == _bracket(task, kl)[1]


def test_constrained_lambda_fails_at_the_bottom_without_a_budget():
    # Half the samples tie at the best task cost (median - min = 0: no slack) and the KL prefers the
    # worse ones: any lambda > 0 raises E_w[J] above task-only MPPI's, so lambda* is 0.
    task = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0])
    kl = np.array([5.0, 5.0, 5.0, 5.0, 1.0, 0.0, 0.0])
    assert constrained_lambda(0.2, task, kl, _absolute) == 0.0


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
def test_constrained_lambda_is_scale_free(temperature_of):
    task, kl = _correlated_samples(3, correlation=-0.3)
    found = constrained_lambda(0.2, task, kl, temperature_of)
    assert 0.0 < found < _bracket(task, kl)[1]

    def scaled(costs, scale):
        return lambda values: scale * temperature_of(values / scale)

    # J, K and the temperature times 4 (a power of two: every product and sum scales exactly):
    # the same lambda*, bit for bit; J and the temperature times 4 alone: lambda* times 4.
    assert constrained_lambda(0.2, 4.0 * task, 4.0 * kl, scaled(task, 4.0)) == found
    assert constrained_lambda(0.2, 4.0 * task, kl, scaled(task, 4.0)) == 4.0 * found
    # Another factor: the same to the bisection's resolution (rounding may move a decision).
    rtol = WEIGHT_SHIFT_RESOLUTION - 1.0
    assert np.isclose(constrained_lambda(0.2, 3.7 * task, kl, scaled(task, 3.7)), 3.7 * found, rtol=rtol)
    assert np.isclose(constrained_lambda(0.2, task, 3.7 * kl, temperature_of), found / 3.7, rtol=rtol)


@pytest.mark.parametrize("temperature", [3.0, _relative], ids=["absolute", "relative"])
def test_mode_sample_weights_constrained_is_the_softmax_at_lambda_star(temperature):
    task, kl = _correlated_samples(5, correlation=-0.2)
    temperature_of = temperature if callable(temperature) else (lambda _costs: temperature)
    weights, weight = mode_sample_weights(PredictabilityMode("lexicographic"), task, kl, temperature)
    assert weight == constrained_lambda(0.2, task, kl, temperature_of) > 0
    combined = task + weight * kl
    np.testing.assert_array_equal(weights, softmax_weights(combined, temperature_of(combined)))
    # the constraint it stands for, with the planner's softmax: E_w[J] within the slack of task-only's
    base = softmax_weights(task, temperature_of(task))
    assert weights @ task <= base @ task + 0.2 * (np.median(task) - task.min()) + 1e-12


def test_mode_usage_errors_name_the_setting():
    with pytest.raises(ValueError, match="predictability: unknown mode"):
        PredictabilityMode("sometimes")
    for slack in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="predictability_slack"):
            PredictabilityMode("lexicographic", slack=slack)
    with pytest.raises(ValueError, match="predictability_slack"):
        RunRequest("single-agent", predictability=("fixed",), predictability_slack=0.5)
    with pytest.raises(ValueError, match="predictability_rho"):
        RunRequest("single-agent", predictability=("fixed", "lexicographic"), predictability_rho=0.5)
    for rho in (-0.1, 1.5, float("nan")):  # a share of the weight mass
        with pytest.raises(ValueError, match="predictability_rho"):
            PredictabilityMode("adaptive", rho=rho)
    assert PredictabilityMode("adaptive", rho=1.5, adaptive_rule="spread").rho == 1.5  # a ratio there
    with pytest.raises(ValueError, match="predictability_adaptive_rule"):
        PredictabilityMode("adaptive", adaptive_rule="iqr")
    with pytest.raises(ValueError, match="predictability_lexicographic_rule: unknown rule 'hot'; valid: constrained"):
        PredictabilityMode("lexicographic", lexicographic_rule="hot")
    with pytest.raises(ValueError, match="constrained rule"):
        lexicographic_weights(PredictabilityMode("lexicographic"), np.ones(3), np.ones(3), 1.0)
    for fraction in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="predictability_ess_fraction"):
            PredictabilityMode("lexicographic", ess_fraction=fraction)
    task, kl = _samples(0)
    for saturation in (0.0, -0.5, 1.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="predictability_saturation"):
            PredictabilityMode("adaptive", saturation=saturation)
        with pytest.raises(ValueError, match="predictability_saturation"):
            weight_shift_lambda(0.3, task, kl, _absolute, saturation)
        with pytest.raises(ValueError, match="predictability_saturation"):
            constrained_lambda(0.2, task, kl, _absolute, saturation)


@pytest.mark.parametrize(
    "argv, setting",
    [
        (["--predictability", "often"], "--predictability"),
        (["--predictability", "lexicographic", "--predictability-slack", "0"], "--predictability-slack"),
        (["--predictability", "lexicographic", "--predictability-slack", "1.2"], "--predictability-slack"),
        (["--predictability-slack", "0.5"], "--predictability-slack"),
        (["--predictability-rho", "0.5"], "--predictability-rho"),
    ],
)
def test_cli_usage_errors(argv, setting, capsys):
    assert main(["run", "single-agent", "--no-record", *argv]) == 2
    assert setting in capsys.readouterr().err


def test_plan_runs_fixed_sweeps_lambda_and_the_modes_run_once():
    modes = RunRequest("single-agent", predictability=("fixed", "adaptive", "lexicographic")).predictability_modes()
    runs = plan_runs("single-agent", ["mppi"], [0.0, 5.0], 1, 0, ProblemKind.UNICYCLE_SINGLE, modes)
    assert [(run.predictability, run.predictability_weight) for run in runs] == [
        ("fixed", 0.0),
        ("fixed", 5.0),
        ("adaptive", DEFAULT_RHO),
        ("lexicographic", 0.2),
    ]
    assert Run("s", "mppi", 1.0, 0, 0).key() == ("s", "mppi", 1.0, 0, "fixed")
    assert len({run.key() for run in runs}) == 4


def test_mixture_prediction_kl_is_zero_at_a_matching_gaussian():
    positions = np.array([[1.0, 2.0]])
    cov = np.full((1, 1, 2, 2), 0.0)
    cov[..., :, :] = 0.01 * np.eye(2)
    assert np.isclose(mixture_prediction_kl(positions, np.ones((1, 1)), positions[:, None], cov), 0.0)


# --- the saturation rule: where the criterion does not bind, the smallest lambda that gets `saturation`
# of what the bracket's top gets (adaptive: of its weight shift; lexicographic: of the E_w[K] reduction)


def _weighted_kl(task, kl, weight, temperature_of):
    """``E_w(weight)[K]`` by hand, ``w`` the softmax of ``J + weight K`` at its own temperature."""
    combined = task + weight * kl
    values = np.exp(-(combined - combined.min()) / temperature_of(combined))
    return float(values @ kl / values.sum())


def _unreachable_rho(task, kl, temperature_of):
    """A ``rho`` above the shift at the bracket's top (the saturated branch), halfway to 1."""
    at_top = weight_shift(task, kl, _bracket(task, kl)[1], temperature_of)
    assert at_top < 1.0 - 1e-6
    return 0.5 * (1.0 + at_top)


def test_saturated_weight_shift_in_closed_form():
    # J = (0, a), K = (0, b): the KL agrees with the task. At an absolute temperature T the shift is
    # w_0(lambda) - w_0(0) with w_0 = sigmoid((a + lambda b) / T), below rho = 0.6 at the top (w_0(0) is
    # already 0.79); the saturated target s * shift(top) is met at lambda = (T logit(w_0(0) + target) - a) / b.
    a, b, temperature, saturation = 2.0, 5.0, 1.5, 0.9
    task, kl = np.array([0.0, a]), np.array([0.0, b])

    def sigmoid(x):
        return 1.0 / (1.0 + np.exp(-x))

    top = _bracket(task, kl)[1]
    at_top = sigmoid((a + top * b) / temperature) - sigmoid(a / temperature)
    assert at_top < 0.6
    first = sigmoid(a / temperature) + saturation * at_top
    exact = (temperature * np.log(first / (1.0 - first)) - a) / b
    found, branch = weight_shift_search(0.6, task, kl, lambda _costs: temperature, saturation)
    assert branch == "saturated"
    assert exact <= found <= exact * WEIGHT_SHIFT_RESOLUTION * (1 + 1e-12)
    assert weight_shift_search(0.6, task, kl, lambda _costs: temperature, 1.0) == (top, "top")


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
@pytest.mark.parametrize("saturation", [0.5, 0.9])
def test_saturated_weight_shift_against_a_dense_grid(temperature_of, saturation):
    """Oracle: the shift on a log-grid finer than the resolution. The answer reaches the target
    ``saturation * shift(top)`` and one resolution step below does not (a crossing); where the grid's
    shift reaches the target on a suffix (one crossing), the grid's first such lambda brackets it."""
    single_crossings = 0
    for seed in range(10):
        task, kl = _correlated_samples(seed, correlation=(0.95, 0.8, 0.6, 0.9, 0.7)[seed % 5])
        rho = _unreachable_rho(task, kl, temperature_of)
        low, high = _bracket(task, kl)
        at_top = weight_shift(task, kl, high, temperature_of)
        target = saturation * at_top
        found, branch = weight_shift_search(rho, task, kl, temperature_of, saturation)
        assert branch == "saturated"
        grid = np.geomspace(low, high, 1500)  # ratio 1.0093 per step, under the 1 % resolution
        reaches = np.array([weight_shift(task, kl, weight, temperature_of) >= target for weight in grid])
        if reaches[0]:
            assert found == low
            continue
        assert weight_shift(task, kl, found, temperature_of) >= target
        below = np.geomspace(found / WEIGHT_SHIFT_RESOLUTION, found, 60)[:-1]
        assert any(weight_shift(task, kl, weight, temperature_of) < target for weight in below)
        first = int(np.flatnonzero(reaches)[0])
        if reaches[first:].all():
            single_crossings += 1
            step = grid[1] / grid[0]
            assert grid[first] / step <= found * (1 + 1e-12)
            assert found <= grid[first] * WEIGHT_SHIFT_RESOLUTION * (1 + 1e-12)
    assert single_crossings >= 6  # the oracle's branch is exercised


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
@pytest.mark.parametrize("saturation", [0.5, 0.9])
def test_saturated_constrained_lambda_against_a_dense_grid(temperature_of, saturation):
    """Oracle: ``E_w[K]`` on a log-grid. Where the constraint holds at the top, the answer meets the
    KL target ``E_top[K] + (1 - s) (E_0[K] - E_top[K])`` and the constraint, and one resolution step
    below misses the target (a crossing) unless it is the bracket's bottom or the top; on one
    crossing the grid's first lambda meeting the target brackets it."""
    slack = 0.2
    single_crossings = saturated_cases = 0
    for seed in range(10):
        task, kl = _correlated_samples(seed, correlation=(0.95, 0.8, 0.6, 0.9, 0.7)[seed % 5])
        low, high = _bracket(task, kl)
        budget = slack * (np.median(task) - task.min())
        found, branch = constrained_search(slack, task, kl, temperature_of, saturation)
        if _excess_task(task, kl, high, temperature_of) > budget:  # the constraint binds: not this branch
            assert branch != "saturated"
            continue
        saturated_cases += 1
        at_zero, at_top = _weighted_kl(task, kl, 0.0, temperature_of), _weighted_kl(task, kl, high, temperature_of)
        assert at_top < at_zero
        target = at_top + (1.0 - saturation) * (at_zero - at_top)
        assert branch == "saturated"
        assert _excess_task(task, kl, found, temperature_of) <= budget + 1e-12
        grid = np.geomspace(low, high, 1500)  # ratio 1.0093 per step, under the 1 % resolution
        meets = np.array([_weighted_kl(task, kl, weight, temperature_of) <= target for weight in grid])
        if meets[0]:
            assert found == low
            continue
        if found == high:  # the lambda found broke the constraint
            continue
        assert _weighted_kl(task, kl, found, temperature_of) <= target * (1 + 1e-12)
        below = np.geomspace(found / WEIGHT_SHIFT_RESOLUTION, found, 60)[:-1]
        assert any(_weighted_kl(task, kl, weight, temperature_of) > target for weight in below)
        first = int(np.flatnonzero(meets)[0])
        if meets[first:].all():
            single_crossings += 1
            step = grid[1] / grid[0]
            assert grid[first] / step <= found * (1 + 1e-12)
            assert found <= grid[first] * WEIGHT_SHIFT_RESOLUTION * (1 + 1e-12)
    assert saturated_cases >= 6 and single_crossings >= 4  # the oracle's branches are exercised


def test_saturated_constrained_lambda_keeps_the_constraint_first():
    # Random small clouds (E_w[J] need not be monotone there): whenever the saturated branch is taken,
    # its lambda meets the task constraint (the first lexicographic level), checked by hand.
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(200):
        task, kl = rng.gamma(2.0, 3.0, 40), rng.gamma(2.0, 3.0, 40)
        found, branch = constrained_search(0.2, task, kl, _absolute, 0.9)
        if branch != "saturated":
            continue
        checked += 1
        budget = 0.2 * (np.median(task) - task.min())
        assert _excess_task(task, kl, found, _absolute) <= budget + 1e-12
    assert checked > 0


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
def test_saturation_one_is_the_brackets_top(temperature_of):
    for seed in range(6):
        task, kl = _correlated_samples(seed, correlation=0.9)
        top, rho = _bracket(task, kl)[1], _unreachable_rho(task, kl, temperature_of)
        assert weight_shift_search(rho, task, kl, temperature_of, 1.0) == (top, "top")
        assert constrained_search(0.2, task, kl, temperature_of, 1.0) == (top, "top")
        # and strictly below it when saturated (the rule's point)
        assert weight_shift_search(rho, task, kl, temperature_of, 0.9)[0] < top
        assert constrained_search(0.2, task, kl, temperature_of, 0.9)[0] < top


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
def test_saturation_changes_nothing_where_the_criterion_binds(temperature_of):
    """Random cases where the shift reaches rho (adaptive) or the constraint binds (lexicographic):
    every saturation gives the same lambda, bit for bit, and the branch is not the saturated one."""
    rng = np.random.default_rng(5)
    adaptive_cases = lexicographic_cases = 0
    for seed in range(40):
        correlation = float(rng.uniform(-0.9, 0.3))
        task, kl = _correlated_samples(100 + seed, correlation=correlation, count=int(rng.integers(50, 400)))
        rho = float(rng.uniform(0.05, 0.6))
        found = {s: weight_shift_search(rho, task, kl, temperature_of, s) for s in (0.3, 0.9, 1.0)}
        if found[1.0][1] in ("crossing", "bottom"):
            adaptive_cases += 1
            assert found[0.3] == found[0.9] == found[1.0]
        found = {s: constrained_search(0.2, task, kl, temperature_of, s) for s in (0.3, 0.9, 1.0)}
        if found[1.0][1] in ("crossing", "zero"):
            lexicographic_cases += 1
            assert found[0.3] == found[0.9] == found[1.0]
    assert adaptive_cases >= 20 and lexicographic_cases >= 20


@pytest.mark.parametrize("temperature_of", [_absolute, _relative], ids=["absolute", "relative"])
def test_saturated_branches_are_scale_free(temperature_of):
    task, kl = _correlated_samples(2, correlation=0.9)

    def scaled(scale):
        return lambda values: scale * temperature_of(values / scale)

    rho = _unreachable_rho(task, kl, temperature_of)
    for search, parameter in ((weight_shift_search, rho), (constrained_search, 0.2)):
        found, branch = search(parameter, task, kl, temperature_of, 0.9)
        assert branch == "saturated"
        # a power of two scales every product and sum exactly: the same decisions, bit for bit
        assert search(parameter, 4.0 * task, kl, scaled(4.0), 0.9) == (4.0 * found, branch)
        assert search(parameter, 4.0 * task, 4.0 * kl, scaled(4.0), 0.9) == (found, branch)
        rtol = WEIGHT_SHIFT_RESOLUTION - 1.0
        assert np.isclose(search(parameter, 3.7 * task, kl, scaled(3.7), 0.9)[0], 3.7 * found, rtol=rtol)
        assert np.isclose(search(parameter, task, 3.7 * kl, temperature_of, 0.9)[0], found / 3.7, rtol=rtol)


def test_the_mode_and_the_module_default_carry_the_saturation(monkeypatch):
    from pa_compare.costs import predictability_modes

    task, kl = _correlated_samples(4, correlation=0.9)
    rho = _unreachable_rho(task, kl, _relative)
    for kind, search, parameter in (("adaptive", weight_shift_search, rho), ("lexicographic", constrained_search, 0.2)):
        options = {"rho": parameter} if kind == "adaptive" else {"slack": parameter}
        _, weight = mode_sample_weights(PredictabilityMode(kind, saturation=0.7, **options), task, kl, _relative)
        assert weight == search(parameter, task, kl, _relative, 0.7)[0]
        # no saturation on the mode (the planners' calls): the module's default, read at call time
        monkeypatch.setattr(predictability_modes, "DEFAULT_SATURATION", 0.8)
        _, weight = mode_sample_weights(PredictabilityMode(kind, **options), task, kl, _relative)
        assert (
            weight == search(parameter, task, kl, _relative, 0.8)[0] != search(parameter, task, kl, _relative, 1.0)[0]
        )
        monkeypatch.undo()

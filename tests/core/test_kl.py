"""KL module against independent oracles: 1-D closed form, grid integration, Monte Carlo, bounds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from pa_compare.core.kl import gaussian_kl, mixture_kl


def random_spd(rng, batch=(), dim=2, scale=1.0):
    a = rng.normal(size=batch + (dim, dim))
    return scale * (a @ np.swapaxes(a, -1, -2) + 0.3 * np.eye(dim))


def grid_kl(q_logpdf, p_logpdf, centre, half_width, n=801):
    """KL(q || p) by trapezoidal integration on a square grid around ``centre``."""
    xs = np.linspace(centre[0] - half_width, centre[0] + half_width, n)
    ys = np.linspace(centre[1] - half_width, centre[1] + half_width, n)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    points = np.stack((gx, gy), axis=-1)
    log_q = q_logpdf(points)
    integrand = np.exp(log_q) * (log_q - p_logpdf(points))
    return integrate.trapezoid(integrate.trapezoid(integrand, ys, axis=1), xs)


def test_gaussian_kl_matches_the_one_dimensional_closed_form():
    rng = np.random.default_rng(1)
    m_q, m_p = rng.normal(size=(2, 50))
    s_q, s_p = rng.uniform(0.2, 3.0, size=(2, 50))
    expected = np.log(s_p / s_q) + (s_q**2 + (m_q - m_p) ** 2) / (2 * s_p**2) - 0.5
    got = gaussian_kl(m_q[:, None], s_q[:, None, None] ** 2, m_p[:, None], s_p[:, None, None] ** 2)
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_gaussian_kl_matches_grid_integration_with_full_covariances():
    rng = np.random.default_rng(2)
    for _ in range(5):
        m_q, m_p = rng.normal(size=(2, 2))
        s_q, s_p = random_spd(rng, scale=0.3), random_spd(rng, scale=0.5)
        q, p = stats.multivariate_normal(m_q, s_q), stats.multivariate_normal(m_p, s_p)
        expected = grid_kl(q.logpdf, p.logpdf, m_q, half_width=7 * np.sqrt(np.max(np.linalg.eigvalsh(s_q))))
        assert gaussian_kl(m_q, s_q, m_p, s_p) == pytest.approx(expected, rel=1e-4, abs=1e-6)


def test_gaussian_kl_matches_monte_carlo():
    rng = np.random.default_rng(3)
    m_q, m_p = rng.normal(size=(2, 3))
    s_q, s_p = random_spd(rng, dim=3), random_spd(rng, dim=3)
    x = stats.multivariate_normal(m_q, s_q).rvs(size=400_000, random_state=4)
    samples = stats.multivariate_normal(m_q, s_q).logpdf(x) - stats.multivariate_normal(m_p, s_p).logpdf(x)
    standard_error = samples.std() / np.sqrt(samples.size)
    assert abs(gaussian_kl(m_q, s_q, m_p, s_p) - samples.mean()) < 4 * standard_error


def test_gaussian_kl_broadcasts_over_batch_axes():
    rng = np.random.default_rng(5)
    m_q = rng.normal(size=(7, 4, 2))  # samples x horizon
    m_p = rng.normal(size=(4, 2))  # one prediction per horizon step
    s_q = random_spd(rng, scale=0.1)
    s_p = random_spd(rng, batch=(4,))
    got = gaussian_kl(m_q, s_q, m_p, s_p)
    assert got.shape == (7, 4)
    for i in range(7):
        for k in range(4):
            assert got[i, k] == pytest.approx(gaussian_kl(m_q[i, k], s_q, m_p[k], s_p[k]), rel=1e-12)


def mixture_case(rng, modes=3, batch=()):
    weights = rng.dirichlet(np.ones(modes), size=batch or None)
    means = rng.normal(scale=2.0, size=batch + (modes, 2))
    covs = random_spd(rng, batch=batch + (modes,), scale=0.4)
    return weights, means, covs


def mixture_logpdf(weights, means, covs):
    def logpdf(x):
        parts = [np.log(w) + stats.multivariate_normal(m, c).logpdf(x) for w, m, c in zip(weights, means, covs)]
        return np.logaddexp.reduce(np.stack(parts), axis=0)

    return logpdf


def test_mixture_closed_forms_bound_the_true_kl_from_grid_integration():
    rng = np.random.default_rng(6)
    for _ in range(4):
        weights, means, covs = mixture_case(rng)
        m_q, s_q = rng.normal(size=2), random_spd(rng, scale=0.2)
        true_kl = grid_kl(stats.multivariate_normal(m_q, s_q).logpdf, mixture_logpdf(weights, means, covs), m_q, 6.0)
        variational = mixture_kl(m_q, s_q, weights, means, covs, method="variational")
        weighted = mixture_kl(m_q, s_q, weights, means, covs, method="weighted")
        monte_carlo = mixture_kl(m_q, s_q, weights, means, covs, method="monte_carlo", num_samples=200_000, rng=7)
        assert true_kl <= variational + 1e-6
        assert variational <= weighted + 1e-12
        assert monte_carlo == pytest.approx(true_kl, abs=0.02 + 0.01 * true_kl)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), modes=st.integers(1, 5))
def test_variational_never_exceeds_weighted(seed, modes):
    rng = np.random.default_rng(seed)
    weights, means, covs = mixture_case(rng, modes=modes, batch=(6,))
    m_q, s_q = rng.normal(size=(6, 2)), random_spd(rng, batch=(6,), scale=0.1)
    variational = mixture_kl(m_q, s_q, weights, means, covs, method="variational")
    weighted = mixture_kl(m_q, s_q, weights, means, covs, method="weighted")
    assert np.all(variational <= weighted + 1e-9 * np.maximum(1.0, np.abs(weighted)))
    assert np.all(variational >= -1e-12)


@pytest.mark.parametrize("method", ["variational", "weighted"])
def test_one_mode_reduces_to_the_gaussian_kl(method):
    rng = np.random.default_rng(8)
    m_q, m_p = rng.normal(size=(2, 5, 2))
    s_q, s_p = random_spd(rng, batch=(5,), scale=0.2), random_spd(rng, batch=(5,))
    got = mixture_kl(m_q, s_q, np.ones((5, 1)), m_p[:, None], s_p[:, None], method=method)
    np.testing.assert_allclose(got, gaussian_kl(m_q, s_q, m_p, s_p), rtol=1e-12)


def test_monte_carlo_matches_closed_form_for_one_mode_and_is_seeded():
    rng = np.random.default_rng(9)
    m_q, m_p = rng.normal(size=(2, 2))
    s_q, s_p = random_spd(rng, scale=0.3), random_spd(rng)
    args = (m_q, s_q, np.ones(1), m_p[None], s_p[None], "monte_carlo")
    first = mixture_kl(*args, num_samples=100_000, rng=3)
    assert first == mixture_kl(*args, num_samples=100_000, rng=3)
    assert first == pytest.approx(gaussian_kl(m_q, s_q, m_p, s_p), rel=0.02)


def test_extreme_covariance_scales_stay_finite():
    # 1e-200 I passes the positive-definiteness check but its plain 2x2 determinant underflows.
    for scale in (1e-200, 1e-300, 1e150):
        got = gaussian_kl(np.zeros(2), scale * np.eye(2), np.zeros(2), 2 * scale * np.eye(2))
        assert got == pytest.approx(np.log(2.0) - 0.5, rel=1e-12)  # KL of N(0, s I) to N(0, 2 s I)


def test_nearly_normalised_weights_are_renormalised():
    args = (np.zeros(2), np.eye(2), np.array([0.5, 0.5 - 5e-7]), np.zeros((2, 2)), np.tile(np.eye(2), (2, 1, 1)))
    assert mixture_kl(*args, method="weighted") == pytest.approx(0.0, abs=1e-15)


def test_variational_ignores_zero_weight_modes():
    means = np.array([[0.0, 0.0], [50.0, 0.0]])
    covs = np.broadcast_to(np.eye(2), (2, 2, 2))
    with_dead_mode = mixture_kl(np.zeros(2), 0.1 * np.eye(2), np.array([1.0, 0.0]), means, covs)
    alone = gaussian_kl(np.zeros(2), 0.1 * np.eye(2), means[0], covs[0])
    assert with_dead_mode == pytest.approx(alone, rel=1e-12)


def test_small_sigma_q_limit_is_the_negative_log_density_minus_entropy():
    """As Sigma_q = s^2 I -> 0 the KL is ``-log p(x) - H(q)``, up to ``-0.5 s^2 tr(Hess log p(x)) + O(s^4)``.

    Checked on the Monte Carlo estimate, which is unbiased: the tolerance is 5 standard errors of the
    estimator (a false alarm has probability 5.7e-7; the seeds are fixed, so the test repeats), with the
    standard error from an independent sample of the per-sample log ratio ``log q - log p``, plus the
    size of the O(s^2) term (which also covers the O(s^4) rest): a bias above about 0.012 nats fails it.
    """
    weights = np.array([0.6, 0.4])
    means = np.array([[0.0, 0.0], [1.5, -0.5]])
    covs = np.array([np.eye(2) * 0.5, [[0.4, 0.1], [0.1, 0.3]]])
    x = np.array([0.7, 0.2])
    log_p_of = mixture_logpdf(weights, means, covs)
    log_p = log_p_of(x)
    step = 1e-4  # central second differences of log p at x: the Laplacian
    laplacian = sum((log_p_of(x + step * e) - 2 * log_p + log_p_of(x - step * e)) / step**2 for e in np.eye(2))
    num_samples = 200_000
    for std in (1e-2, 1e-3):
        s_q = std**2 * np.eye(2)
        q = stats.multivariate_normal(x, s_q)
        got = mixture_kl(x, s_q, weights, means, covs, method="monte_carlo", num_samples=num_samples, rng=0)
        draws = q.rvs(size=num_samples, random_state=1)
        standard_error = np.std(q.logpdf(draws) - log_p_of(draws), ddof=1) / np.sqrt(num_samples)
        second_order = -0.5 * std**2 * laplacian
        expected = -log_p - q.entropy() + second_order
        assert abs(got - expected) < 5 * standard_error + abs(second_order)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"cov_p": np.array([[1.0, 0.0], [0.0, -1.0]])}, "cov_p"),
        ({"cov_q": np.array([[1.0, 2.0], [2.0, 1.0]])}, "cov_q"),
        ({"mean_q": np.array([np.nan, 0.0])}, "mean_q"),
        ({"mean_p": np.zeros(3)}, "mean_p"),
        ({"mean_q": np.float64(0.0)}, "mean_q"),
    ],
)
def test_gaussian_kl_rejects_bad_input_naming_the_argument(kwargs, field):
    args = {"mean_q": np.zeros(2), "cov_q": np.eye(2), "mean_p": np.ones(2), "cov_p": np.eye(2)}
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        gaussian_kl(**args)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"weights": np.array([1.2, -0.2])}, "weights"),
        ({"weights": np.array([0.5, 0.4])}, "weights"),
        ({"weights": np.array([0.2, 0.3, 0.5])}, "weights"),
        ({"covs_p": np.array([np.eye(2), -np.eye(2)])}, "covs_p"),
        ({"means_p": np.zeros((2, 3))}, "means_p"),
        ({"method": "exact"}, "variational, weighted, monte_carlo"),
        ({"mean_q": 0.0}, "mean_q"),
        ({"weights": 1.0}, "weights"),
    ],
)
def test_mixture_kl_rejects_bad_input_naming_the_argument(kwargs, field):
    args = {
        "mean_q": np.zeros(2),
        "cov_q": np.eye(2),
        "weights": np.array([0.5, 0.5]),
        "means_p": np.zeros((2, 2)),
        "covs_p": np.broadcast_to(np.eye(2), (2, 2, 2)),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        mixture_kl(**args)

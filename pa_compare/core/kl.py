"""KL divergences between the planned state's Gaussian ``q`` and a prediction ``p``.

All functions broadcast over leading batch axes (e.g. MPPI samples x horizon steps):

- means are ``(..., d)``, covariances ``(..., d, d)``;
- a mixture carries a mode axis before ``d``: weights ``(..., G)``, means ``(..., G, d)``,
  covariances ``(..., G, d, d)``.

Methods for a Gaussian ``q`` against a mixture ``p = sum_i w_i N_i``:

- ``variational`` (default): ``-log sum_i w_i exp(-KL(q || N_i))``. Closed form and smooth. By
  Jensen's inequality on the log-sum-exp it is an upper bound on the true ``KL(q || p)`` and it is
  exact for one mode. Like the true KL it has one minimum per mode when the modes are well
  separated.
- ``weighted``: ``sum_i w_i KL(q || N_i)``, a looser upper bound. With isotropic covariances it is a
  single quadratic bowl around the weighted mean of the modes; it is what the paper's public code
  computes in expectation, and the single-agent experiment uses it (see ``docs/design.md``).
- ``monte_carlo``: ``E_q[log q(x) - log p(x)]`` estimated from samples of ``q`` with a log-sum-exp
  mixture density. Unbiased for the true KL; used to check the closed forms. All batch entries share
  the same standard normal draws (common random numbers).

Small-``Sigma_q`` limit: as ``Sigma_q -> 0`` the KL equals ``-log p(m_q)`` minus the entropy of ``q``,
so up to a constant that does not depend on the plan it is the negative log-likelihood of the
planned position under the prediction.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from pa_compare.core.validation import check_covariance, check_finite, check_positive_int, check_weights

MixtureKLMethod = Literal["variational", "weighted", "monte_carlo"]
MIXTURE_KL_METHODS: tuple[str, ...] = ("variational", "weighted", "monte_carlo")


def check_mixture_kl_method(method: str) -> str:
    """Raise ``ValueError`` listing the valid names unless ``method`` is one of them."""
    if method not in MIXTURE_KL_METHODS:
        raise ValueError(f"method: unknown mixture KL method {method!r}; valid: {', '.join(MIXTURE_KL_METHODS)}")
    return method


def gaussian_kl_quadratic_form(cov_q: np.ndarray, cov_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split ``KL(N(m_q, S_q) || N(m_p, S_p))`` into ``offset + 0.5 (m_q - m_p)^T P (m_q - m_p)``.

    The split is what makes the KL cheap inside a sampling planner: with fixed covariances only the
    quadratic part depends on the planned position.

    Args:
        cov_q: ``(..., d, d)``.
        cov_p: ``(..., d, d)``.

    Returns:
        ``(precision, offset)``: ``P = S_p^-1`` of shape ``(..., d, d)`` (broadcast) and
        ``offset = 0.5 [tr(S_p^-1 S_q) - d + ln det S_p - ln det S_q]`` of shape ``(...)``.
    """
    cov_q, cov_p = np.broadcast_arrays(np.asarray(cov_q, float), np.asarray(cov_p, float))
    dim = cov_p.shape[-1]
    precision, logdet_p = _inverse_and_logdet(cov_p)
    _, logdet_q = _inverse_and_logdet(cov_q)
    trace_term = np.einsum("...ij,...ji->...", precision, cov_q)
    offset = 0.5 * (trace_term - dim + logdet_p - logdet_q)
    return precision, offset


def _inverse_and_logdet(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and log-determinant of SPD ``(..., d, d)`` blocks.

    The planar case (every position covariance here) uses the exact 2x2 formulas: on the small
    batches of a planning step, LAPACK's per-call overhead is most of the cost.
    """
    if cov.shape[-1] == 2:
        a, b, c, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
        det = a * d - b * c
        # Extreme scales (e.g. 1e-200 I) under- or overflow the plain determinant: LAPACK then.
        if np.all(np.isfinite(det) & (det > 0)):
            inverse = np.stack((np.stack((d, -b), -1), np.stack((-c, a), -1)), -2) / det[..., None, None]
            if np.all(np.isfinite(inverse)):
                return inverse, np.log(det)
    _, logdet = np.linalg.slogdet(cov)
    return np.linalg.inv(cov), logdet


def _quadratic(precision: np.ndarray, diff: np.ndarray) -> np.ndarray:
    """``diff^T P diff`` over trailing axes: ``(..., d, d)`` and ``(..., d)`` -> ``(...)``."""
    return np.einsum("...i,...ij,...j->...", diff, precision, diff)


def _check_vector(name: str, value) -> np.ndarray:
    value = check_finite(name, np.asarray(value, dtype=float))
    if value.ndim == 0:
        raise ValueError(f"{name}: expected shape (..., d), got a scalar")
    return value


def _check_gaussian_inputs(mean_q, cov_q, mean_p, cov_p):
    mean_q = _check_vector("mean_q", mean_q)
    mean_p = _check_vector("mean_p", mean_p)
    cov_q = check_covariance("cov_q", cov_q)
    cov_p = check_covariance("cov_p", cov_p)
    dim = mean_q.shape[-1]
    for name, value in (("mean_p", mean_p), ("cov_q", cov_q), ("cov_p", cov_p)):
        if value.ndim == 0 or value.shape[-1] != dim:
            raise ValueError(f"{name}: last axis must have size d = {dim} like mean_q")
    try:
        np.broadcast_shapes(mean_q.shape, mean_p.shape, cov_q.shape[:-1], cov_p.shape[:-1])
    except ValueError as error:
        raise ValueError(f"mean_q, cov_q, mean_p, cov_p: batch shapes do not broadcast ({error})") from error
    return mean_q, cov_q, mean_p, cov_p


def gaussian_kl(mean_q: np.ndarray, cov_q: np.ndarray, mean_p: np.ndarray, cov_p: np.ndarray) -> np.ndarray:
    """``KL(N(mean_q, cov_q) || N(mean_p, cov_p))`` in nats, closed form, batched.

    Args:
        mean_q: ``(..., d)``. cov_q: ``(..., d, d)``. mean_p: ``(..., d)``. cov_p: ``(..., d, d)``.

    Returns:
        ``(...)`` the broadcast batch of divergences (>= 0).
    """
    mean_q, cov_q, mean_p, cov_p = _check_gaussian_inputs(mean_q, cov_q, mean_p, cov_p)
    precision, offset = gaussian_kl_quadratic_form(cov_q, cov_p)
    return offset + 0.5 * _quadratic(precision, mean_q - mean_p)


def _check_mixture_inputs(mean_q, cov_q, weights, means_p, covs_p):
    mean_q = _check_vector("mean_q", mean_q)
    cov_q = check_covariance("cov_q", cov_q)
    weights = _check_vector("weights", check_weights("weights", weights))
    # Accepted within a tolerance of summing to 1; renormalised so the KL never dips below 0.
    weights = weights / weights.sum(axis=-1, keepdims=True)
    means_p = check_finite("means_p", np.asarray(means_p, dtype=float))
    covs_p = check_covariance("covs_p", covs_p)
    dim = mean_q.shape[-1]
    if cov_q.shape[-1] != dim:
        raise ValueError(f"cov_q: last axes must be (d, d) = ({dim}, {dim}), got {cov_q.shape}")
    if means_p.ndim < 2 or means_p.shape[-1] != dim:
        raise ValueError(f"means_p: expected shape (..., G, {dim}), got {means_p.shape}")
    if covs_p.ndim < 3 or covs_p.shape[-1] != dim:
        raise ValueError(f"covs_p: expected shape (..., G, {dim}, {dim}), got {covs_p.shape}")
    modes = means_p.shape[-2]
    if weights.shape[-1] != modes or covs_p.shape[-3] != modes:
        raise ValueError(
            f"weights, means_p, covs_p: mode axes disagree ({weights.shape[-1]}, {modes}, {covs_p.shape[-3]})"
        )
    try:
        np.broadcast_shapes(
            mean_q.shape[:-1], cov_q.shape[:-2], weights.shape[:-1], means_p.shape[:-2], covs_p.shape[:-3]
        )
    except ValueError as error:
        raise ValueError(f"mean_q, cov_q, weights, means_p, covs_p: batch shapes do not broadcast ({error})") from error
    return mean_q, cov_q, weights, means_p, covs_p


def combine_mode_kls(mode_kls: np.ndarray, weights: np.ndarray, method: str) -> np.ndarray:
    """Combine per-mode divergences ``(..., G)`` with weights ``(..., G)`` into a mixture KL.

    Zero-weight modes are ignored by ``variational`` (their ``log w`` is ``-inf``).
    """
    if method == "weighted":
        return np.sum(weights * mode_kls, axis=-1)
    if method == "variational":
        with np.errstate(divide="ignore"):
            log_terms = np.log(weights) - mode_kls
        return -_logsumexp(log_terms, axis=-1)
    raise ValueError(f"method: {method!r} has no closed form; valid: variational, weighted")


def _logsumexp(values: np.ndarray, axis: int) -> np.ndarray:
    peak = np.max(values, axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    return np.squeeze(peak, axis=axis) + np.log(np.sum(np.exp(values - peak), axis=axis))


def gaussian_log_density(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``log N(x; mean, cov)``, batched: ``(..., d)``, ``(..., d)``, ``(..., d, d)`` -> ``(...)``."""
    dim = x.shape[-1]
    precision, logdet = _inverse_and_logdet(np.asarray(cov, dtype=float))
    quad = _quadratic(precision, x - mean)
    return -0.5 * (quad + logdet + dim * np.log(2.0 * np.pi))


def mixture_log_density(x: np.ndarray, weights: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """``log sum_i w_i N(x; mu_i, S_i)`` with a log-sum-exp: ``x`` ``(..., d)`` -> ``(...)``."""
    with np.errstate(divide="ignore"):
        log_terms = np.log(weights) + gaussian_log_density(x[..., None, :], means, covs)
    return _logsumexp(log_terms, axis=-1)


def mixture_kl(
    mean_q: np.ndarray,
    cov_q: np.ndarray,
    weights: np.ndarray,
    means_p: np.ndarray,
    covs_p: np.ndarray,
    method: MixtureKLMethod = "variational",
    *,
    num_samples: int = 4096,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray:
    """KL from a Gaussian ``q`` to a Gaussian mixture ``p``, batched.

    Args:
        mean_q: ``(..., d)``; cov_q: ``(..., d, d)``.
        weights: ``(..., G)`` non-negative, summing to 1.
        means_p: ``(..., G, d)``; covs_p: ``(..., G, d, d)``.
        method: ``variational``, ``weighted`` or ``monte_carlo`` (module docstring).
        num_samples: samples of ``q`` per batch entry for ``monte_carlo``.
        rng: generator or seed for ``monte_carlo`` (seeded by default, so results repeat).

    Returns:
        ``(...)`` divergences in nats.
    """
    check_mixture_kl_method(method)
    mean_q, cov_q, weights, means_p, covs_p = _check_mixture_inputs(mean_q, cov_q, weights, means_p, covs_p)
    if method == "monte_carlo":
        return _monte_carlo_kl(mean_q, cov_q, weights, means_p, covs_p, num_samples, rng)
    precision, offset = gaussian_kl_quadratic_form(cov_q[..., None, :, :], covs_p)
    mode_kls = offset + 0.5 * _quadratic(precision, mean_q[..., None, :] - means_p)
    return combine_mode_kls(mode_kls, weights, method)


def _monte_carlo_kl(mean_q, cov_q, weights, means_p, covs_p, num_samples, rng) -> np.ndarray:
    num_samples = check_positive_int("num_samples", num_samples)
    rng = np.random.default_rng(rng)
    batch = np.broadcast_shapes(
        mean_q.shape[:-1], cov_q.shape[:-2], weights.shape[:-1], means_p.shape[:-2], covs_p.shape[:-3]
    )
    dim = mean_q.shape[-1]
    mean_q = np.broadcast_to(mean_q, batch + (dim,))
    cov_q = np.broadcast_to(cov_q, batch + (dim, dim))
    chol = np.linalg.cholesky(cov_q)
    # Common random numbers: every batch entry uses the same standard draws, so estimates for
    # different planned positions differ by the positions, not by sampling luck (each entry is
    # still an unbiased estimate).
    standard = rng.standard_normal((num_samples,) + (1,) * len(batch) + (dim,))
    samples = mean_q + np.einsum("...ij,s...j->s...i", chol, standard)
    log_q = gaussian_log_density(samples, mean_q, cov_q)
    log_p = mixture_log_density(samples, weights, means_p, covs_p)
    return np.mean(log_q - log_p, axis=0)

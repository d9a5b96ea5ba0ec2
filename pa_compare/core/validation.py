"""Input checks that raise ``ValueError`` naming the offending field.

Every public entry point validates once at its boundary, so a bad number fails loudly instead of
turning into a silent NaN plan deep inside a batched kernel.
"""

from __future__ import annotations

import numpy as np

WEIGHT_SUM_TOLERANCE = 1e-6


def check_finite(name: str, value: np.ndarray) -> np.ndarray:
    """Raise if any entry of ``value`` is NaN or infinite."""
    value = np.asarray(value)
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return value


def check_covariance(name: str, covariance: np.ndarray, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Raise unless every trailing ``(d, d)`` block is symmetric positive definite.

    Args:
        covariance: ``(..., d, d)``.
        shape: the exact shape required, if any (e.g. ``(2, 2)`` for one planar covariance).
    """
    covariance = check_finite(name, np.asarray(covariance, dtype=float))
    if shape is not None and covariance.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {covariance.shape}")
    if covariance.ndim < 2 or covariance.shape[-1] != covariance.shape[-2]:
        raise ValueError(f"{name}: expected shape (..., d, d), got {covariance.shape}")
    if not np.allclose(covariance, np.swapaxes(covariance, -1, -2), rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name}: covariance is not symmetric")
    # All eigenvalues positive; eigvalsh is batched and reports every block at once.
    if covariance.size and np.min(np.linalg.eigvalsh(covariance)) <= 0.0:
        raise ValueError(f"{name}: covariance is not positive definite")
    return covariance


def check_weights(name: str, weights: np.ndarray) -> np.ndarray:
    """Raise unless ``weights`` (``(..., G)``) are non-negative and sum to 1 along the last axis."""
    weights = check_finite(name, np.asarray(weights, dtype=float))
    if np.any(weights < 0):
        raise ValueError(f"{name}: weights must be non-negative")
    if weights.size and not np.allclose(weights.sum(axis=-1), 1.0, atol=WEIGHT_SUM_TOLERANCE):
        raise ValueError(f"{name}: weights must sum to 1 along the mode axis")
    return weights


def check_positive(name: str, value: float) -> float:
    """Raise unless ``value`` is a finite number > 0."""
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: must be a finite number > 0, got {value}")
    return value


def check_non_negative(name: str, value: float) -> float:
    """Raise unless ``value`` is a finite number >= 0."""
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"{name}: must be a finite number >= 0, got {value}")
    return value


def check_discount(name: str, value: float) -> float:
    """Raise unless ``value`` lies in ``(0, 1]`` (a horizon discount factor)."""
    value = float(value)
    if not (0.0 < value <= 1.0):
        raise ValueError(f"{name}: must lie in (0, 1], got {value}")
    return value


def episode_steps(max_time_s: float, dt_s: float) -> int:
    """Whole simulation steps of ``dt_s`` in an episode of ``max_time_s``; raises naming ``max_time_s``
    when not even one step fits."""
    steps = int(round(max_time_s / dt_s))
    if steps < 1:
        raise ValueError(f"max_time_s: {max_time_s} s is shorter than one step of {dt_s} s")
    return steps


def check_integer(name: str, value: int, minimum: int) -> int:
    """Raise unless ``value`` is a whole number >= ``minimum`` (``2.0`` passes, ``2.5`` and NaN do not)."""
    is_whole = isinstance(value, (int, np.integer)) or (
        isinstance(value, (float, np.floating)) and np.isfinite(value) and float(value).is_integer()
    )
    if isinstance(value, bool) or not is_whole or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive_int(name: str, value: int) -> int:
    """Raise unless ``value`` is an integer >= 1."""
    return check_integer(name, value, 1)


def check_index(name: str, value: int, count: int) -> int:
    """Raise unless ``value`` is an integer index into ``count`` items."""
    if count < 1:
        raise ValueError(f"{name}: there is nothing to index (0 items)")
    is_whole = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not is_whole or not 0 <= value < count:
        raise ValueError(f"{name}: must be an integer in [0, {count - 1}], got {value!r}")
    return int(value)


def check_separation(name: str, points: np.ndarray, minimum_m: float) -> np.ndarray:
    """Raise unless every pair of the ``(N, 2)`` ``points`` is more than ``minimum_m`` apart."""
    points = check_finite(name, np.asarray(points, dtype=float))
    gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    if points.shape[0] > 1 and gaps.min() <= minimum_m:
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        raise ValueError(
            f"{name}: entries {min(i, j)} and {max(i, j)} are {gaps[i, j]:.3g} m apart, not more than "
            f"the goal tolerance {minimum_m:g} m, so reaching one would count as reaching the other"
        )
    return points


def check_planar_points(name: str, points, minimum: int) -> np.ndarray:
    """Raise unless ``points`` is a finite ``(N, 2)`` array with ``N >= minimum``; returns it as floats."""
    points = check_finite(name, np.asarray(points, dtype=float))
    if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < minimum:
        raise ValueError(f"{name}: expected shape (N, 2) with N >= {minimum}, got {points.shape}")
    return points


def check_prior(name: str, prior, count: int) -> np.ndarray:
    """Raise unless ``prior`` has ``count`` non-negative entries summing to 1 (one per candidate)."""
    prior = check_weights(name, np.asarray(prior, dtype=float))
    if prior.shape != (count,):
        raise ValueError(f"{name}: expected {count} entries (one per candidate), got {prior.shape}")
    return prior

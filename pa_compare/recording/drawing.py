"""Drawing helpers for recordings, in numpy: colours, covariance ellipses, footprints, best rollouts.

Rerun's ``Ellipses2D`` is axis-aligned only, so covariance ellipses are closed line strips computed
here; nothing in this module talks to rerun itself.
"""

from __future__ import annotations

import numpy as np

# One colour per variant (Tableau 10), reused in every view so a variant is recognisable.
VARIANT_COLOURS = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)


# One colour per goal / prediction mode; the true goal is drawn larger and labelled.
GOAL_COLOURS = np.array([[66, 133, 244], [255, 152, 0], [156, 39, 176], [0, 150, 136], [233, 30, 99]], dtype=np.uint8)


TRUE_GOAL_COLOUR = np.array([46, 204, 64], dtype=np.uint8)


# Viridis sampled at 0, 1/4, ..., 1: enough for a readable weight ramp without matplotlib.
VIRIDIS_ANCHORS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float)


AGENT_COLOUR = np.array([20, 20, 20], dtype=np.uint8)


PLAN_COLOUR = np.array([220, 20, 60], dtype=np.uint8)


def covariance_ellipse_points(
    means: np.ndarray, covariances: np.ndarray, n_sigma: float, num_points: int = 32
) -> np.ndarray:
    """Closed outlines of the ``n_sigma`` ellipses ``(p - m)^T S^-1 (p - m) = n_sigma^2``.

    ``Ellipses2D`` is axis-aligned only, so rotated ellipses are drawn as line strips from the
    eigen-decomposition ``S = V diag(l) V^T``: ``p = m + n_sigma V diag(sqrt(l)) [cos a, sin a]``.

    Args:
        means: ``(..., 2)`` centres (m).
        covariances: ``(..., 2, 2)`` symmetric positive semi-definite covariances (m^2).
        n_sigma: number of standard deviations.
        num_points: vertices per ellipse.

    Returns:
        ``(..., num_points + 1, 2)`` float32 points; the last equals the first.
    """
    means = np.asarray(means, dtype=float)
    eigenvalues, eigenvectors = np.linalg.eigh(np.asarray(covariances, dtype=float))
    # Rounding can make a zero eigenvalue slightly negative.
    semi_axes = n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))  # (..., 2)
    angles = np.linspace(0.0, 2.0 * np.pi, num_points + 1)
    angles[-1] = 0.0  # close exactly, not up to rounding of 2 pi
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (N + 1, 2)
    # offsets[..., n, i] = sum_j V[..., i, j] * semi_axes[..., j] * unit[n, j]
    offsets = np.einsum("...ij,...j,nj->...ni", eigenvectors, semi_axes, unit)
    return (means[..., None, :] + offsets).astype(np.float32)


def weight_colours(weights: np.ndarray) -> np.ndarray:
    """``(R,)`` non-negative weights -> ``(R, 4)`` uint8 RGBA on a viridis ramp of ``w / max(w)``.

    The best rollout is always yellow; normalising by the step's maximum keeps the ramp readable
    when the weights of one step are all tiny.
    """
    weights = np.nan_to_num(np.asarray(weights, dtype=float), nan=0.0)
    top = float(np.max(weights)) if weights.size else 0.0
    level = weights / top if top > 0.0 else np.zeros_like(weights)
    position = np.clip(level, 0.0, 1.0) * (len(VIRIDIS_ANCHORS) - 1)
    lower = np.minimum(np.floor(position).astype(int), len(VIRIDIS_ANCHORS) - 2)
    fraction = (position - lower)[:, None]
    rgb = (1.0 - fraction) * VIRIDIS_ANCHORS[lower] + fraction * VIRIDIS_ANCHORS[lower + 1]
    # Fainter for low weights, so the best rollouts stand out of the bundle.
    alpha = 60.0 + 195.0 * np.clip(level, 0.0, 1.0)
    return np.concatenate([rgb, alpha[:, None]], axis=-1).round().astype(np.uint8)


def best_rollouts(rollouts: np.ndarray, weights: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` highest-weight complete rollouts of one step, lowest weight first.

    Lowest first because later strips are drawn on top, so the best stay visible.

    Args:
        rollouts: ``(R, H + 1, 3)`` rollout states (rows padded with NaN are skipped).
        weights: ``(R,)`` importance weights.

    Returns:
        ``(K, H + 1, 2)`` float32 positions and their ``(K,)`` weights, ``K <= count``.
    """
    complete = np.all(np.isfinite(rollouts[..., :2]), axis=(-1, -2))
    candidates = np.flatnonzero(complete)
    # Stable sort: equal weights keep the planner's order, so recordings are reproducible.
    order = candidates[np.argsort(-weights[candidates], kind="stable")][:count][::-1]
    return rollouts[order, :, :2].astype(np.float32), np.asarray(weights[order], dtype=float)


# Shade of each variant's vehicle colours, by logging order: > 0 toward white, < 0 toward black.
VARIANT_SHADES = (0.0, 0.5, -0.35, 0.75, -0.55)


def vehicle_colours(count: int, variant_index: int = 0) -> np.ndarray:
    """``(count, 3)`` uint8: one Tableau colour per vehicle, in a lighter or darker shade per variant.

    Vehicles keep their hue in every variant (the first vehicle is blue everywhere); the shade tells
    the variants apart in the shared time-series views.
    """
    base = VARIANT_COLOURS[np.arange(count) % len(VARIANT_COLOURS)].astype(float)
    shade = VARIANT_SHADES[variant_index % len(VARIANT_SHADES)]
    target = 255.0 if shade > 0 else 0.0
    return np.round(base + abs(shade) * (target - base)).astype(np.uint8)


def footprint_outlines(corners: np.ndarray) -> np.ndarray:
    """``(..., 4, 2)`` box corners -> ``(..., 5, 2)`` float32 closed outlines (first corner repeated)."""
    corners = np.asarray(corners)
    return np.concatenate([corners, corners[..., :1, :]], axis=-2).astype(np.float32)


def footprint_fill_strips(states: np.ndarray, length_m: float, width_m: float) -> tuple[np.ndarray, float]:
    """Two-point strips along each body axis that, drawn with radius ``width / 2``, fill the box.

    The strip runs between the points ``width / 2`` inside the rear and the front bumper, so its
    round caps end at the bumpers (for a box longer than wide).

    Args:
        states: ``(..., 5)`` bicycle states (position and yaw are used).

    Returns:
        ``(..., 2, 2)`` float32 strips and the radius (m).
    """
    radius = 0.5 * width_m
    reach = max(0.5 * length_m - radius, 0.0)
    yaw = states[..., 2]
    axis = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    centre = states[..., :2]
    return np.stack([centre - reach * axis, centre + reach * axis], axis=-2).astype(np.float32), float(radius)

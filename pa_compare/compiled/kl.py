"""The road cost's per-step Gaussian KL constants, compiled: ``pa_compare.costs.road._kl_quadratic_form``
without its dozen small numpy calls, to the bit.

``tests/compiled/test_kl_tables.py`` checks the equality against the numpy expressions on random and
on replayed closed-loop covariances.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def kl_quadratic_form_2d(cov_p, planned, logdet_q, precision_out, offsets_out):
    """``(precision, offsets)`` of ``gaussian_kl_quadratic_form(Sigma_q, cov_p)`` for ``(H, 2, 2)``
    ``cov_p``, as ``pa_compare.core.kl._inverse_and_logdet``'s 2x2 formulas and the offsets' numpy
    expression compute them.

    Args:
        cov_p: ``(H, 2, 2)`` the prediction's covariances (m^2); planned: ``(H, 2, 2)`` ``Sigma_q``;
            logdet_q: ``(H,)`` its log-determinants.
        precision_out: ``(H, 2, 2)`` written: ``cov_p^-1`` (1/m^2); offsets_out: ``(H,)`` written:
            ``0.5 (tr(cov_p^-1 Sigma_q) - 2 + log det cov_p - log det Sigma_q)``.

    Returns:
        False (outputs unspecified) where the numpy code leaves the closed form for LAPACK: a
        determinant that is not finite and positive, or an inverse that is not finite. The caller
        then runs the numpy code.

    Same operations in the same order as numpy's element-wise ones (no contraction, no
    reassociation: numba's defaults); the trace ``sum_ij P_ij Q_ji`` is added in ``einsum``'s order
    for these strides, ``(P00 Q00 + P01 Q10) + (P10 Q01 + P11 Q11)``.
    """
    horizon = cov_p.shape[0]
    for k in range(horizon):
        a, b, c, d = cov_p[k, 0, 0], cov_p[k, 0, 1], cov_p[k, 1, 0], cov_p[k, 1, 1]
        det = a * d - b * c
        if not (math.isfinite(det) and det > 0.0):
            return False
        p00, p01, p10, p11 = d / det, -b / det, -c / det, a / det
        if not (math.isfinite(p00) and math.isfinite(p01) and math.isfinite(p10) and math.isfinite(p11)):
            return False
        precision_out[k, 0, 0], precision_out[k, 0, 1] = p00, p01
        precision_out[k, 1, 0], precision_out[k, 1, 1] = p10, p11
        offsets_out[k] = det  # the log below, once every determinant passed
    for k in range(horizon):
        p00, p01 = precision_out[k, 0, 0], precision_out[k, 0, 1]
        p10, p11 = precision_out[k, 1, 0], precision_out[k, 1, 1]
        q = planned[k]
        trace = (p00 * q[0, 0] + p01 * q[1, 0]) + (p10 * q[0, 1] + p11 * q[1, 1])
        offsets_out[k] = 0.5 * (trace - 2 + np.log(offsets_out[k]) - logdet_q[k])
    return True

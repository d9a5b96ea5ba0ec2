"""``pa_compare.compiled.kl``: the numpy expressions it replaces are the oracle, to the bit.

The oracle is ``_inverse_and_logdet``'s 2x2 formulas and ``_kl_quadratic_form``'s offset expression
with ``np.einsum`` for the trace, on random covariances and on a general (non-diagonal, even
non-symmetric) ``Sigma_q``, so that every product of the trace and its order of addition count.
"""

import numpy as np
import pytest

from pa_compare.compiled.kl import kl_quadratic_form_2d
from pa_compare.core.kl import _inverse_and_logdet
from pa_compare.costs.road import RoadCostConfig, _kl_quadratic_form


def numpy_quadratic_form(cov_p: np.ndarray, planned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _, logdet_q = _inverse_and_logdet(planned)
    precision, logdet_p = _inverse_and_logdet(cov_p)
    trace_term = np.einsum("...ij,...ji->...", precision, planned)
    return precision, 0.5 * (trace_term - 2 + logdet_p - logdet_q)


def random_spd(rng: np.random.Generator, horizon: int) -> np.ndarray:
    factor = rng.normal(size=(horizon, 2, 2)) * np.exp(rng.normal(size=(horizon, 1, 1)) * 2.0)
    return factor @ factor.transpose(0, 2, 1) + 1e-6 * np.eye(2)


def test_equal_to_the_numpy_expressions_on_random_covariances():
    rng = np.random.default_rng(0)
    for _ in range(500):
        cov_p = random_spd(rng, 20)
        planned = random_spd(rng, 20)
        planned[:, 0, 1] += 0.3 * rng.normal(size=20)
        expected_precision, expected_offsets = numpy_quadratic_form(cov_p, planned)
        _, logdet_q = _inverse_and_logdet(planned)
        precision, offsets = np.empty((20, 2, 2)), np.empty(20)
        assert kl_quadratic_form_2d(cov_p, planned, logdet_q, precision, offsets)
        np.testing.assert_array_equal(precision, expected_precision)
        np.testing.assert_array_equal(offsets, expected_offsets)


def test_the_road_tables_equal_the_numpy_expressions_and_fall_back_where_the_closed_form_fails():
    config = RoadCostConfig(predictability_weight=5.0)
    planned = np.broadcast_to(config.planned_covariance, (20, 2, 2))
    rng = np.random.default_rng(1)
    cov_p = random_spd(rng, 20)[:, None][:, 0]  # a strided view, as the prediction's [:H, 0]
    for got, expected in zip(_kl_quadratic_form(config, cov_p), numpy_quadratic_form(cov_p, planned)):
        np.testing.assert_array_equal(got, expected)
    tiny = np.broadcast_to(1e-200 * np.eye(2), (20, 2, 2)).copy()  # the determinant underflows: LAPACK
    precision, offsets = np.empty((20, 2, 2)), np.empty(20)
    assert not kl_quadratic_form_2d(tiny, planned, np.zeros(20), precision, offsets)
    got_precision, got_offsets = _kl_quadratic_form(config, tiny)
    np.testing.assert_allclose(got_precision, 1e200 * np.broadcast_to(np.eye(2), (20, 2, 2)), rtol=1e-12)
    assert np.all(np.isfinite(got_offsets))


@pytest.mark.parametrize("det_sign", [0.0, -1.0])
def test_a_singular_or_indefinite_covariance_is_left_to_the_numpy_code(det_sign):
    cov_p = np.broadcast_to(np.eye(2), (3, 2, 2)).copy()
    cov_p[1] = [[1.0, 1.0], [1.0, 1.0 + det_sign]]
    precision, offsets = np.empty((3, 2, 2)), np.empty(3)
    assert not kl_quadratic_form_2d(cov_p, cov_p.copy(), np.zeros(3), precision, offsets)

"""Consistency statistics of :mod:`gravnav_fg.metrics` against independent references."""

import numpy as np
import pytest
from scipy.stats import chi2

from gravnav_fg import metrics


@pytest.mark.parametrize("probability, dof", [(0.95, 2), (0.99, 1), (0.9973, 2), (0.025, 20), (0.975, 2000)])
def test_chi2_quantile_equals_scipy_stats(probability, dof):
    assert metrics.chi2_quantile(probability, dof) == chi2.ppf(probability, dof)


def test_chi2_quantile_against_table_values_and_the_exponential_case():
    # the printed chi-square tables: 3.841 (1 dof) and 5.991 (2 dof) at 0.95
    assert metrics.chi2_quantile(0.95, 1) == pytest.approx(3.841459, abs=1e-6)
    assert metrics.chi2_quantile(0.95, 2) == pytest.approx(5.991465, abs=1e-6)
    # 2 dof is the exponential distribution of mean 2: quantile -2 ln(1 - p)
    p = np.array([0.1, 0.5, 0.9973])
    assert metrics.chi2_quantile(p, 2) == pytest.approx(-2.0 * np.log1p(-p), rel=1e-12)


def test_chi2_band_of_m_runs_is_the_m_dof_band_over_m():
    lo, hi = metrics.chi2_band(2, runs=10)
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 20) / 10, chi2.ppf(0.975, 20) / 10), rel=1e-15)

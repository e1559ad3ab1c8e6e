"""First-order Gauss-Markov process: exact discretization, statistics independent of rate."""

import numpy as np
import pytest

from gravnav_fg.sensors.gauss_markov import gauss_markov

SIGMA, TAU = 2.0, 5.0


@pytest.mark.parametrize("dt", [0.5, 0.05])
def test_std_and_correlation_time_match_spec_at_two_rates(dt):
    # 25 independent sequences, 50 000 correlation times in all: statistical errors ~1 %.
    rng = np.random.default_rng(11)
    m = 25
    n = int(50_000 * TAU / dt / m)
    x = gauss_markov(n, dt, SIGMA, TAU, rng, shape=(m,))
    assert x.shape == (n, m)
    var = np.mean(x**2)
    lag = int(round(TAU / dt))
    rho = np.mean(x[lag:] * x[:-lag]) / var          # autocorrelation at lag tau: e^-1
    tau_hat = -lag * dt / np.log(rho)
    assert np.sqrt(var) == pytest.approx(SIGMA, rel=0.05)
    assert tau_hat == pytest.approx(TAU, rel=0.05)


def test_first_sample_is_stationary():
    x = gauss_markov(1, 0.01, SIGMA, TAU, np.random.default_rng(2), shape=(200_000,))
    assert x.shape == (1, 200_000)
    assert np.std(x[0]) == pytest.approx(SIGMA, rel=0.01)


def test_one_step_is_the_exact_recursion():
    # Many sequences of 2 samples: x1 = a x0 + sigma sqrt(1 - a^2) w, so
    # E[x0 x1] = a sigma^2 and var(x1 - a x0) = sigma^2 (1 - a^2).
    dt = 1.0
    a = np.exp(-dt / TAU)
    x = gauss_markov(2, dt, SIGMA, TAU, np.random.default_rng(3), shape=(400_000,))
    assert np.mean(x[0] * x[1]) == pytest.approx(a * SIGMA**2, rel=0.02)
    assert np.var(x[1] - a * x[0]) == pytest.approx(SIGMA**2 * (1 - a * a), rel=0.02)


def test_zero_sigma_gives_zeros_and_consumes_the_same_draws():
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    x = gauss_markov(100, 0.1, 0.0, TAU, r1, shape=(3,))
    gauss_markov(100, 0.1, 1.0, TAU, r2, shape=(3,))
    assert np.all(x == 0.0)
    assert r1.standard_normal() == r2.standard_normal()


def test_non_positive_tau_is_refused():
    with pytest.raises(ValueError, match="correlation time"):
        gauss_markov(10, 0.1, 1.0, 0.0, np.random.default_rng(0))

"""First-order Gauss-Markov process, discretized exactly.

The continuous process dx/dt = -x / tau + w(t), with stationary standard deviation sigma,
sampled every dt seconds obeys exactly

    x[k+1] = a x[k] + sigma sqrt(1 - a^2) w[k],    a = exp(-dt / tau),  w[k] ~ N(0, 1),

so its variance sigma^2 and autocorrelation exp(-|lag| / tau) do not depend on the sample
rate (Gelb, *Applied Optimal Estimation*, 1974, Table 3.8-1; Maybeck, *Stochastic Models,
Estimation and Control* vol. 1, 1979, section 4.9). This is the paper's gyro error eps_r
(section 1.2, Eq. (1)).
"""

import numpy as np


def gauss_markov(n, dt, sigma, tau, rng, shape=()):
    """Simulate ``n`` samples of independent first-order Gauss-Markov processes.

    The first sample is drawn from the stationary distribution N(0, sigma^2), so the
    sequence is stationary from the start. The recursion runs in ``scipy.signal.lfilter``
    (vectorized over the trailing axes).

    Parameters
    ----------
    n : int
        Number of samples (x[0] .. x[n-1]).
    dt : float
        Sample interval (s).
    sigma : float
        Stationary standard deviation (any unit; the output has the same unit).
    tau : float
        Correlation time (s), > 0.
    rng : numpy.random.Generator
        Source of randomness; exactly ``n * prod(shape)`` standard normals are drawn, also
        when ``sigma`` is zero, so other draws from ``rng`` do not depend on ``sigma``.
    shape : tuple of int
        Shape of the independent processes per sample (e.g. ``(3,)`` for a triad).

    Returns
    -------
    numpy.ndarray
        Shape ``(n,) + shape``.
    """
    from scipy.signal import lfilter  # here: scipy.signal (with scipy.stats) costs 1 s and 42 MB per process

    if not tau > 0:
        raise ValueError(f"Gauss-Markov correlation time must be > 0, got {tau!r}")
    a = np.exp(-dt / tau)
    drive = sigma * np.sqrt(-np.expm1(-2.0 * dt / tau))
    u = rng.standard_normal((n,) + tuple(shape))
    if n == 0:
        return u
    u[0] *= sigma
    u[1:] *= drive
    return lfilter([1.0], [1.0, -a], u, axis=0)

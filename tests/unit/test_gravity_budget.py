"""The map-error budget: fits recover known correlation lengths; from a map alone it comes
close to the one measured against the truth."""

import numpy as np
import pytest

from gravnav_fg.gravity import budget, error_field
from gravnav_fg.gravity.mapdb import MapDatabase


def test_gauss_markov_fit_recovers_an_ar1_sequence():
    rng = np.random.default_rng(3)
    spacing, length, sigma = 20.0, 3000.0, 2.5
    phi = np.exp(-spacing / length)
    e = np.empty(100_000)
    e[0] = sigma * rng.standard_normal()
    w = sigma * np.sqrt(1 - phi**2) * rng.standard_normal(e.size)
    for i in range(1, e.size):
        e[i] = phi * e[i - 1] + w[i]
    rms, fitted = budget.gauss_markov_fit(np.arange(e.size) * spacing, e)
    assert rms == pytest.approx(sigma, rel=0.05)
    assert fitted == pytest.approx(length, rel=0.1)


def matern_field(rng, n, spacing_m, length_m, sigma):
    """A periodic Gaussian field with the Matern nu = 1 spectrum (kappa^2 + k^2)^-2."""
    kappa = error_field.efolding_kappa_l() / length_m
    k = 2 * np.pi * np.fft.fftfreq(n, spacing_m)
    k2 = k[:, None] ** 2 + k[None, :] ** 2
    amplitude = 1.0 / (kappa**2 + k2)
    field = np.fft.ifft2(amplitude * np.fft.fft2(rng.standard_normal((n, n)))).real
    return sigma * field / field.std()


def test_isotropic_fit_recovers_a_fields_efolding_length():
    rng = np.random.default_rng(5)
    lengths = []
    for _ in range(3):
        grid = matern_field(rng, 256, 250.0, 3000.0, 3.0)
        rms, length = budget.isotropic_fit(grid, 250.0)
        assert rms == pytest.approx(3.0, rel=0.05)           # RMS about zero; the field has a sample mean
        lengths.append(length)
    assert np.mean(lengths) == pytest.approx(3000.0, rel=0.1)
    holed = grid.copy()
    holed[::7, ::5] = np.nan                  # missing values are left out, not read as zeros
    assert budget.isotropic_fit(holed, 250.0)[1] == pytest.approx(lengths[-1], rel=0.05)


def test_measured_budget_takes_the_white_error_out_and_the_table_says_what_it_is_for():
    b = budget.measured_budget(5.0, 2500.0, 0.1, 3.0)
    assert b.sigma_mgal == pytest.approx(4.0) and b.length_km == 2.5 and b.rms_mgal == 5.0
    table = budget.budget_table(b, "field", "abc")
    assert table == {"sigma_mgal": 4.0, "length_km": 2.5, "model": "field", "node_spacing_km": 0.8,
                     "map_identity": "abc"}
    assert "node_spacing_km" not in budget.budget_table(b, "along-track", "abc")


def test_resolution_budget_from_the_map_alone_is_close_to_the_truths():
    """A map made by cell-averaging a fine power-law field (as the simulator does): the budget
    estimated from the map's own grid against the error of the map's bilinear lookup on the
    true field (measured: sigma within 10 %, length within 25 %)."""
    rng = np.random.default_rng(8)
    n, fine, factor = 384, 250.0, 20                # 96 km of true field, a 5-km map cell
    k = 2 * np.pi * np.fft.fftfreq(n, fine)
    k2 = k[:, None] ** 2 + k[None, :] ** 2
    k2[0, 0] = np.inf
    truth = np.fft.ifft2(k2 ** -1.0 * np.fft.fft2(rng.standard_normal((n, n)))).real   # PSD ~ k^-4
    truth *= 20.0 / truth.std()
    cells = truth[: n - n % factor, : n - n % factor].reshape(n // factor, factor, n // factor, factor).mean((1, 3))
    step_deg = factor * fine / 111_000.0
    centres = (np.arange(n // factor) + 0.5) * step_deg
    map_db = MapDatabase(centres, centres / np.cos(np.radians(0.0)), cells)
    # the truth at the fine points inside the map's node hull, and the map's lookup there
    points = (np.arange(n) + 0.5) * fine / 111_000.0
    inside = (points >= centres[0]) & (points <= centres[-1])
    lat, lon = np.meshgrid(np.radians(points[inside]), np.radians(points[inside]), indexing="ij")
    mapped, ok = map_db.anomaly(lat, lon)
    error = np.where(ok, mapped / 1e-5, np.nan) - truth[np.ix_(inside, inside)]
    true_sigma, true_length = budget.isotropic_fit(error, fine)
    estimate = budget.resolution_budget(map_db)
    assert estimate.sigma_mgal == pytest.approx(true_sigma, rel=0.25)
    assert estimate.length_km == pytest.approx(true_length / 1e3, rel=0.35)
    with pytest.raises(ValueError, match="at least 9 x 9"):
        budget.resolution_budget(MapDatabase(centres[:5], centres[:5], cells[:5, :5]))

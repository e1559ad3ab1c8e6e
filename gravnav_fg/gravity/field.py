"""True gravity-anomaly fields: what the gravimeter senses.

A true field is any callable ``field(lat_rad, lon_rad) -> anomaly (m/s^2)``, elementwise over
numpy arrays or floats. This module provides a zero field, an analytic sum of sinusoids with an
exact gradient (for tests), a gridded field with smooth (C2 cubic B-spline) interpolation, and
the synthesis of a realistic marine free-air anomaly field as a seeded Gaussian random field.

Spectral model of :func:`synthesize_field`
------------------------------------------
The field is stationary and isotropic in metres (local metric at the centre latitude), with the
2-D power spectral density

    P(k) = C * max(k, k_c)^(-beta)   for k <= k_max,     P(k) = 0 for k > k_max,

k the radial wavenumber (cycles/m), k_c = 1 / ``corner_wavelength_km`` (flat, i.e. white, at
longer wavelengths, which bounds the size of the dominant features), k_max = 1 /
``cutoff_wavelength_km`` (no power at shorter wavelengths: the sea-surface field is smoothed by
upward continuation from the sea floor), beta = ``spectral_slope``. C is set so that the sample
standard deviation of the returned grid is exactly ``std_mgal`` (the mean is removed).
A power law is the usual description of gravity-anomaly spectra; for reference, the
Tscherning & Rapp (1974) degree-variance model (Ohio State Univ. Dept. Geodetic Science Rep. 208)
has anomaly degree variances c_n ~ 1/n at high degree, which corresponds to beta ~ 2 before its
attenuation factor s^(n+2) steepens it at wavelengths below some tens of km. The default
beta = 3 with features between about 5 and 50 km is a modelling choice, not a fit to a region.
"""

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import fft

from gravnav_fg.earth import MGAL, radii
from gravnav_fg.gravity.mapdb import MapDatabase, RegularGrid
from gravnav_fg.schema import NONNEG, POSITIVE


class ZeroField:
    """The zero anomaly field (returns zeros shaped like the broadcast inputs)."""

    def __call__(self, lat_rad, lon_rad):
        return np.zeros(np.broadcast(lat_rad, lon_rad).shape)[()]


class AnalyticField:
    """A smooth analytic anomaly field, a sum of sinusoids, with an exact gradient.

    With u = 2 pi R_M(phi0) (phi - phi0) / L_lat and v = 2 pi R_N(phi0) cos(phi0)
    (lambda - lambda0) / L_lon (local metric at the reference point),

        dg = A [ sin(u) cos(v) + 0.5 sin(2 u + v + 1) + 0.3 cos(u - 2 v) ]   (A in mGal).

    Parameters
    ----------
    amplitude_mgal : float
    wavelength_lat_km, wavelength_lon_km : float
        Base wavelengths in the north and east directions (km).
    lat0_deg, lon0_deg : float
        Reference point (phase origin and metric).
    """

    def __init__(self, amplitude_mgal, wavelength_lat_km, wavelength_lon_km, lat0_deg, lon0_deg):
        self.amplitude_mgal = float(amplitude_mgal)
        self.lat0 = np.deg2rad(lat0_deg)
        self.lon0 = np.deg2rad(lon0_deg)
        r_m, r_n = radii(self.lat0)
        self.k_lat = 2.0 * np.pi * r_m / (wavelength_lat_km * 1e3)
        self.k_lon = 2.0 * np.pi * r_n * np.cos(self.lat0) / (wavelength_lon_km * 1e3)

    def _phases(self, lat_rad, lon_rad):
        return (self.k_lat * (np.asarray(lat_rad) - self.lat0),
                self.k_lon * (np.asarray(lon_rad) - self.lon0))

    def __call__(self, lat_rad, lon_rad):
        u, v = self._phases(lat_rad, lon_rad)
        return self.amplitude_mgal * MGAL * (np.sin(u) * np.cos(v) + 0.5 * np.sin(2 * u + v + 1)
                                             + 0.3 * np.cos(u - 2 * v))

    def gradient(self, lat_rad, lon_rad):
        """Exact (d/dphi, d/dlambda) in m/s^2 per rad."""
        u, v = self._phases(lat_rad, lon_rad)
        a = self.amplitude_mgal * MGAL
        d_u = np.cos(u) * np.cos(v) + np.cos(2 * u + v + 1) - 0.3 * np.sin(u - 2 * v)
        d_v = -np.sin(u) * np.sin(v) + 0.5 * np.cos(2 * u + v + 1) + 0.6 * np.sin(u - 2 * v)
        return a * self.k_lat * d_u, a * self.k_lon * d_v


class GridField:
    """A true field given on a fine regular grid, interpolated by a C2 cubic B-spline.

    Parameters
    ----------
    lat_deg, lon_deg : array_like
        1-D ascending regular node coordinates (deg).
    values_mgal : array_like
        2-D [lat, lon] anomaly values (mGal).
    metadata : dict, optional
        Provenance (e.g. the synthesis spec).

    Notes
    -----
    Calling it returns the anomaly in m/s^2. Points outside the bicubic valid region (more than
    the node hull minus one node on each side, see :mod:`gravnav_fg.gravity.mapdb`) give NaN.
    """

    def __init__(self, lat_deg, lon_deg, values_mgal, metadata=None):
        self._grid = RegularGrid(lat_deg, lon_deg, values_mgal, source="GridField")
        self.lat_deg = np.array(lat_deg, dtype=np.float64)
        self.lon_deg = np.array(lon_deg, dtype=np.float64)
        self.values_mgal = self._grid.values
        self.metadata = dict(metadata or {})

    def __call__(self, lat_rad, lon_rad):
        return self._grid(lat_rad, lon_rad, "bicubic") * MGAL

    def as_map_database(self):
        """The same grid as a :class:`MapDatabase` (e.g. to write it with ``write_grid``)."""
        return MapDatabase(self.lat_deg, self.lon_deg, self.values_mgal, self.metadata,
                           source="GridField")


@dataclass(frozen=True)
class Region:
    """A lat/lon box (deg) a true field must cover."""

    lat_min_deg: float
    lat_max_deg: float
    lon_min_deg: float
    lon_max_deg: float


@dataclass(frozen=True)
class FieldSpec:
    """The true gravity field: a scenario's ``[field]`` table, and the parameters of
    :func:`synthesize_field` (see the module docstring for the spectrum).

    Attributes
    ----------
    kind : str
        ``"synthetic"`` (:func:`synthesize_field` over the track's region widened by
        ``margin_deg``), ``"zero"``, ``"analytic"`` (:class:`AnalyticField`: sinusoids of
        amplitude ``std_mgal`` and wavelength ``corner_wavelength_km``) or ``"grid"`` (a
        NetCDF grid file at ``path``, relative to the scenario file).
    seed : int
        Seed of ``numpy.random.default_rng``.
    std_mgal : float
        Standard deviation of the returned grid (mGal), exact.
    resolution_deg : float
        Node spacing (deg), much finer than the map.
    margin_deg : float
        How far (deg) the field extends beyond the track on each side.
    spectral_slope : float
        beta: the 2-D PSD falls as |k|^-beta between the corner and cutoff wavelengths.
    corner_wavelength_km : float
        Longest feature scale: the PSD is flat above this wavelength.
    cutoff_wavelength_km : float
        Shortest feature scale: no power below this wavelength.
    path : str
        The grid file of ``kind = "grid"``.
    """

    kind: str = field(default="synthetic", metadata={"choices": ("synthetic", "zero", "analytic", "grid")})
    seed: int = 0
    std_mgal: float = field(default=20.0, metadata=NONNEG)
    resolution_deg: float = field(default=0.005, metadata=POSITIVE)
    margin_deg: float = field(default=0.5, metadata=NONNEG)
    spectral_slope: float = field(default=3.0, metadata=POSITIVE)
    corner_wavelength_km: float = field(default=50.0, metadata=POSITIVE)
    cutoff_wavelength_km: float = field(default=2.0, metadata=POSITIVE)
    path: str = ""


def field_axes(region, resolution_deg):
    """Node axes (deg) of a field grid over ``region``: multiples of ``resolution_deg``, two
    nodes beyond the region on each side (so that the whole region is inside the bicubic
    valid zone)."""
    res = resolution_deg
    if not (region.lat_max_deg > region.lat_min_deg and region.lon_max_deg > region.lon_min_deg):
        raise ValueError(f"empty region in {region}")
    axes = []
    for lo, hi in ((region.lat_min_deg, region.lat_max_deg), (region.lon_min_deg, region.lon_max_deg)):
        k0 = int(np.floor(lo / res + 1e-9)) - 2
        k1 = int(np.ceil(hi / res - 1e-9)) + 2
        axes.append(np.round(np.arange(k0, k1 + 1) * res, 12))
    return axes


def node_spacing_m(lat_deg, resolution_deg):
    """North and east spacing (m) of a resolution_deg grid at latitude lat_deg."""
    r_m, r_n = radii(np.deg2rad(lat_deg))
    step = np.deg2rad(resolution_deg)
    return r_m * step, r_n * np.cos(np.deg2rad(lat_deg)) * step


def psd_shape(k, spec):
    """Unnormalized 2-D PSD of the synthesis, k in cycles/m (see the module docstring)."""
    k_c = 1.0 / (spec.corner_wavelength_km * 1e3)
    k_max = 1.0 / (spec.cutoff_wavelength_km * 1e3)
    return np.where(k <= k_max, np.maximum(k, k_c) ** (-spec.spectral_slope), 0.0)


def synthesize_field(spec, region):
    """Seeded FFT synthesis of a Gaussian random anomaly field (module docstring) over
    ``region`` (a :class:`Region`) with the spectrum, resolution and seed of ``spec`` (a
    :class:`FieldSpec`).

    The field is generated on a periodic grid padded by at least one corner wavelength on each
    axis (so the periodic wrap-around does not correlate opposite edges), then cropped.

    Returns
    -------
    GridField
        With ``metadata = {"field_spec": asdict(spec), "region": asdict(region)}``.
    """
    lat_deg, lon_deg = field_axes(region, spec.resolution_deg)
    lat_c = 0.5 * (lat_deg[0] + lat_deg[-1])
    dy, dx = node_spacing_m(lat_c, spec.resolution_deg)
    pad_y = int(np.ceil(spec.corner_wavelength_km * 1e3 / dy))
    pad_x = int(np.ceil(spec.corner_wavelength_km * 1e3 / dx))
    ny = fft.next_fast_len(lat_deg.size + pad_y, real=True)
    nx = fft.next_fast_len(lon_deg.size + pad_x, real=True)
    rng = np.random.default_rng(spec.seed)
    spectrum = fft.rfft2(rng.standard_normal((ny, nx)))
    ky = fft.fftfreq(ny, dy)[:, None]
    kx = fft.rfftfreq(nx, dx)[None, :]
    amp = np.sqrt(psd_shape(np.hypot(ky, kx), spec))
    amp[0, 0] = 0.0
    values = fft.irfft2(spectrum * amp, s=(ny, nx))[:lat_deg.size, :lon_deg.size]
    values = values - values.mean()
    values *= spec.std_mgal / values.std()
    return GridField(lat_deg, lon_deg, values, {"field_spec": asdict(spec), "region": asdict(region)})

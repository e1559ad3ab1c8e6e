"""Point-mass filter: a grid Bayes filter over the horizontal position offset of the log-aided SINS.

The nonlinear reference of terrain and gravity matching (Bergman, N. (1999), *Recursive
Bayesian estimation: navigation and tracking applications*, Linkoping Studies in Science and
Technology, Dissertation No. 579, ch. 5). The navigation solution without gravity, the EKF
fusing the speed log and the depth sensor only (:func:`gravnav_fg.ekf.filter.run_ekf` with
``use_gravity = false``, started with a 1-m position sigma: :func:`nominal_solution`), is the
*nominal* track; the state is the horizontal offset d = (east, north) in metres of the true
position from it, d_0 ~ N(0, P_0) with P_0 the ``[uncertainty]`` position variance. Its density lives on an N x N grid of square cells and, at
each gravimeter sample used (one per ``gravity_interval_s``, the EKF's policy):

1. **prediction**: convolution with N(0, Q), Q = P(t_j) - P(t_{j-1}) the growth of the
   nominal track's position covariance between the two samples (the dead-reckoning
   uncertainty, its increments taken as independent);
2. **update**: multiplication by the likelihood exp(-Z_g^2 / (2 R)) of the gravity residual
   Z_g of paper Eq. (3) at every grid offset (:func:`gravnav_fg.measurements.gravity_residual`,
   the EKF's and the graph's model), R = V_g^2 (:func:`gravnav_fg.noise.gravity_sigma`) plus the
   map-error variance of ``[estimator.map_error]`` if the scenario has one, inflated for its
   correlation between successive samples (:func:`likelihood_sigma`).

Before each prediction the grid is re-placed over the density's support (cells above
``mass_floor`` of the peak, widened by 4 sigma of Q, and the mean +- ``support_sigmas`` sigma):
mass is binned into a coarser grid and linearly interpolated into a finer one, so the grid
shrinks as the filter converges (down to ``min_cell_m``) and grows while it is unaided.

The track reports the nominal track plus the posterior mean offset, with the posterior
covariance (plus the nominal covariance's growth since the last sample) as position
covariance; velocity, attitude and biases are the nominal track's. ``extra["secondary_mass"]``
is the posterior mass outside the mode holding the density's peak (:func:`secondary_mass`):
the posterior counts as unimodal, and its mean and covariance as a Gaussian summary, where it
is below ``unimodal_mass`` (1 %). :func:`start_track` makes the start of the batch smoother
(``[estimator.graph] batch_init = "pmf"``) from the epoch the posterior became unimodal for
good.

**Handover** to the EKF or an online smoother (estimators ``pmf-ekf``, ``pmf-isam2``,
``pmf-fixed-lag``, :func:`run_handover`): at the first gravimeter
sample after which the posterior is unimodal and compact (its ``handover_sigmas``-sigma
ellipse's semi-major axis shorter than one map cell, the scale over which the interpolated
map's gradient, the EKF's H_g, changes), the filter's gravity information so far is summarized
as a Gaussian position fix (:func:`handover_fix`); the EKF or smoother, which has left out the
gravimeter until then, fuses that fix and goes on with the gravimeter. The decision is causal: an
online vehicle can make it.

The filter's steps import the SciPy modules they use (signal, ndimage, interpolate) themselves,
so that a handover given the filter's solution (a study's) loads none of them: 0.9 s and 40 MB
less in its worker.
"""

import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import earth, noise
from .errors import ScenarioError
from .measurements import (GRAVITY_INTERVAL_S, GravityModel, PositionFix, gravity_sample_mask,
                           map_error_model_from_scenario)
from .schema import build_dataclass
from .solution import Solution
from .start import estimator_scenario

#: The prior's region the initial grid must hold (sigmas, per axis).
PRIOR_SIGMAS = 4.0
#: Cells per prior sigma the initial grid must have at least (it must resolve the prior).
PRIOR_CELLS_PER_SIGMA = 2.0
#: Initial horizontal position sigma of the nominal track (m; :func:`nominal_solution`).
NOMINAL_POSITION_SIGMA_M = 1.0
#: Density level (relative to the peak) that separates the modes of :func:`secondary_mass`.
MODE_LEVEL = 1e-3


@dataclass(frozen=True)
class PmfConfig:
    """Point-mass filter settings; override them in the scenario's ``[estimator.pmf]`` table.

    ``grid_points``: cells per axis (the grid is square). ``half_width_m``: half-width of the
    initial grid (default ``support_sigmas`` prior sigmas); refused if it cannot hold the prior's
    :data:`PRIOR_SIGMAS`-sigma region or resolve the prior (:data:`PRIOR_CELLS_PER_SIGMA`).
    ``min_cell_m``: the finest cell the grid shrinks to. ``gravity_sigma_mgal``: the likelihood's
    sigma (default from the sensor specifications and the map-error model, module docstring).
    ``unimodal_mass`` and ``handover_sigmas``: when the posterior counts as unimodal, and when
    it is handed over to the EKF (module docstring).
    """

    grid_points: int = field(default=121, metadata={"min": 9})
    half_width_m: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    min_cell_m: float = field(default=5.0, metadata={"min": 0.0, "exclusive": True})
    support_sigmas: float = field(default=5.0, metadata={"min": PRIOR_SIGMAS})
    mass_floor: float = field(default=1e-9, metadata={"min": 0.0, "max": 1.0})
    gravity_interval_s: float = field(default=GRAVITY_INTERVAL_S, metadata={"min": 0.0})
    gravity_sigma_mgal: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    lookup: str = field(default="bilinear", metadata={"choices": ("bilinear", "bicubic")})
    unimodal_mass: float = field(default=0.01, metadata={"min": 0.0, "max": 1.0})
    handover_sigmas: float = field(default=3.0, metadata={"min": 0.0, "exclusive": True})


def pmf_config_from_scenario(scenario):
    """The ``[estimator.pmf]`` table of a scenario as a :class:`PmfConfig`."""
    return build_dataclass(PmfConfig, scenario.estimator.get("pmf", {}), scenario.source, "estimator.pmf")


@dataclass(frozen=True)
class OffsetGrid:
    """Square grid of horizontal offsets: ``n`` cells of ``cell_m`` per axis centred on
    ``center_en`` (east, north; m)."""

    center_en: np.ndarray
    cell_m: float
    n: int

    @property
    def east_m(self):
        return self.center_en[0] + (np.arange(self.n) - (self.n - 1) / 2) * self.cell_m

    @property
    def north_m(self):
        return self.center_en[1] + (np.arange(self.n) - (self.n - 1) / 2) * self.cell_m

    def points(self):
        """(east, north) offsets of every cell, each (n, n), indexed [north, east]."""
        return np.meshgrid(self.east_m, self.north_m)


def initial_grid(prior_sigma_m, config, source="<scenario>"):
    """The first grid, centred on zero offset, checked against the prior N(0, sigma^2 I).

    Raises :class:`gravnav_fg.errors.ScenarioError` naming the key when the grid cannot hold the
    prior's :data:`PRIOR_SIGMAS`-sigma region or resolve it.
    """
    half = config.half_width_m if config.half_width_m is not None else config.support_sigmas * prior_sigma_m
    if half < PRIOR_SIGMAS * prior_sigma_m:
        raise ScenarioError(source, "estimator.pmf.half_width_m",
                            f"{half:g} m cannot hold the prior's {PRIOR_SIGMAS:g}-sigma region "
                            f"({PRIOR_SIGMAS * prior_sigma_m:g} m for uncertainty.position_m = {prior_sigma_m:g})")
    cell = 2.0 * half / (config.grid_points - 1)
    if cell > prior_sigma_m / PRIOR_CELLS_PER_SIGMA:
        raise ScenarioError(source, "estimator.pmf.grid_points",
                            f"{config.grid_points} cells over +-{half:g} m are {cell:g} m wide, coarser than "
                            f"{1 / PRIOR_CELLS_PER_SIGMA:g} of the prior's sigma ({prior_sigma_m:g} m)")
    return OffsetGrid(np.zeros(2), cell, config.grid_points)


def gaussian_mass(grid, mean, cov):
    """Probability mass per cell of N(mean, cov) on ``grid``, normalized to 1."""
    east, north = grid.points()
    d = np.stack([east - mean[0], north - mean[1]], -1)
    log_p = -0.5 * np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov), d)
    p = np.exp(log_p - log_p.max())
    return p / p.sum()


def moments(grid, mass):
    """Mean (2,) and covariance (2, 2) of a cell mass array (sums to 1)."""
    east, north = grid.points()
    mean = np.array([np.sum(mass * east), np.sum(mass * north)])
    d = np.stack([east - mean[0], north - mean[1]], -1)
    return mean, np.einsum("abi,abj,ab->ij", d, d, mass)


def support_box(grid, mass, mass_floor):
    """(low (2,), high (2,)) east-north corners of the cells holding more than ``mass_floor``
    times the peak."""
    rows, cols = np.nonzero(mass > mass_floor * mass.max())
    east, north = grid.east_m, grid.north_m
    return np.array([east[cols.min()], north[rows.min()]]), np.array([east[cols.max()], north[rows.max()]])


def placed_grid(grid, mass, q_cov, config):
    """The grid for the next prediction: the support box widened by 4 sigma of the
    prediction noise ``q_cov``, united with the predicted mean +- ``support_sigmas`` sigma,
    in cells no finer than ``min_cell_m``."""
    low, high = support_box(grid, mass, config.mass_floor)
    mean, cov = moments(grid, mass)
    widen = 4.0 * np.sqrt(np.diag(q_cov)) + grid.cell_m
    reach = config.support_sigmas * np.sqrt(np.diag(cov + q_cov))
    low, high = np.minimum(low - widen, mean - reach), np.maximum(high + widen, mean + reach)
    half = 0.5 * float(np.max(high - low))
    cell = max(2.0 * half / (grid.n - 1), config.min_cell_m)
    return OffsetGrid(0.5 * (low + high), cell, grid.n)


def regrid(grid, mass, new):
    """Cell mass moved from ``grid`` to ``new``: binned where ``new`` is coarser (mass is
    kept, narrow peaks are not missed), linearly interpolated where it is finer."""
    if new.cell_m >= grid.cell_m:
        east, north = grid.points()
        edges_e = np.append(new.east_m - 0.5 * new.cell_m, new.east_m[-1] + 0.5 * new.cell_m)
        edges_n = np.append(new.north_m - 0.5 * new.cell_m, new.north_m[-1] + 0.5 * new.cell_m)
        out, _, _ = np.histogram2d(north.ravel(), east.ravel(), bins=(edges_n, edges_e), weights=mass.ravel())
    else:
        from scipy.interpolate import RegularGridInterpolator

        density = RegularGridInterpolator((grid.north_m, grid.east_m), mass, bounds_error=False, fill_value=0.0)
        east, north = new.points()
        out = density(np.stack([north, east], -1))
    total = out.sum()
    return out / total if total > 0 else out


def predict(grid, mass, q_cov):
    """Convolve the cell mass with N(0, q_cov) (a kernel sampled on the grid's cells, with
    (cell / 4)^2 added to its variance so that a rank-deficient ``q_cov`` still gives a kernel).

    Returns (mass, applied): ``applied`` False, and ``mass`` unchanged, when the kernel's
    largest sigma is below half a cell (the caller carries ``q_cov`` to the next prediction).
    """
    sigma = np.sqrt(np.max(np.linalg.eigvalsh(q_cov)))
    if sigma < 0.5 * grid.cell_m:
        return mass, False
    from scipy import signal

    half = min(int(np.ceil(4.0 * sigma / grid.cell_m)), grid.n)
    kernel_grid = OffsetGrid(np.zeros(2), grid.cell_m, 2 * half + 1)
    out = np.clip(signal.fftconvolve(mass, gaussian_mass(kernel_grid, np.zeros(2), q_cov + (0.25 * grid.cell_m) ** 2 * np.eye(2)),
                                        mode="same"), 0.0, None)
    return out / out.sum(), True


def offset_positions(lat, lon, h, grid):
    """Latitude and longitude (rad, (n, n)) of every grid offset from the nominal position."""
    r_m, r_n = earth.radii(lat)
    east, north = grid.points()
    return lat + north / (r_m + h), lon + east / ((r_n + h) * np.cos(lat))


def gravity_log_likelihood(map_db, lat, lon, h, v_e, v_n, g_meas, grid, sigma_m_s2, model):
    """Log-likelihood (n, n) of a gravimeter reading at every grid offset: -Z_g^2 / (2 sigma^2)
    (paper Eq. (3) at the offset position, the nominal velocity and height), and whether every
    offset lies on the map."""
    lat_d, lon_d = offset_positions(lat, lon, h, grid)
    z, inside = map_db.anomaly(lat_d, lon_d, method=model.lookup)
    z = z - (g_meas - earth.normal_gravity(lat_d, h) + earth.eotvos(lat_d, h, v_e, v_n))
    return -0.5 * (z / sigma_m_s2) ** 2, bool(np.all(inside))


def secondary_mass(mass, level=MODE_LEVEL):
    """Mass outside the mode holding the peak: the cells above ``level`` times the peak are
    split into 8-connected regions, and every region but the peak's counts as another mode."""
    from scipy import ndimage

    labels, n = ndimage.label(mass > level * mass.max(), structure=np.ones((3, 3)))
    if n <= 1:
        return 0.0
    peak = labels[np.unravel_index(np.argmax(mass), mass.shape)]
    return float(mass[(labels > 0) & (labels != peak)].sum() / mass.sum())


def likelihood_sigma(scenario, config, spacing_m):
    """The likelihood's sigma (m/s^2): ``gravity_sigma_mgal``, or V_g combined with the
    map-error model's sigma inflated for its correlation between samples ``spacing_m`` apart
    along the track: a first-order Gauss-Markov sequence with correlation rho between
    neighbours carries the information of independent samples of variance
    sigma^2 (1 + rho) / (1 - rho) (the long-run variance of an AR(1) sequence; Box and Jenkins
    1976, Sec. 3.2), which the white likelihood of the filter must use to stay consistent."""
    if config.gravity_sigma_mgal is not None:
        return config.gravity_sigma_mgal * earth.MGAL
    map_error = map_error_model_from_scenario(scenario)
    rho = float(map_error.transition(spacing_m)[0])
    inflation = (1.0 + rho) / max(1.0 - rho, 1e-12)
    return float(np.sqrt(noise.gravity_sigma(scenario.gravimeter, scenario.map) ** 2
                         + map_error.sigma_m_s2**2 * inflation))


def nominal_solution(stream, map_db, scenario):
    """The log-aided SINS: the scenario's EKF without gravity and map-error state, started with
    a horizontal position sigma of :data:`NOMINAL_POSITION_SIGMA_M`, so that its position
    covariance is the dead-reckoning growth alone. (With the prior's kilometres it would let
    the log's weak coupling to position, through the Earth-rate and transport-rate terms, move
    the position by hundreds of metres on noise.)"""
    from .ekf.filter import ekf_config_from_scenario, run_ekf

    config = replace(ekf_config_from_scenario(scenario), use_gravity=False, map_error_state=False)
    dead_reckoning = replace(scenario, uncertainty=replace(scenario.uncertainty, position_m=NOMINAL_POSITION_SIGMA_M))
    return run_ekf(stream, map_db, config, scenario=dead_reckoning)


def run_pmf(stream, map_db, config=None, progress=False, scenario=None):
    """Run the point-mass filter over a stream (module docstring).

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    config : PmfConfig, optional
        Defaults to the scenario's ``[estimator.pmf]`` table.
    progress : bool
        Show a progress bar.
    scenario : gravnav_fg.scenario.Scenario, optional
        As for :func:`gravnav_fg.ekf.filter.run_ekf`.

    Returns
    -------
    gravnav_fg.solution.Solution
        Track ``filtered`` at the nominal track's epochs with ``extra["secondary_mass"]`` and
        the posterior mean offset ``extra["offset_en_m"]`` (East, North m);
        ``meta["unimodal_since_s"]``: the time from which the posterior stayed unimodal to the
        end (NaN if it was not unimodal at the end). ``meta["handover"]``: the fix of :func:`handover_fix`
        as a dict (None if the posterior never became unimodal and compact).
    """
    scenario = scenario or estimator_scenario(stream)
    config = config or pmf_config_from_scenario(scenario)
    started = time.perf_counter()
    nominal = nominal_solution(stream, map_db, scenario)
    track = nominal.tracks[nominal.primary]
    prior_sigma_m = scenario.uncertainty.position_m
    grid = initial_grid(prior_sigma_m, config, scenario.source)
    p_nom = track.pos_cov_m2
    mass = gaussian_mass(grid, np.zeros(2), p_nom[0] + prior_sigma_m**2 * np.eye(2))
    model = GravityModel(lookup=config.lookup)
    t0 = stream.nav_init.t0
    keep = gravity_sample_mask(np.asarray(stream.grav_t) - t0, config.gravity_interval_s)
    grav_t, grav_g = np.asarray(stream.grav_t)[keep], np.asarray(stream.grav_g)[keep]
    spacing_m = (float(np.median(np.hypot(track.v_enu[:, 0], track.v_enu[:, 1])) * np.median(np.diff(grav_t)))
                 if len(grav_t) > 1 else np.inf)
    sigma = likelihood_sigma(scenario, config, spacing_m)
    epoch = np.clip(np.searchsorted(track.t, grav_t - 1e-9), 0, len(track.t) - 1)
    counters = {"gravity_updates": 0, "gravity_outside_map": 0, "regrids": 0}
    upd_t, upd_mean, upd_cov, upd_epoch, upd_secondary, latency = [], [], [], [], [], []
    handover = None
    pending, last = np.zeros((2, 2)), 0
    iterator = range(len(grav_t))
    if progress:
        from tqdm import tqdm
        iterator = tqdm(iterator, desc="pmf", unit="sample", mininterval=1.0)
    for j in iterator:
        tick = time.perf_counter()
        i = int(epoch[j])
        growth = p_nom[i] - p_nom[last]
        q_cov = _psd(growth + pending)
        new = placed_grid(grid, mass, q_cov, config)
        if not np.allclose([*new.center_en, new.cell_m], [*grid.center_en, grid.cell_m], rtol=0.05,
                           atol=0.5 * grid.cell_m):
            mass, grid = regrid(grid, mass, new), new
            counters["regrids"] += 1
        mass, applied = predict(grid, mass, q_cov)
        pending, last = (np.zeros((2, 2)) if applied else q_cov), i
        v_e, v_n = track.v_enu[i, 0], track.v_enu[i, 1]
        log_l, inside = gravity_log_likelihood(map_db, track.lat[i], track.lon[i], track.h[i], v_e, v_n,
                                               grav_g[j], grid, sigma, model)
        if not inside:
            counters["gravity_outside_map"] += 1
        else:
            posterior = mass * np.exp(log_l - log_l[mass > 0].max())
            if posterior.sum() > 0:
                mass = posterior / posterior.sum()
                counters["gravity_updates"] += 1
        mean, cov = moments(grid, mass)
        upd_t.append(grav_t[j])
        upd_epoch.append(i)
        upd_mean.append(mean)
        upd_cov.append(cov + pending)
        upd_secondary.append(secondary_mass(mass))
        if handover is None and inside and _compact(upd_cov[-1], upd_secondary[-1], map_db, track.lat[i], config):
            prior_predicted = prior_sigma_m**2 * np.eye(2) + p_nom[i]
            lat, lon = _moved(track.lat[i:i + 1], track.lon[i:i + 1], track.h[i:i + 1], mean[None])
            handover = {"t_s": float(grav_t[j]), "lat": float(lat[0]), "lon": float(lon[0]),
                        "cov_en_m2": _information_difference(upd_cov[-1], prior_predicted).tolist()}
        latency.append(time.perf_counter() - tick)
    out = _offset_track(track, p_nom[0] + prior_sigma_m**2 * np.eye(2), np.array(upd_epoch, int), np.reshape(upd_mean, (-1, 2)),
                        np.reshape(upd_cov, (-1, 2, 2)), np.array(upd_secondary, float))
    secondary = np.array(upd_secondary, float)
    bad = np.flatnonzero(secondary >= config.unimodal_mass)
    unimodal_since = (np.nan if len(secondary) == 0 or (len(bad) and bad[-1] == len(secondary) - 1)
                      else float(upd_t[bad[-1] + 1] if len(bad) else upd_t[0]))
    return Solution(estimator="pmf", tracks={"filtered": out}, primary="filtered", innovations={},
                    counters=counters, wall_time_s=time.perf_counter() - started,
                    update_latency_s=np.array(latency),
                    meta={"grid_points": config.grid_points, "final_cell_m": grid.cell_m,
                          "likelihood_sigma_mgal": sigma / earth.MGAL, "unimodal_since_s": unimodal_since,
                          "handover": handover})


def _compact(cov, secondary, map_db, lat, config):
    """Whether a posterior (covariance ``cov``, secondary mass ``secondary``) is unimodal and its
    ``handover_sigmas``-sigma semi-major axis shorter than one map cell at ``lat``."""
    from .metrics import map_cell_m

    major_sigma_m = np.sqrt(np.linalg.eigvalsh(cov)[-1])
    return secondary < config.unimodal_mass and config.handover_sigmas * major_sigma_m < map_cell_m(map_db, lat).min()


def _information_difference(posterior_cov, prior_cov):
    """The covariance R of the Gaussian measurement that turns ``prior_cov`` into
    ``posterior_cov``: R^-1 = P_post^-1 - P_prior^-1, its eigenvalues floored at 1e-9 of the
    largest (a direction the measurements did not inform gets a near-infinite variance)."""
    info = np.linalg.inv(posterior_cov) - np.linalg.inv(prior_cov)
    w, v = np.linalg.eigh(0.5 * (info + info.T))
    w = np.clip(w, 1e-9 * max(w[-1], 1e-30), None)
    return (v / w) @ v.T


def handover_fix(solution):
    """The point-mass filter's handover (module docstring) as a position fix, or None.

    The fix holds the gravity information the filter had at the handover sample: its mean
    position there, with covariance R, R^-1 = P^-1 - P_0^-1 (P the posterior covariance, P_0
    the prior's as the dead reckoning carries it to that time), so that a filter starting from
    the same prior and fusing the fix has the point-mass filter's covariance. Its mean is the
    posterior mean, not the Gaussian likelihood's own (R P^-1 mu, which lies arbitrarily far
    off along a direction the samples did not inform): the target's prior mean then counts
    twice, a pull of about P P_0^-1 of the distance between the two means (1 % at 4 km).

    Parameters
    ----------
    solution : gravnav_fg.solution.Solution
        Of :func:`run_pmf`.

    Returns
    -------
    gravnav_fg.measurements.PositionFix or None
    """
    handover = solution.meta.get("handover")
    if handover is None:
        return None
    return PositionFix(t_s=handover["t_s"], lat=handover["lat"], lon=handover["lon"],
                       cov_en_m2=np.array(handover["cov_en_m2"], float))


#: The estimators the point-mass filter hands over to (estimators ``pmf-<target>``).
HANDOVER_TARGETS = ("ekf", "isam2", "fixed-lag")


def run_handover(target, stream, map_db, progress=False, scenario=None, pmf=None):
    """The point-mass filter handing over to ``target`` (estimator ``pmf-<target>``; module
    docstring).

    ``target`` is one of :data:`HANDOVER_TARGETS`: the scenario's ``[estimator.ekf]`` filter or
    an online mode of the factor graph with its ``[estimator.graph]`` settings. It starts from
    the scenario's prior, leaves out the gravimeter until the handover and fuses the fix of
    :func:`handover_fix` then. ``pmf``: the point-mass filter's solution of the same stream
    with the same configuration (:func:`run_pmf`; a study's ``pmf`` run), used instead of
    running the filter again; its wall time is counted in the handover's
    (``meta["init_wall_s"]``, ``meta["start_given"]``).

    Returns
    -------
    gravnav_fg.solution.Solution
        The target's tracks, each the point-mass filter's before the handover (at the nearest
        epochs) and the target's from it on (:meth:`gravnav_fg.solution.Track.until`: where
        the point-mass filter has no such quantity, e.g. the EKF's ``sigma_state`` or the
        graph's accelerometer biases, the target's own estimate before the handover);
        ``meta["handover_s"]`` the handover time
        (NaN: none, and the solution is the point-mass filter's throughout); the target's
        counters and innovations.
    """
    from .ekf.filter import run_ekf
    from .graph import modes

    if target not in HANDOVER_TARGETS:
        raise ValueError(f"unknown handover target {target!r} (expected one of {', '.join(HANDOVER_TARGETS)})")
    scenario = scenario or estimator_scenario(stream)
    started, given = time.perf_counter(), pmf is not None
    if given:
        if pmf.estimator != "pmf" or "handover" not in pmf.meta:
            raise ValueError(f"the handover's start must be a point-mass filter solution (estimator 'pmf'); "
                             f"got {pmf.estimator!r}")
        started -= pmf.wall_time_s
    else:
        pmf = run_pmf(stream, map_db, progress=progress, scenario=scenario)
    start_meta = {"start_given": given, "init_wall_s": time.perf_counter() - started}
    fix = handover_fix(pmf)
    name = f"pmf-{target}"
    if fix is None:
        return replace(pmf, estimator=name, wall_time_s=time.perf_counter() - started,
                       meta={**pmf.meta, "handover_s": np.nan, **start_meta})
    if target == "ekf":
        after = run_ekf(stream, map_db, progress=progress, scenario=scenario, fix=fix)
    else:
        after = modes.run(stream, map_db, mode=target, progress=progress, scenario=scenario, fix=fix)
    before = replace(pmf.tracks["filtered"], extra={})
    tracks = {key: replace(before.nearest(track.t), t=track.t).until(fix.t_s, track) for key, track in after.tracks.items()}
    return replace(after, estimator=name, tracks=tracks, wall_time_s=time.perf_counter() - started,
                   update_latency_s=np.concatenate([pmf.update_latency_s, after.update_latency_s]),
                   meta={**after.meta, "handover_s": fix.t_s, "pmf_grid_points": pmf.meta["grid_points"], **start_meta})


def _psd(cov):
    """Covariances (..., 2, 2) with negative eigenvalues set to zero."""
    w, v = np.linalg.eigh(cov)
    return np.einsum("...ij,...j,...kj->...ik", v, np.clip(w, 0.0, None), v)


def _offset_track(track, prior_cov, upd_epoch, upd_mean, upd_cov, upd_secondary):
    """The nominal track moved by the latest posterior mean at each epoch, with the posterior
    covariance (``prior_cov`` before the first update) plus the nominal covariance's growth
    since."""
    k = len(track.t)
    latest = np.searchsorted(upd_epoch, np.arange(k), side="right") - 1     # -1: before the first update
    has = latest >= 0
    mean, secondary = np.zeros((k, 2)), np.zeros(k)
    base, since = np.broadcast_to(prior_cov, (k, 2, 2)).copy(), np.zeros(k, int)
    idx = latest[has]
    mean[has], base[has], since[has], secondary[has] = upd_mean[idx], upd_cov[idx], upd_epoch[idx], upd_secondary[idx]
    cov = base + _psd(track.pos_cov_m2 - track.pos_cov_m2[since])
    lat, lon = _moved(track.lat, track.lon, track.h, mean)
    return replace(track, lat=lat, lon=lon, pos_cov_m2=cov, extra={"secondary_mass": secondary, "offset_en_m": mean})


def _moved(lat, lon, h, d_en_m):
    """Latitude and longitude (rad, at heights ``h``) moved by East-North offsets ``d_en_m`` (m)."""
    r_m, r_n = earth.radii(lat)
    return lat + d_en_m[:, 1] / (r_m + h), lon + d_en_m[:, 0] / ((r_n + h) * np.cos(lat))


def start_track(solution):
    """The point-mass filter's track as a start for another estimator (the batch smoother's
    ``batch_init = "pmf"``): from ``meta["unimodal_since_s"]`` on, the filter's own track;
    before it, every epoch moved by the offset the filter had then (its earlier, multimodal
    means would put kilometre jumps into the start). Without a unimodal end, the filter's track
    unchanged.

    Parameters
    ----------
    solution : gravnav_fg.solution.Solution
        Of :func:`run_pmf`.

    Returns
    -------
    gravnav_fg.solution.Track
    """
    track = solution.tracks["filtered"]
    t_unimodal = solution.meta["unimodal_since_s"]
    if not np.isfinite(t_unimodal):
        return track
    first = int(np.searchsorted(track.t, t_unimodal))
    offset = track.extra["offset_en_m"]
    shift = np.zeros_like(offset)
    shift[:first] = offset[first] - offset[:first]
    lat, lon = _moved(track.lat, track.lon, track.h, shift)
    cov = track.pos_cov_m2.copy()
    cov[:first] = cov[first]
    return replace(track, lat=lat, lon=lon, pos_cov_m2=cov)

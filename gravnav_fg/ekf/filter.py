"""The paper's closed-loop 10-state EKF (section 1; Eqs. (1)-(8)), fed sample by sample
(:class:`Ekf`) or run on a stream file (:func:`run_ekf`, a loop over it), and its extensions
with the factor graph's model.

Three estimators share this filter (:func:`run_ekf_named`): ``ekf`` is the paper's 10 states;
``ekf-map`` adds the map-error state; ``ekf-full`` carries the factor graph's model: the
gyro biases and three accelerometer biases as random walks with the graph's densities and
priors (:func:`gravnav_fg.noise.imu_noise`, the numbers of its CombinedImuFactor), and the
map-error state whenever the scenario defines one (as the graph does). What still differs
from the graph: the EKF takes the height from the depth sensor (the graph estimates it with
depth factors), it linearizes once per update (the online graph modes too), and the
accelerometer-bias extension has no vertical-velocity state.

The SINS runs at the IMU rate; the error covariance is propagated at every event (every
``propagation_interval_s`` and every measurement epoch) with the exact transition matrix and
Van Loan's process noise (:mod:`.error_model`). Log velocity (Eqs. (6)-(8)) and gravity
(Eqs. (2)-(5)) updates come at their own rates, each gated by a chi-square test on its
normalized innovation; the Joseph form keeps the covariance symmetric positive definite.
After each update the estimated errors are fed back into the SINS (attitude, velocity,
position and the gyro Markov error) and the error state is reset to zero (closed loop).

Off the map: when the SINS position is outside the map database (or its gradient stencil),
the gravity update is skipped and counted in ``counters["gravity_outside_map"]``; the filter
continues on the log alone and resumes gravity updates when the position is back on the map.

Gravity update interval: the paper models V_g as white, but the map's representation and
production errors are correlated along the track over about 1-2 km (60-100 s at 20 m/s,
measured on the synthetic paper field), so 1-Hz gravity updates over-weight the map and drag
the Eotvos-coupled east velocity. By default one gravimeter sample is used every
``gravity_interval_s`` = 60 s (about one correlation length), which keeps the white-noise
model honest (position NEES near 2 instead of 4-9 with 1-30 s spacing on 3-h paper-nav-grade
runs; see the EKF issue note); set it to 0 to use every sample.

Faults: dropouts simply leave epochs without updates (the covariance grows on
propagation alone); outliers and steps meet the chi-square gate and are counted in
``gravity_rejected``/``log_rejected``. IMU time comes from ``stream.imu_t``, not from a
uniform count: the samples are placed on their grid t0 + m / imu_rate_hz
(:class:`gravnav_fg.imu_timeline.ImuTimeline`) and an IMU gap is bridged by mechanizing the mean
increment of the last second before it (dead reckoning on the last specific force and rate),
with the covariance propagated across the gap by the same error model plus the white-noise
equivalent of an unknown constant acceleration ``imu_gap_accel_sigma_m_s2`` and angular rate
``imu_gap_rate_sigma_deg_s`` (see :mod:`gravnav_fg.faults`); measurements inside a gap are
used as usual. The bridged time is counted in ``counters["imu_gap_s"]``.

Gyro Markov feedback: the fed-back estimate is the conditional mean of a first-order
Gauss-Markov process, so the SINS's gyro compensation decays by exp(-dt/tau) between updates;
the residual gyro error then obeys the same Markov model the filter assumes.
"""

import bisect
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from .. import earth, noise
from ..errors import ScenarioError
from ..attitude import dcm_from_quat_single
from ..measurements import (GRAVITY_INTERVAL_S, GravityModel, gravity_bin, gravity_residual,
                            log_residual_body, log_residual_enu, MapErrorModel, map_error_model_from_scenario,
                            position_fix_residual, position_jacobian_m)
from ..schema import build_dataclass
from ..sins import (X_BA, X_BG, X_H, X_LAT, X_LON, X_PA, X_Q, X_V, correct_packed, mechanize_packed, pack_state,
                    unpack_state)
from ..solution import Innovations, Solution, Track
from ..imu_timeline import ImuBuffer
from ..metrics import chi2_quantile
from ..online import TimeOrder, refuse_non_finite, run_pushed
from ..rows import RowTable
from ..start import estimator_scenario, initial_sins_state
from .error_model import (DV, EPS, N_STATES, N_STATES_ACCEL, NABLA, PHI, POS, discretize_series,
                          system_matrices_kernel)


#: Floors of the measurement sigmas, so that a noise-free sensor spec keeps S invertible.
MIN_GRAVITY_SIGMA_M_S2 = 1e-3 * earth.MGAL
MIN_LOG_SIGMA_M_S = 1e-4
#: Taylor order of the Van Loan exponential (error < 1e-13 relative for 10-s steps, tested).
TAYLOR_ORDER = 8


@dataclass(frozen=True)
class EkfConfig:
    """EKF settings; override them in the scenario's ``[estimator.ekf]`` table.

    Noise values left at ``None`` are derived from the scenario's sensor specifications by
    :mod:`gravnav_fg.noise` (the same numbers the simulator used).

    ``map_error_state``: add the map error of ``[estimator.map_error]`` as a state (see
    :func:`run_ekf`); off by default, which is the paper's 10-state filter.

    ``model``: ``"paper"``, the paper's gyro Markov states with the accelerometer bias folded
    into the level prior (:func:`initial_covariance`), or ``"full"``, gyro and accelerometer
    bias random walks with the factor graph's noise (:func:`gravnav_fg.noise.imu_noise`;
    ``markov_sigma_deg_h`` and ``markov_tau_s`` apply to the paper model only).
    """

    propagation_interval_s: float = field(default=1.0, metadata={"min": 0.0, "exclusive": True})
    lookup: str = field(default="bilinear", metadata={"choices": ("bilinear", "bicubic")})
    gradient: str = field(default="nine-point", metadata={"choices": ("nine-point", "full-plane", "spline")})
    gate_probability: float = field(default=0.9999, metadata={"min": 0.0, "max": 1.0})
    gravity_interval_s: float = field(default=GRAVITY_INTERVAL_S, metadata={"min": 0.0})
    use_gravity: bool = True
    use_log: bool = True
    gravity_sigma_mgal: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    log_sigma_m_s: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    markov_sigma_deg_h: float | None = field(default=None, metadata={"min": 0.0})
    markov_tau_s: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    imu_gap_accel_sigma_m_s2: float = field(default=0.01, metadata={"min": 0.0})
    imu_gap_rate_sigma_deg_s: float = field(default=0.01, metadata={"min": 0.0})
    map_error_state: bool = False
    model: str = field(default="paper", metadata={"choices": ("paper", "full")})


def ekf_config_from_scenario(scenario):
    """The ``[estimator.ekf]`` overrides of a scenario as an :class:`EkfConfig`."""
    return build_dataclass(EkfConfig, scenario.estimator.get("ekf", {}), scenario.source, "estimator.ekf")


@dataclass(frozen=True)
class EkfTuning:
    """Noise parameters of the filter in SI, derived from the sensor specifications."""

    q_psd: np.ndarray          # (9,) or (12,): gyro white, accel white, gyro (and accel) bias driving PSDs
    markov_sigma_rad_s: float  # initial 1-sigma of the gyro bias states
    markov_tau_s: float        # their correlation time (inf: random walk)
    gravity_sigma_m_s2: float
    log_sigma_m_s: float
    accel_bias_sigma_m_s2: float
    accel_tau_s: float | None = None  # accelerometer-bias states' correlation time; None: no such states


def tuning_from_scenario(scenario, config):
    """Filter noise from the scenario's sensor specs (:mod:`gravnav_fg.noise`) and overrides.

    Paper model: the Markov states stand for all gyro bias the filter does not know: their
    stationary sigma is the root sum of squares of bias, random constant and Markov sigma
    unless ``markov_sigma_deg_h`` overrides it. Full model: the factor graph's bias random
    walks and priors (:func:`gravnav_fg.noise.imu_noise`).
    """
    gyro, accel = scenario.imu.gyro, scenario.imu.accel
    accel_tau = None
    if config.model == "full":
        for key in ("markov_sigma_deg_h", "markov_tau_s"):
            if getattr(config, key) is not None:
                raise ScenarioError(scenario.source, f"estimator.ekf.{key}",
                                    f"{getattr(config, key)!r} applies to the paper model only; the full model "
                                    "takes the factor graph's bias noise from [imu.gyro] and [imu.accel]")
        imu = noise.imu_noise(scenario.imu)
        sigma, tau, accel_tau, accel_sigma = imu.gyro_bias_sigma, np.inf, np.inf, imu.accel_bias_sigma
        q = np.repeat([imu.gyro_psd, imu.accel_psd, imu.gyro_bias_rw_psd, imu.accel_bias_rw_psd], 3)
    else:
        sigma = (config.markov_sigma_deg_h * noise.DEG_H if config.markov_sigma_deg_h is not None
                 else noise.gyro_bias_total_sigma(gyro))
        tau = config.markov_tau_s if config.markov_tau_s is not None else noise.gyro_markov(gyro)[1]
        accel_sigma = noise.accel_bias_total_sigma(accel)
        q = np.concatenate([np.full(3, noise.gyro_white_psd(gyro)), np.full(3, noise.accel_white_psd(accel)),
                            np.full(3, 2.0 * sigma**2 / tau)])
    grav = (config.gravity_sigma_mgal * earth.MGAL if config.gravity_sigma_mgal is not None
            else noise.gravity_sigma(scenario.gravimeter, scenario.map))
    log = config.log_sigma_m_s if config.log_sigma_m_s is not None else noise.log_sigma(scenario.log)
    return EkfTuning(q, sigma, tau, max(grav, MIN_GRAVITY_SIGMA_M_S2), max(log, MIN_LOG_SIGMA_M_S),
                     accel_sigma, accel_tau)


def initial_covariance(uncertainty, lat, h, markov_sigma_rad_s, accel_bias_sigma_m_s2, accel_bias_states=False):
    """P0 (10x10, or 13x13 with ``accel_bias_states``) from the scenario's ``[uncertainty]``
    (the same the simulator draws from).

    The paper's state has no accelerometer bias: a horizontal bias b is indistinguishable
    from a level error b/g (the filter's tilt estimate absorbs it), so the level variance is
    widened by (b/g)^2 with b the accelerometer's total bias sigma. With bias states the
    level prior is the scenario's and the biases get ``accel_bias_sigma_m_s2``.
    """
    r_m, r_n = earth.radii(lat)
    arcmin = np.pi / (180.0 * 60.0)
    level = uncertainty.level_arcmin * arcmin
    if not accel_bias_states:
        level = np.hypot(level, accel_bias_sigma_m_s2 / earth.normal_gravity(lat, h))
    sig = np.array([
        level, level,
        uncertainty.heading_arcmin * arcmin,
        uncertainty.velocity_m_s, uncertainty.velocity_m_s,
        uncertainty.position_m / (r_m + h), uncertainty.position_m / ((r_n + h) * np.cos(lat)),
        markov_sigma_rad_s, markov_sigma_rad_s, markov_sigma_rad_s]
        + [accel_bias_sigma_m_s2] * (3 if accel_bias_states else 0))
    return np.diag(np.maximum(sig, 1e-12) ** 2)


@njit(cache=True)
def _propagate(x, dtheta, dv, heights, dt, q_psd, markov_tau_s, accel_tau_s, accel_states, order):
    """The SINS and error-model half of an epoch (a numba kernel): mechanize the packed state
    ``x`` (:func:`gravnav_fg.sins.pack_state`) over the increments, decay its gyro Markov
    compensation, and discretize Eq. (1) at the new state over the interval (the mean specific
    force of the interval, in ENU at the new attitude). Returns (x, Phi, Q_d)."""
    x = mechanize_packed(x, dtheta, dv, heights, dt)
    interval = dtheta.shape[0] * dt
    x[X_BG] *= np.exp(-interval * (1.0 / markov_tau_s))
    c_bn = dcm_from_quat_single(x[X_Q])
    f_body = np.zeros(3)
    for i in range(dv.shape[0]):
        f_body += dv[i]
    a, g = system_matrices_kernel(x[X_LAT], x[X_H], x[X_V], c_bn @ (f_body / interval), c_bn, markov_tau_s,
                                  accel_tau_s, accel_states)
    phi, q_d = discretize_series(a, g, q_psd, interval, order)
    return x, phi, q_d


@njit(cache=True)
def _update_kernel(x, p, h_mat, r_mat, z, gate, accel_states):
    """Chi-square-gated Joseph-form update with closed-loop feedback into the packed SINS state
    ``x`` and error-state reset (a numba kernel). Returns (x, posterior P, S, passed the gate
    (z^T S^-1 z <= gate), error-state estimate dx); gated out, x and P are unchanged and dx is
    zero. The attitude, velocity, position and gyro-bias entries of dx are fed back here, the
    accelerometer-bias entries when ``accel_states``; a map-error entry is the caller's."""
    s = h_mat @ p @ h_mat.T + r_mat
    if z @ np.linalg.solve(s, z) > gate:
        return x, p, s, False, np.zeros(p.shape[0])
    k = np.linalg.solve(s, h_mat @ p).T
    i_kh = np.eye(p.shape[0]) - k @ h_mat
    p = i_kh @ p @ i_kh.T + k @ r_mat @ k.T
    dx = k @ z
    daccel = np.zeros(3)
    if accel_states:
        daccel[:] = dx[NABLA]
    dlat, dlon = dx[POS.start], dx[POS.start + 1]
    return correct_packed(x, dx[PHI], dx[DV], dlat, dlon, dx[EPS], daccel), 0.5 * (p + p.T), s, True, dx


def _gated_update(x, p, h_mat, r_mat, z, gate, accel_bias_states):
    """:func:`_update_kernel` with its arguments as its kernel takes them."""
    return _update_kernel(x, p, h_mat, np.ascontiguousarray(r_mat, float), np.asarray(z, float), float(gate),
                          accel_bias_states)


def _covariance_layout(n_states, accel_bias_states):
    """What :class:`Ekf` records of its covariance P (n_states, n_states) at each epoch: (flat
    indices into P, {block: (its span in the recorded row, its shape)}): the variances of every
    state, then the attitude, velocity, position (lat, lon) and gyro-bias blocks (and the
    accelerometer-bias block, with those states)."""
    flat = np.arange(n_states * n_states).reshape(n_states, n_states)
    blocks = {"variance": np.diagonal(flat), "att": flat[PHI, PHI], "vel": flat[DV, DV], "pos": flat[POS, POS],
              "gyro_bias": flat[EPS, EPS], **({"accel_bias": flat[NABLA, NABLA]} if accel_bias_states else {})}
    spans, start = {}, 0
    for name, block in blocks.items():
        spans[name] = (slice(start, start + block.size), block.shape)
        start += block.size
    return np.concatenate([block.ravel() for block in blocks.values()]), spans


class Ekf:
    """The closed-loop EKF fed sample by sample (the online interface; :func:`run_ekf` is a
    loop over it).

    Push the sensors' samples with their times, in time order over all sensors (equal times
    in any order): IMU increments (:meth:`push_imu`, one or a block), log velocities,
    gravimeter readings and depth-sensor heights. The filter mechanizes and updates at
    each propagation epoch (every ``propagation_interval_s``) and each measurement epoch (a
    sample's time rounded to the IMU grid) as soon as every input for that epoch is in: the
    IMU samples up to it, every measurement within half an IMU period of it (known once a
    later sample of any sensor has arrived) and a depth sample at or after it (the SINS
    height is interpolated between depth samples). It therefore runs at most one depth
    interval behind the newest sample; :meth:`finish` processes the rest. Read the estimate
    whenever wanted: :meth:`estimate` (newest propagation epoch), :meth:`track`,
    :meth:`innovations`.

    Parameters
    ----------
    nav_init : gravnav_fg.stream.NavInit
        Start time and initial navigation state.
    imu_rate_hz : float
    log_model : str
        ``"enu"`` or ``"body"`` (:class:`gravnav_fg.stream.Stream`).
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    scenario : gravnav_fg.scenario.Scenario
        Sensor specifications, initial uncertainty and ``[estimator.*]`` tables.
    config : EkfConfig, optional
        Default the scenario's ``[estimator.ekf]`` table.
    fix : gravnav_fg.measurements.PositionFix, optional
        See :func:`run_ekf`.
    """

    def __init__(self, nav_init, imu_rate_hz, log_model, map_db, scenario, config=None, fix=None):
        self.config = config = config or ekf_config_from_scenario(scenario)
        self.map_db, self.nav_init, self.log_model, self.fix = map_db, nav_init, log_model, fix
        self.tuning = tuning = tuning_from_scenario(scenario, config)
        self.map_error = map_error_model_from_scenario(scenario) if config.map_error_state else MapErrorModel()
        self.map_error.check_map(map_db)
        self.accel_bias_states = tuning.accel_tau_s is not None
        self.n_nav = N_STATES_ACCEL if self.accel_bias_states else N_STATES   # index of the map-error state
        self.n_states = self.n_nav + (1 if self.map_error.enabled else 0)
        self.gmodel = GravityModel(config.lookup, config.gradient)
        self.rate, self.dt, self.t0 = float(imu_rate_hz), 1.0 / imu_rate_hz, float(nav_init.t0)
        self.step = max(1, int(round(config.propagation_interval_s * self.rate)))
        self.gap_accel_psd = config.imu_gap_accel_sigma_m_s2**2
        self.gap_rate_psd = np.deg2rad(config.imu_gap_rate_sigma_deg_s) ** 2
        self.p = np.zeros((self.n_states, self.n_states))
        self.p[:self.n_nav, :self.n_nav] = initial_covariance(
            scenario.uncertainty, nav_init.lat, nav_init.h, tuning.markov_sigma_rad_s, tuning.accel_bias_sigma_m_s2,
            self.accel_bias_states)
        self.m_hat = 0.0              # fed-back map error estimate (m/s^2), with a map-error model
        if self.map_error.enabled:
            self.p[self.n_nav, self.n_nav] = self.map_error.sigma_m_s2**2
        self.gate_1 = chi2_quantile(config.gate_probability, 1)
        self.gate_2 = chi2_quantile(config.gate_probability, 2)
        self.r_grav = np.array([[tuning.gravity_sigma_m_s2**2]])
        self.r_log = np.eye(2) * tuning.log_sigma_m_s**2
        self.counters = {"gravity_updates": 0, "gravity_rejected": 0, "gravity_outside_map": 0,
                         "log_updates": 0, "log_rejected": 0, "imu_gap_s": 0.0}
        if fix is not None:
            self.counters["position_fixes"] = 0
        self.x = None                 # the packed SINS state, from the first epoch on (it needs the height)
        self.k = 0                    # IMU grid index of the state
        self.order = TimeOrder()
        self.imu = ImuBuffer(self.t0, self.rate)
        self.depth_t, self.depth_h = [], []     # depth samples not yet used up
        self.logs, self.gravs = {}, {}         # pending measurements by grid index: (t, value)
        self.grav_bin = None
        self.rec_cov = _covariance_layout(self.n_states, self.accel_bias_states)
        self.rec = RowTable(t=(), x=(X_PA.start,), cov=(self.rec_cov[0].size,))   # x without its coning memory
        self.inn = {"gravity": ([], [], [], []), "log": ([], [], [], [])}
        self.latency = []
        self.started = time.perf_counter()

    # ---------------------------------------------------------------- input
    def _grid(self, t):
        return round((float(t) - self.t0) * self.rate)      # Python's round is np.rint's, half to even

    def push_imu(self, t, dtheta, dv):
        """IMU increments (rad, m/s, body frame) of the intervals ending at ``t`` (s; a scalar
        and (3,) vectors, or (N,) and (N, 3) for a block); times on the grid t0 + m / rate."""
        refuse_non_finite("IMU", t, dtheta, dv)
        self.order.check(t, "IMU")
        self.imu.push(t, dtheta, dv)
        self.order.arrive(t, "IMU")
        self._advance()

    def push_log(self, t, v):
        """A log velocity (2,) m/s at ``t`` (paper Eqs. (6)-(8)), in the stream's ``log_model``."""
        refuse_non_finite("log", t, v)
        self.order.arrive(t, "log")
        if self.config.use_log and self._grid(t) > 0:
            self.logs[self._grid(t)] = (float(t), np.asarray(v, float))
        self._advance()

    def push_gravity(self, t, g):
        """A gravimeter reading ``g`` (m/s^2) at ``t``; one every ``gravity_interval_s`` is used
        (:func:`gravnav_fg.measurements.gravity_sample_mask`)."""
        refuse_non_finite("gravimeter", t, g)
        self.order.arrive(t, "gravimeter")
        interval = self.config.gravity_interval_s
        if interval > 0:
            b = int(gravity_bin(t - self.t0, interval))
            first, self.grav_bin = b != self.grav_bin, b
        else:
            first = True
        if first and self.config.use_gravity and self._grid(t) > 0:
            self.gravs[self._grid(t)] = (float(t), float(g))
        self._advance()

    def push_depth(self, t, h):
        """A depth-sensor height ``h`` (m, up) at ``t``."""
        refuse_non_finite("depth", t, h)
        self.order.arrive(t, "depth")
        self.depth_t.append(float(t))
        self.depth_h.append(float(h))
        self._advance()

    def finish(self):
        """Process every epoch still waiting (up to the newest IMU sample; measurements after
        it are dropped) and return the :class:`gravnav_fg.solution.Solution` (see
        :func:`run_ekf`)."""
        self._advance(final=True)
        return self.solution()

    # ---------------------------------------------------------------- processing
    def _next_event(self):
        nxt = (self.k // self.step + 1) * self.step
        for pending in (self.logs, self.gravs):
            if pending:
                nxt = min(nxt, min(pending))
        return nxt

    def _advance(self, final=False):
        while True:
            k = self._next_event()
            t_k = self.t0 + k * self.dt
            if k > self.imu.last or not self.imu.ready(k, final):
                break
            if not final and (self.order.now <= t_k + 0.5 * self.dt or not (self.depth_t and self.depth_t[-1] >= t_k)):
                break
            if not self.depth_t:
                raise ValueError("no depth-sensor sample: the SINS height comes from the depth sensor")
            self._epoch(k, t_k)
        if final:
            self.logs.clear()
            self.gravs.clear()

    def _heights(self, a, b):
        times = self.t0 + np.arange(a, b + 1) * self.dt
        heights = np.interp(times, self.depth_t, self.depth_h)
        keep = max(0, bisect.bisect_right(self.depth_t, times[-1]) - 1)
        del self.depth_t[:keep], self.depth_h[:keep]
        return heights

    def _epoch(self, k, t_k):
        """Mechanize from the last epoch to grid index ``k``, propagate, update with what is
        there (log, position fix, gravity; each chi-square gated) and record."""
        tick = time.perf_counter()
        tuning, n_nav, dt = self.tuning, self.n_nav, self.dt
        k_prev = self.k
        heights = self._heights(k_prev, k)
        if self.x is None:
            self.x = pack_state(initial_sins_state(self.nav_init, heights[0]))
        dtheta, dv, n_missing, gap_weight = self.imu.take(k_prev, k)
        interval = (k - k_prev) * dt
        q_psd = tuning.q_psd
        if n_missing:
            self.counters["imu_gap_s"] += n_missing * dt
            q_psd = q_psd.copy()
            q_psd[0:3] += self.gap_rate_psd * gap_weight / interval
            q_psd[3:6] += self.gap_accel_psd * gap_weight / interval
        x, phi, q_d = _propagate(self.x, np.ascontiguousarray(dtheta, float), np.ascontiguousarray(dv, float), heights,
                                 dt, q_psd, tuning.markov_tau_s,
                                 np.nan if tuning.accel_tau_s is None else tuning.accel_tau_s, self.accel_bias_states,
                                 TAYLOR_ORDER)
        if self.map_error.enabled:
            phi, q_d, phi_m = self.map_error.augment(phi, q_d, np.hypot(*x[X_V][:2]) * interval)
            self.m_hat *= phi_m
        p = phi @ self.p @ phi.T + q_d
        self.k = k

        if k in self.logs:
            t_log, v_log = self.logs.pop(k)
            h_mat = np.zeros((2, self.n_states))
            if self.log_model == "enu":
                z = log_residual_enu(x[X_V], v_log)
                h_mat[:, DV] = np.eye(2)
            else:
                z, jac_v, jac_phi = log_residual_body(x[X_Q], x[X_V], v_log)
                h_mat[:, DV] = jac_v[:, :2]
                h_mat[:, PHI] = jac_phi
            x, p, s, accepted, dx = _gated_update(x, p, h_mat, self.r_log, z, self.gate_2, self.accel_bias_states)
            if self.map_error.enabled:         # the log moves m through its correlation with position
                self.m_hat += dx[n_nav]
            self.counters["log_updates" if accepted else "log_rejected"] += 1
            for lst, val in zip(self.inn["log"], (t_log, z, s, accepted)):
                lst.append(val)
        fix = self.fix
        if fix is not None and self.counters["position_fixes"] == 0 and t_k >= fix.t_s - 0.5 * dt:
            h_mat = np.zeros((2, self.n_states))
            h_mat[:, POS] = position_jacobian_m(x[X_LAT], x[X_H])
            z = position_fix_residual(x[X_LAT], x[X_LON], x[X_H], fix)
            x, p, _, _, dx = _gated_update(x, p, h_mat, fix.cov_en_m2, z, np.inf, self.accel_bias_states)
            if self.map_error.enabled:
                self.m_hat += dx[n_nav]
            self.counters["position_fixes"] += 1
        grav = self.gravs.pop(k, None)
        if grav is not None and (fix is None or grav[0] > fix.t_s + 0.5 * dt):
            t_grav, g_meas = grav
            v_e, v_n = x[X_V][:2]
            z, jac, inside = gravity_residual(self.map_db, float(x[X_LAT]), float(x[X_LON]), float(x[X_H]), v_e, v_n,
                                              g_meas, self.gmodel)
            if not inside:
                self.counters["gravity_outside_map"] += 1
            else:
                h_mat = np.zeros((1, self.n_states))
                h_mat[0, 3:7] = jac
                if self.map_error.enabled:
                    h_mat[0, n_nav] = 1.0
                    z -= self.m_hat
                x, p, s, accepted, dx = _gated_update(x, p, h_mat, self.r_grav, np.array([z]), self.gate_1,
                                                      self.accel_bias_states)
                if self.map_error.enabled:
                    self.m_hat += dx[n_nav]
                self.counters["gravity_updates" if accepted else "gravity_rejected"] += 1
                for lst, val in zip(self.inn["gravity"], (t_grav, z, s, accepted)):
                    lst.append(val)
        self.x, self.p = x, p
        self.latency.append(time.perf_counter() - tick)
        if k % self.step == 0:
            self._record(t_k)

    def _record(self, t):
        self.rec.append(t=t, x=self.x[:X_PA.start], cov=self.p.ravel()[self.rec_cov[0]])

    @property
    def state(self):
        """The SINS state (:class:`gravnav_fg.sins.SinsState`) at the newest epoch; None before the first."""
        return None if self.x is None else unpack_state(self.x)

    # ---------------------------------------------------------------- output
    def track(self, start=0):
        """The filtered track from propagation epoch ``start`` (0: all so far; -1: the newest)."""
        part = self.rec.columns(start)
        x, cov = part["x"], part["cov"]
        blocks = {name: cov[:, span].reshape(len(cov), *shape) for name, (span, shape) in self.rec_cov[1].items()}
        jpos = position_jacobian_m(x[:, X_LAT], x[:, X_H])
        return Track(t=part["t"], lat=x[:, X_LAT], lon=x[:, X_LON], h=x[:, X_H], v_enu=x[:, X_V], q_bn=x[:, X_Q],
                     att_cov_rad2=blocks["att"], vel_cov_m2_s2=blocks["vel"],
                     pos_cov_m2=jpos @ blocks["pos"] @ np.swapaxes(jpos, 1, 2),
                     gyro_bias_rad_s=x[:, X_BG], gyro_bias_cov_rad2_s2=blocks["gyro_bias"],
                     accel_bias_m_s2=x[:, X_BA] if self.accel_bias_states else None,
                     accel_bias_cov_m2_s4=blocks.get("accel_bias"), extra={"sigma_state": np.sqrt(blocks["variance"])})

    def recorded(self):
        """{track name: epochs recorded so far} (the one track, ``filtered``)."""
        return {"filtered": len(self.rec)}

    def track_rows(self, name, start):
        """Track ``name`` (``filtered``) from epoch ``start`` on."""
        return self.track(start)

    def estimate(self):
        """The newest propagation epoch's estimate (a one-epoch :class:`Track`; empty before the
        first)."""
        return self.track(-1)

    def innovations(self):
        """Gravity and log innovations so far: {kind: :class:`gravnav_fg.solution.Innovations`}."""
        out = {}
        for kind, dim in (("gravity", 1), ("log", 2)):
            t_i, z_i, s_i, a_i = self.inn[kind]
            out[kind] = Innovations(t=np.array(t_i, float), z=np.array(z_i, float).reshape(-1, dim),
                                    s=np.array(s_i, float).reshape(-1, dim, dim), accepted=np.array(a_i, bool))
        return out

    def solution(self):
        """Everything so far as a :class:`gravnav_fg.solution.Solution` (see :func:`run_ekf`)."""
        cfg = self.config
        name = "ekf-full" if self.accel_bias_states else "ekf-map" if self.map_error.enabled else "ekf"
        return Solution(estimator=name, tracks={"filtered": self.track()}, primary="filtered",
                        innovations=self.innovations(), counters=dict(self.counters),
                        wall_time_s=time.perf_counter() - self.started, update_latency_s=np.array(self.latency),
                        meta={"lookup": cfg.lookup, "gradient": cfg.gradient, "model": cfg.model,
                              "states": self.n_states})


def run_ekf(stream, map_db, config=None, progress=False, scenario=None, fix=None):
    """Run the closed-loop EKF over a stream: every sample pushed into an :class:`Ekf`.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
        Sensor data.
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
        The on-board gravity map database.
    config : EkfConfig, optional
        Defaults to the scenario's ``[estimator.ekf]`` table.
    progress : bool
        Show a progress bar.
    scenario : gravnav_fg.scenario.Scenario, optional
        Sensor specifications, initial uncertainty and ``[estimator.*]`` tables; default the
        stream's own (:func:`gravnav_fg.start.estimator_scenario`).
    fix : gravnav_fg.measurements.PositionFix, optional
        A horizontal position measurement handed over by another estimator (the point-mass
        filter's gravity information, :func:`gravnav_fg.pmf.handover_fix`): applied, ungated,
        at the first propagation epoch at or after ``fix.t_s``; the gravity samples up to
        ``fix.t_s`` are left out (they are in the fix).

    Returns
    -------
    gravnav_fg.solution.Solution
        Track ``filtered`` (posterior at each propagation epoch) with the 1-sigma of every
        state in ``extra["sigma_state"]``, the fed-back body-frame bias estimates and their
        covariances (the accelerometer's only with accelerometer-bias states), gravity and log
        innovations, gating counters.

    Notes
    -----
    With ``config.model == "full"`` the state has 13 entries, the accelerometer biases after
    the paper's 10 (:mod:`.error_model`). With a map-error model (``[estimator.map_error]``,
    :class:`gravnav_fg.measurements.MapErrorModel`; not in the paper) the state gets one more
    entry, the map error m (m/s^2): Z_g = H_g dx + m + V_g. Like the gyro Markov error it is
    fed back (into the estimate ``m_hat`` the gravity residual is corrected by) and reset; it
    is propagated over the distance travelled, phi = exp(-|v_h| dt / L).
    """
    scenario = scenario or estimator_scenario(stream)
    filt = Ekf(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db, scenario, config, fix)
    return run_pushed(filt, stream, "ekf" if progress else None)


def run_ekf_named(name, stream, map_db, scenario, progress=False):
    """Entry point of :func:`gravnav_fg.estimators.run_estimator`: ``"ekf"`` is the scenario's
    ``[estimator.ekf]`` configuration, ``"ekf-map"`` the same with ``map_error_state`` on,
    ``"ekf-full"`` the same with the full model and the map-error state whenever the scenario
    defines one (the factor graph's model)."""
    config = ekf_config_from_scenario(scenario)
    if name == "ekf-full":
        config = replace(config, model="full", map_error_state=map_error_model_from_scenario(scenario).enabled)
    elif name == "ekf-map":
        if not map_error_model_from_scenario(scenario).enabled:
            raise ScenarioError(scenario.source, "estimator.map_error.sigma_mgal",
                                "the 'ekf-map' estimator needs a map-error model (sigma_mgal > 0)")
        config = replace(config, map_error_state=True)
    return run_ekf(stream, map_db, config, progress=progress, scenario=scenario)

"""The graph builder shared by every smoother mode.

Keyframes every ``dt_kf_s`` seconds (a whole number of IMU samples) carry a pose X(k)
(``gtsam.Pose3``: C_b^e, r^e), an ECEF velocity V(k) and an IMU bias B(k). Consecutive
keyframes are linked by a ``CombinedImuFactor`` (preintegration with bias random walk,
:mod:`.preintegration`) whose gravitation is taken at the interval's midpoint predicted from
the current estimate of the interval's start, at the depth sensor's height. Measurements are
attached to the nearest keyframe; several readings of one kind at a keyframe are averaged
(sigma / sqrt(n)). Priors on X(0), V(0), B(0) come from the scenario's ``[uncertainty]``
(the EKF's) and the sensor specifications (:mod:`gravnav_fg.noise`).

With a map-error model (``[estimator.map_error]``, :class:`gravnav_fg.measurements.MapErrorModel`)
keyframe 0 and every keyframe with a gravimeter sample carry the map error M(k), linked to the
previous one by the Gauss-Markov transition over the distance travelled between them, and the
gravity factors read Z_g - M(k). (M only where it is observed: one M per keyframe makes the
fixed-lag update several times slower.)

Measurement factors are made as Python custom factors (:mod:`.factors`). The online modes put
them into ISAM2 as they are, so that relinearization re-evaluates their Jacobians at the new
linearization point (``linearization = "relinearize"``), or frozen once at the keyframe's
prediction into native linear factors (``"once"``); the batch mode's Gauss-Newton iterations
linearize them at each iterate (see :mod:`.modes`).
"""

from dataclasses import dataclass, field

import gtsam
import numpy as np

from .. import earth, measurements, noise
from ..imu_timeline import ImuTimeline
from ..attitude import dcm_from_quat, skew
from ..measurements import GravityModel
from ..schema import build_dataclass
from ..solution import Track
from . import factors, preintegration as pre

ARCMIN = np.pi / (180.0 * 60.0)


def X(k):
    """Pose key of keyframe k."""
    return gtsam.symbol("x", k)


def V(k):
    """Velocity key of keyframe k."""
    return gtsam.symbol("v", k)


def B(k):
    """IMU bias key of keyframe k."""
    return gtsam.symbol("b", k)


def M(k):
    """Map-error key of keyframe k (a 1-vector, m/s^2; only with a map-error model)."""
    return gtsam.symbol("m", k)


@dataclass(frozen=True)
class GraphConfig:
    """Smoother settings; override them in the scenario's ``[estimator.graph]`` table.

    Noise values left at ``None`` come from the sensor specifications (:mod:`gravnav_fg.noise`);
    every sigma is at least its ``*_floor`` so that error-free specifications still give
    finite information.

    ``linearization``: how the online modes linearize: ``"once"`` (default) freezes every
    measurement factor at the keyframe's prediction (:func:`.factors.freeze`) and runs ISAM2
    without relinearization, as the EKF linearizes each measurement once; ``"relinearize"``
    runs ISAM2 with relinearization, the measurement factors in the graph as custom factors
    whose Jacobians GTSAM re-evaluates at each new linearization point (see :mod:`.modes` for
    why ``"once"`` is the default).

    ``relinearize_*``: ISAM2 relinearizes a variable when a component of its update exceeds the
    threshold of its kind (Pose3 rotation and translation tangent, velocity, accelerometer and
    gyro bias; the map-error state is never relinearized: every factor on it is linear in it),
    checked every ``relinearize_skip`` updates where the update reached (GTSAM's partial
    relinearization check). Tighter thresholds relinearize long stretches of the trajectory at
    every heading correction: on paper-as-printed (10 deg/h gyros) 1e-3 rad, 1 m, 0.01 m/s at
    every update made the ``isam2`` mode 16 times slower.

    ``robust``: robust kernel on the gravity and log factors (``"none"``, ``"huber"`` or
    ``"cauchy"``; threshold ``robust_k`` sigmas, default :data:`.factors.ROBUST_KERNELS`). With
    frozen factors the kernel's weight is taken at the linearization point's residual.

    ``batch_init``: the batch's start: the fixed-lag solution, dead reckoning, or the point-mass
    filter's start track (:func:`gravnav_fg.pmf.start_track`; for large initial position errors).

    ``batch_iterations``, ``batch_relative_decrease``: the batch's Gauss-Newton iterations stop
    when a step decreases the nonlinear error by less than ``batch_relative_decrease`` of it
    (converged) or after ``batch_iterations`` (not converged; see :func:`.modes.run_batch`).

    ``gravity_interval_s``: one gravimeter sample is used per interval (the first of each
    bin, 0 = every sample), the EKF's policy: the map's representation and production errors
    are correlated along the track over 1-2 km, so 1-Hz gravity factors with a white-noise
    model over-weight the map (measured: with every sample the fixed-lag position error
    grows to 2x the log-only error over 15 min; see the EKF's module docstring).

    ``covariance_stride``: marginal covariances (the tracks' 1-sigma and position
    covariance) every N keyframes and at the last one, NaN in between; 1 = every keyframe at
    about twice the fixed-lag cost (see :mod:`.modes`).

    ``innovations``: the online modes record gravity and log innovations
    (:class:`.modes.InnovationRecorder`).

    ``fixed_lag_rebase_s``: the fixed-lag smoother is rebuilt from its own factors this often,
    which keeps its memory flat over long runs (:meth:`.modes._FixedLag.rebase`).

    ``map_error_state``: carry the map error of the scenario's ``[estimator.map_error]`` table
    (if it gives one) as a state of the gravity keyframes (see the module docstring).
    """

    dt_kf_s: float = field(default=1.0, metadata={"min": 0.0, "exclusive": True})
    gravity_interval_s: float = field(default=measurements.GRAVITY_INTERVAL_S, metadata={"min": 0.0})
    lag_s: float = field(default=60.0, metadata={"min": 0.0, "exclusive": True})
    lookup: str = field(default="bilinear", metadata={"choices": ("bilinear", "bicubic")})
    gradient: str = field(default="nine-point", metadata={"choices": ("nine-point", "full-plane", "spline")})
    use_gravity: bool = True
    use_log: bool = True
    use_depth: bool = True
    linearization: str = field(default="once", metadata={"choices": ("relinearize", "once")})
    relinearize_rotation_rad: float = field(default=1e-2, metadata={"min": 0.0, "exclusive": True})
    relinearize_position_m: float = field(default=10.0, metadata={"min": 0.0, "exclusive": True})
    relinearize_velocity_m_s: float = field(default=0.1, metadata={"min": 0.0, "exclusive": True})
    relinearize_accel_bias_m_s2: float = field(default=1e-3, metadata={"min": 0.0, "exclusive": True})
    relinearize_gyro_bias_rad_s: float = field(default=1e-5, metadata={"min": 0.0, "exclusive": True})
    relinearize_skip: int = field(default=10, metadata={"min": 1})
    robust: str = field(default="none", metadata={"choices": ("none", "huber", "cauchy")})
    robust_k: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    gravity_sigma_mgal: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    log_sigma_m_s: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    depth_sigma_m: float | None = field(default=None, metadata={"min": 0.0, "exclusive": True})
    gravity_sigma_floor_mgal: float = field(default=0.01, metadata={"min": 0.0, "exclusive": True})
    log_sigma_floor_m_s: float = field(default=1e-3, metadata={"min": 0.0, "exclusive": True})
    depth_sigma_floor_m: float = field(default=1e-3, metadata={"min": 0.0, "exclusive": True})
    height_sigma_floor_m: float = field(default=0.01, metadata={"min": 0.0, "exclusive": True})
    batch_init: str = field(default="fixed-lag", metadata={"choices": ("fixed-lag", "dead-reckoning", "pmf")})
    batch_iterations: int = field(default=50, metadata={"min": 1})
    batch_relative_decrease: float = field(default=1e-6, metadata={"min": 0.0, "exclusive": True})
    covariance_stride: int = field(default=10, metadata={"min": 1})
    innovations: bool = True
    fixed_lag_rebase_s: float = field(default=3600.0, metadata={"min": 0.0, "exclusive": True})
    map_error_state: bool = True


def graph_config_from_scenario(scenario, **overrides):
    """The ``[estimator.graph]`` table of a scenario as a :class:`GraphConfig` (plus keyword
    overrides, e.g. ``lag_s`` from the command line)."""
    table = dict(scenario.estimator.get("graph", {}))
    table.update({k: v for k, v in overrides.items() if v is not None})
    return build_dataclass(GraphConfig, table, scenario.source, "estimator.graph")


def _per_keyframe(kf, n_kf, values):
    """Sum and count of ``values`` (J, ...) per keyframe index ``kf`` (J,) in [0, n_kf)."""
    ok = (kf >= 0) & (kf < n_kf)
    kf, values = kf[ok], np.asarray(values, float)[ok]
    count = np.bincount(kf, minlength=n_kf)
    flat = values.reshape(len(kf), -1)
    sums = np.stack([np.bincount(kf, weights=flat[:, i], minlength=n_kf) for i in range(flat.shape[1])], -1)
    return sums.reshape((n_kf,) + values.shape[1:]), count


@dataclass
class KeyframeData:
    """Stream data arranged per keyframe (K keyframes, k = 0..K-1).

    ``log_v`` (K, 2), ``grav_g`` (K,), ``depth_h`` (K,) are means of the readings nearest
    each keyframe (NaN where none); ``*_n`` their counts. ``height_mid`` (K-1,) is the depth
    sensor's height interpolated at each interval's midpoint (NaN without depth data).
    """

    t: np.ndarray
    step: int
    log_v: np.ndarray
    log_n: np.ndarray
    grav_g: np.ndarray
    grav_n: np.ndarray
    depth_h: np.ndarray
    depth_n: np.ndarray
    height_mid: np.ndarray


def keyframe_data(stream, dt_kf_s, gravity_interval_s=0.0):
    """Arrange a stream's measurements per keyframe (see :class:`KeyframeData`), using one
    gravimeter sample per ``gravity_interval_s``
    (:func:`gravnav_fg.measurements.gravity_sample_mask`)."""
    rate = stream.imu_rate_hz
    step = max(1, int(round(dt_kf_s * rate)))
    timeline = ImuTimeline(stream.imu_t, stream.nav_init.t0, rate, source=stream.source)
    n_kf = timeline.n // step + 1
    t0 = stream.nav_init.t0
    t = t0 + np.arange(n_kf) * step / rate

    def nearest(times):
        return np.rint(np.rint((np.asarray(times) - t0) * rate) / step).astype(np.int64)

    def mean(times, values):
        sums, count = _per_keyframe(nearest(times), n_kf, values)
        with np.errstate(invalid="ignore", divide="ignore"):
            return sums / (count.reshape((-1,) + (1,) * (sums.ndim - 1))), count

    log_v, log_n = mean(stream.log_t, np.asarray(stream.log_v, float).reshape(-1, 2))
    keep = measurements.gravity_sample_mask(np.asarray(stream.grav_t) - t0, gravity_interval_s)
    grav_g, grav_n = mean(np.asarray(stream.grav_t)[keep], np.asarray(stream.grav_g)[keep])
    depth_h, depth_n = mean(stream.depth_t, stream.depth_h)
    t_mid = 0.5 * (t[1:] + t[:-1])
    height_mid = (np.interp(t_mid, stream.depth_t, stream.depth_h) if len(stream.depth_t)
                  else np.full(len(t_mid), np.nan))
    return KeyframeData(t, step, log_v, log_n, grav_g, grav_n, depth_h, depth_n, height_mid)


class GraphBuilder:
    """Makes the factors and initial values of one stream's graph.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    scenario : gravnav_fg.scenario.Scenario
        Supplies the sensor specifications and the initial uncertainty.
    config : GraphConfig
    fix : gravnav_fg.measurements.PositionFix, optional
        A horizontal position fix handed over by another estimator (the point-mass filter's,
        :func:`gravnav_fg.pmf.handover_fix`): a factor at the keyframe nearest ``fix.t_s``;
        the gravimeter readings up to that keyframe are left out (they are in the fix).
    """

    def __init__(self, stream, map_db, scenario, config, fix=None):
        self.stream, self.map_db, self.scenario, self.config = stream, map_db, scenario, config
        self.kf = keyframe_data(stream, config.dt_kf_s, config.gravity_interval_s)
        self.timeline = ImuTimeline(stream.imu_t, stream.nav_init.t0, stream.imu_rate_hz,
                                    source=stream.source)
        self.n_kf = len(self.kf.t)
        self.imu = noise.imu_noise(scenario.imu)
        self.dt_imu = 1.0 / stream.imu_rate_hz
        self.gravity_model = GravityModel(config.lookup, config.gradient)
        self.map_error = (measurements.map_error_model_from_scenario(scenario) if config.map_error_state
                          else measurements.MapErrorModel())
        #: keyframes holding a map-error state, and for each keyframe the last such one <= it
        self.map_error_kf = (self.kf.grav_n > 0) & self.map_error.enabled
        self.map_error_kf[0] = self.map_error.enabled
        self.map_error_head = np.maximum.accumulate(np.where(self.map_error_kf, np.arange(self.n_kf), 0))
        cfg = config
        grav = (cfg.gravity_sigma_mgal * earth.MGAL if cfg.gravity_sigma_mgal is not None
                else noise.gravity_sigma(scenario.gravimeter, scenario.map))
        self.gravity_sigma = max(grav, cfg.gravity_sigma_floor_mgal * earth.MGAL)
        log = cfg.log_sigma_m_s if cfg.log_sigma_m_s is not None else noise.log_sigma(scenario.log)
        self.log_sigma = max(log, cfg.log_sigma_floor_m_s)
        depth = cfg.depth_sigma_m if cfg.depth_sigma_m is not None else noise.depth_sigma(scenario.depth)
        self.depth_sigma = max(depth, cfg.depth_sigma_floor_m)
        self.counters = {"gravity_factors": 0, "gravity_outside_map": 0, "log_factors": 0, "depth_factors": 0,
                         "solver_restarts": 0, "solver_regularized": 0, "step_halvings": 0}
        self.fix = fix
        if fix is not None:
            self.fix_kf = int(np.clip(np.rint((fix.t_s - self.kf.t[0]) / config.dt_kf_s), 0, self.n_kf - 1))
            self.counters["position_fixes"] = 0

    def state_keys(self, k):
        """Keys the estimate at keyframe k needs: X, V, B and, with a map-error model, the
        latest map error M(j), j <= k (the fixed-lag smoother keeps it in its window)."""
        return [X(k), V(k), B(k)] + ([M(self.map_error_head[k])] if self.map_error.enabled else [])

    # ---------------------------------------------------------------- initial state and priors

    def initial_state(self):
        """(NavState, ConstantBias) of keyframe 0 from the stream's ``nav_init``."""
        n = self.stream.nav_init
        return pre.navstate_from_geodetic(n.lat, n.lon, n.h, n.v_enu, n.q_bn), gtsam.imuBias.ConstantBias()

    def priors(self, state, bias, k=0, scale=1.0):
        """Prior factors on X(k), V(k), B(k) at ``state`` and ``bias``: attitude, velocity and
        horizontal position 1-sigma from ``[uncertainty]``, height from the depth sensor,
        biases from the sensor specifications; every sigma times ``scale``.

        The attitude and velocity uncertainties are those of the local ENU frame, and that
        frame turns with the position error d: C_b^e = C_n^e(r) C_b^n carries an error
        theta = psi + A d (:func:`gravnav_fg.earth.enu_frame_rotation`; 0.6 mrad for 4 km,
        four times a 0.5-arcmin level sigma). The pose prior's covariance holds that
        correlation, [xi_rot, xi_trans] = C_n^b [psi + A d, d]; the velocity prior's
        variance adds the term (A d) x v^n turns v^n by (its correlation with the pose, a
        separate key, is left out: 0.013 m/s at 4 km and 20 m/s)."""
        unc = self.scenario.uncertainty
        lat, lon, h, v_enu, q_bn = pre.geodetic_from_navstate(state)
        c_ne = earth.enu_to_ecef_matrix(lat, lon)
        c_bn = dcm_from_quat(q_bn)
        att = np.array([unc.level_arcmin, unc.level_arcmin, unc.heading_arcmin]) * ARCMIN
        pos = np.array([unc.position_m, unc.position_m, max(self.depth_sigma, self.config.height_sigma_floor_m)])
        floor = 1e-9
        frame = earth.enu_frame_rotation(lat, h)                   # theta = frame @ d
        to_tangent = np.block([[c_bn.T, c_bn.T @ frame], [np.zeros((3, 3)), c_bn.T]])
        cov = to_tangent @ np.diag(np.concatenate([np.maximum(att, floor), np.maximum(pos, floor)]) ** 2) @ to_tangent.T
        turn = -skew(v_enu) @ frame                                # d(theta x v) / d d
        vel_cov = c_ne @ (np.diag(np.full(3, max(unc.velocity_m_s, floor) ** 2))
                          + turn @ np.diag(np.maximum(pos, floor) ** 2) @ turn.T) @ c_ne.T
        bias_sig = np.concatenate([np.full(3, self.imu.accel_bias_sigma), np.full(3, self.imu.gyro_bias_sigma)])
        cov, vel_cov, bias_sig = cov * scale**2, vel_cov * scale**2, bias_sig * scale
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(k), state.pose(), gtsam.noiseModel.Gaussian.Covariance(cov)))
        graph.add(gtsam.PriorFactorVector(V(k), state.velocity(), gtsam.noiseModel.Gaussian.Covariance(vel_cov)))
        graph.add(gtsam.PriorFactorConstantBias(B(k), bias, gtsam.noiseModel.Diagonal.Sigmas(bias_sig)))
        if self.map_error.enabled:        # on the latest map error, at its stationary sigma
            graph.add(factors.map_error_prior(M(self.map_error_head[k]), self.map_error.sigma_m_s2 * scale))
        return graph

    # ---------------------------------------------------------------- map error

    def map_error_link(self, j, k, distance_m):
        """Gauss-Markov factor M(j) -> M(k) over ``distance_m`` travelled between the two."""
        phi, sigma_w = self.map_error.transition(distance_m)
        return factors.map_error_factor(M(j), M(k), phi, max(float(sigma_w), 1e-12))

    def predict_map_error(self, m, distance_m):
        """Map error predicted from ``m`` (1-vector) over ``distance_m`` travelled."""
        phi, _ = self.map_error.transition(distance_m)
        return np.asarray(m, float) * phi

    # ---------------------------------------------------------------- IMU

    def preintegrate(self, k, bias):
        """(params, pim) of interval k -> k+1, linearized at ``bias``."""
        a, b = k * self.kf.step, (k + 1) * self.kf.step
        # IMU gaps are bridged as in every estimator (gravnav_fg.imu_timeline); the graph does
        # not add the gap's extra process noise.
        dtheta, dv, _, _ = self.timeline.block(self.stream.imu_dtheta, self.stream.imu_dv, a, b)
        omega, acc = pre.compensated_rates(dtheta, dv, self.dt_imu)
        params = pre.interval_params(self.imu, np.zeros(3))
        return params, pre.preintegrate(params, omega, acc, np.full(b - a, self.dt_imu), bias)

    def midpoint_height(self, k):
        """Depth sensor height at interval k's midpoint, or None without depth data."""
        h = self.kf.height_mid[k]
        return None if np.isnan(h) else float(h)

    def imu_factor(self, k, state, bias):
        """CombinedImuFactor k -> k+1 with gravitation at the midpoint predicted from
        ``state``; returns (factor, params, predicted NavState at k+1)."""
        params, pim = self.preintegrate(k, bias)
        end = pre.predict_interval(state, params, pim, bias, height=self.midpoint_height(k))
        factor = gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), B(k + 1), pim)
        return factor, params, end

    def set_gravitation(self, k, params, r_start, r_end):
        """Re-set an interval's gravitation (shared by reference with its factor) to the
        midpoint of new start and end estimates."""
        params.n_gravity = pre.midpoint_gravitation(r_start, r_end, self.midpoint_height(k))

    # ---------------------------------------------------------------- measurements

    def measurement_sigma(self, kind, k):
        """1-sigma per component of keyframe k's ``kind`` factor ("log", "depth", "gravity"):
        the sensor's sigma over sqrt(readings averaged into the keyframe)."""
        kf = self.kf
        sigma, n = {"log": (self.log_sigma, kf.log_n), "depth": (self.depth_sigma, kf.depth_n),
                    "gravity": (self.gravity_sigma, kf.grav_n)}[kind]
        return sigma / np.sqrt(n[k])

    def measurement_factors(self, k, pose, vel):
        """Custom factors of keyframe k's measurements, ``{"log"|"depth"|"gravity"|"fix": factor}``.
        A gravity reading is used only where (pose, vel) is inside the map and after the fix."""
        kf, cfg, out = self.kf, self.config, {}
        if cfg.use_log and kf.log_n[k]:
            noise = factors.noise_model(2, self.measurement_sigma("log", k), cfg.robust, cfg.robust_k)
            make = factors.log_enu_factor if self.stream.log_model == "enu" else factors.log_body_factor
            out["log"] = make(X(k), V(k), kf.log_v[k], noise)
            self.counters["log_factors"] += 1
        if cfg.use_depth and kf.depth_n[k]:
            out["depth"] = factors.depth_factor(X(k), V(k), kf.depth_h[k], self.measurement_sigma("depth", k))
            self.counters["depth_factors"] += 1
        if self.fix is not None and k == self.fix_kf:
            out["fix"] = factors.position_fix_factor(X(k), V(k), self.fix)
            self.counters["position_fixes"] += 1
        if cfg.use_gravity and kf.grav_n[k] and (self.fix is None or k > self.fix_kf):
            if factors.gravity_terms(self.map_db, pose, vel, kf.grav_g[k], self.gravity_model)[4]:
                noise = factors.noise_model(1, self.measurement_sigma("gravity", k), cfg.robust, cfg.robust_k)
                out["gravity"] = factors.gravity_factor(X(k), V(k), self.map_db, kf.grav_g[k], noise,
                                                        self.gravity_model,
                                                        M(k) if self.map_error.enabled else None)
                self.counters["gravity_factors"] += 1
            else:
                self.counters["gravity_outside_map"] += 1
        return out


def keyframe_values(k, pose, vel, bias, map_error=None):
    """Values holding keyframe k's X, V, B (and M, given its ``map_error`` 1-vector)."""
    values = gtsam.Values()
    values.insert(X(k), pose)
    values.insert(V(k), vel)
    values.insert(B(k), bias)
    if map_error is not None:
        values.insert(M(k), np.asarray(map_error, float))
    return values


def enu_covariances(r_e, c_be, pose_cov, vel_cov):
    """Marginal covariances -> (att_cov ENU (3,3), vel_cov E,N (2,2), pos_cov E,N (2,2)).

    The Pose3 tangent is body-frame [rotation, translation]: the platform error angle is
    phi = -C_b^n d_rot and the ENU position error C_b^n d_trans; the velocity key is ECEF.
    Vectorized over a leading axis: ``r_e`` (..., 3), ``c_be`` (..., 3, 3), ``pose_cov``
    (..., 6, 6), ``vel_cov`` (..., 3, 3).
    """
    r_e = np.asarray(r_e, float)
    lat, lon, _ = earth.ecef_to_geodetic(r_e[..., 0], r_e[..., 1], r_e[..., 2])
    c_ne = earth.enu_to_ecef_matrix(lat, lon)
    c_bn = np.einsum("...ji,...jk->...ik", c_ne, c_be)

    def rotated(c, cov):              # c cov c^T
        return np.einsum("...ij,...jk,...lk->...il", c, cov, c)

    att = rotated(c_bn, pose_cov[..., :3, :3])
    pos = rotated(c_bn, pose_cov[..., 3:, 3:])
    vel = rotated(np.swapaxes(c_ne, -1, -2), vel_cov)
    return att, vel[..., :2, :2], pos[..., :2, :2]


#: Covariance placeholders of keyframes recorded without marginals (read-only, shared).
_NO_POSE_COV, _NO_VEL_COV, _NO_BIAS_COV = np.full((6, 6), np.nan), np.full((3, 3), np.nan), np.full((6, 6), np.nan)
_NO_POSE_COV.flags.writeable = _NO_VEL_COV.flags.writeable = _NO_BIAS_COV.flags.writeable = False


class TrackRecorder:
    """Collects keyframe estimates (and optional marginal covariances) in ECEF and turns
    them into an ENU Track in one vectorized pass at the end."""

    def __init__(self):
        self.rows = []

    def add(self, t, pose, vel, bias, pose_cov=None, vel_cov=None, bias_cov=None):
        """Keyframe estimates at time ``t`` (s); the covariances are GTSAM marginals of X, V and
        B (tangent order: Pose3 [rotation, translation], bias [accelerometer, gyro])."""
        if pose_cov is None:              # shared read-only placeholders, copied by track()
            pose_cov, vel_cov, bias_cov = _NO_POSE_COV, _NO_VEL_COV, _NO_BIAS_COV
        self.rows.append((t, pose.translation(), pose.rotation().matrix(), np.asarray(vel, float),
                          bias.vector(), pose_cov, vel_cov, bias_cov))

    def track(self):
        """The Track, sorted by time, with the body-frame bias estimates and covariances."""
        rows = sorted(self.rows, key=lambda r: r[0])
        shapes = [(-1,), (-1, 3), (-1, 3, 3), (-1, 3), (-1, 6), (-1, 6, 6), (-1, 3, 3), (-1, 6, 6)]
        cols = list(zip(*rows)) if rows else [[]] * len(shapes)
        t, r_e, c_be, v_e, bias, pose_cov, vel_cov, bias_cov = (np.array(c, float).reshape(s)
                                                                for c, s in zip(cols, shapes))
        lat, lon, h, v_enu, q_bn = pre.geodetic_from_ecef(r_e, v_e, c_be)
        att_cov, vel_cov, pos_cov = enu_covariances(r_e, c_be, pose_cov, vel_cov)
        return Track(t=t, lat=np.atleast_1d(lat), lon=np.atleast_1d(lon), h=np.atleast_1d(h), v_enu=v_enu,
                     q_bn=q_bn, att_cov_rad2=att_cov, vel_cov_m2_s2=vel_cov, pos_cov_m2=pos_cov,
                     accel_bias_m_s2=bias[:, :3], gyro_bias_rad_s=bias[:, 3:],
                     accel_bias_cov_m2_s4=bias_cov[:, :3, :3], gyro_bias_cov_rad2_s2=bias_cov[:, 3:, 3:])


def states_from_track(track):
    """(poses, velocities, biases) lists from a Track (biases zero where it has none)."""
    poses, vels, biases = [], [], []
    zeros = np.zeros((len(track.t), 3))
    accel = track.accel_bias_m_s2 if track.accel_bias_m_s2 is not None else zeros
    gyro = track.gyro_bias_rad_s if track.gyro_bias_rad_s is not None else zeros
    for i in range(len(track.t)):
        ns = pre.navstate_from_geodetic(track.lat[i], track.lon[i], track.h[i], track.v_enu[i], track.q_bn[i])
        poses.append(ns.pose())
        vels.append(ns.velocity())
        biases.append(gtsam.imuBias.ConstantBias(accel[i], gyro[i]))
    return poses, vels, biases

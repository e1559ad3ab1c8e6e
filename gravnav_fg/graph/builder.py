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
fixed-lag update several times slower.) With ``model = "field"`` the smoothers carry the
map error as a field instead: 1-vector nodes N(n) on a lattice around the track, the
Gauss-Markov random field's node residuals between them
(:mod:`gravnav_fg.gravity.error_field`), and gravity factors that read the four nodes of their
cell; the batch over every node near its whole track (:meth:`GraphBuilder.use_map_field`), the
online modes over nodes made as the vehicle comes near them (:mod:`.field_nodes`,
``growing_field`` of an online builder). The EKFs keep the along-track M with the same budget.

Measurement factors are made as Python custom factors (:mod:`.factors`). The online modes put
them into ISAM2 as they are, so that relinearization re-evaluates their Jacobians at the new
linearization point (``linearization = "relinearize"``), or frozen once at the keyframe's
prediction into native linear factors (``"once"``); the batch mode's Gauss-Newton iterations
linearize them at each iterate (see :mod:`.modes`).
"""

import bisect
from dataclasses import dataclass, field

import gtsam
import numpy as np

from .. import earth, measurements, noise
from ..imu_timeline import ImuBuffer, ImuTimeline
from ..attitude import dcm_from_quat, skew
from ..gravity.error_field import NodeLattice, stencil_matrix
from .field_nodes import GrowingField
from ..measurements import GravityModel
from ..rows import Column, RowTable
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


def N(n):
    """Key of map-error field node n (a 1-vector, m/s^2; :meth:`GraphBuilder.use_map_field`)."""
    return gtsam.symbol("n", n)


@dataclass(frozen=True)
class GraphConfig:
    """Smoother settings; override them in the scenario's ``[estimator.graph]`` table.

    Noise values left at ``None`` come from the sensor specifications (:mod:`gravnav_fg.noise`);
    every sigma is at least its ``*_floor`` so that error-free specifications still give
    finite information.

    ``dt_kf_s``: the keyframe interval. Every mode's cost is per keyframe (an update, the
    marginals, the factors), while its information is not: gravity enters once per
    ``gravity_interval_s`` and a keyframe's log readings are averaged. On two sets of 20 seeded
    300-min paper runs (seeds 3 and 2026, ``experiments/keyframe_sweep.py``, paired), 5-s
    keyframes cost isam2 0.19-0.22 % of its position RMS and the fixed-lag smoother 0.62 % of
    its velocity RMS (0.09-0.28 % of its position RMS), at a fifth to a sixth of the smoothers'
    time (isam2 3.9 against 22.1 s per run, fixed-lag 3.4 against 18.5 s) and with
    whole-run graphs of 0.37-0.42 of the memory (isam2's worker 335 against 895 MB, the batch's
    312 against 741 MB), which is why ``paper-nav-grade.toml`` sets 5 s. The default stays 1 s:
    readings are attached to the nearest keyframe, so on a track that turns 1-s keyframes keep
    them within half a second of their time, and an online smoother's output is 1 Hz.

    ``linearization``: how the online modes linearize: ``"once"`` (default) freezes every
    measurement factor at the keyframe's prediction (:func:`.factors.freeze`) and runs ISAM2
    without relinearization, as the EKF linearizes each measurement once; ``"relinearize"``
    runs ISAM2 with relinearization, the measurement factors in the graph as custom factors
    whose Jacobians GTSAM re-evaluates at each new linearization point (see :mod:`.modes` for
    why ``"once"`` is the default).

    ``preintegration_step_s``: GTSAM integrates the IMU in steps of this length, each the exact
    composition of its samples (:func:`.preintegration.step_rates`; 0: every sample). The
    rotation and velocity do not depend on the step; the position is integrated at constant
    acceleration within a step (0.1-s steps through the manoeuvre scenario's 2-deg/s turn: 0.4
    mm a minute against single samples' 0.1 mm, ``tests/unit/test_graph_preintegration.py``),
    at a quarter of the cost (0.08 against 0.34 ms a 1-s keyframe).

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
    covariance) every N keyframes and at the last one, NaN in between, and the log innovations
    every N keyframes; 1 = every keyframe at about three times the fixed-lag cost (60-min paper
    stream at 1-s keyframes, the joint marginals of :mod:`.modes`: 10.8 against 3.8 s of CPU).

    ``innovations``: the online modes record gravity and log innovations
    (:class:`.modes.InnovationRecorder`).

    ``fixed_lag_block_s``: the fixed-lag smoother marginalizes the keyframes older than the lag
    in blocks of this length (rounded to whole keyframes), so its window holds between
    ``lag_s`` and ``lag_s`` plus one block: one marginalization a block instead of one a
    keyframe (:class:`.modes._FixedLag`; a 300-min run at 1-s keyframes 30 % faster). Without
    relinearization the estimates do not depend on it (marginalizing linear factors is exact;
    ``tests/unit/test_graph_modes.py``); the recorded lag stays ``lag_s``. With a map-error
    field the smoother marginalizes one keyframe at a time (see :class:`.modes._FixedLag`).

    ``fixed_lag_rebase_s``: the fixed-lag smoother is rebuilt from its own factors this often,
    which keeps its memory flat over long runs (:meth:`.modes._FixedLag.rebase`).

    ``map_error_state``: carry the map error of the scenario's ``[estimator.map_error]`` table
    (if it gives one) as a state of the gravity keyframes (see the module docstring).
    """

    dt_kf_s: float = field(default=1.0, metadata={"min": 0.0, "exclusive": True})
    preintegration_step_s: float = field(default=0.1, metadata={"min": 0.0})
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
    fixed_lag_block_s: float = field(default=10.0, metadata={"min": 0.0, "exclusive": True})
    fixed_lag_rebase_s: float = field(default=3600.0, metadata={"min": 0.0, "exclusive": True})
    map_error_state: bool = True

    def imu_step_samples(self, imu_rate_hz):
        """IMU samples per preintegration step (``preintegration_step_s``, at least one)."""
        return max(1, int(round(self.preintegration_step_s * imu_rate_hz)))


def graph_config_from_scenario(scenario, **overrides):
    """The ``[estimator.graph]`` table of a scenario as a :class:`GraphConfig` (plus keyword
    overrides, e.g. ``lag_s`` from the command line)."""
    table = dict(scenario.estimator.get("graph", {}))
    table.update({k: v for k, v in overrides.items() if v is not None})
    return build_dataclass(GraphConfig, table, scenario.source, "estimator.graph")


@dataclass
class KeyframeData:
    """Stream data arranged per keyframe (K keyframes, k = 0..K-1).

    ``log_v`` (K, 2), ``grav_g`` (K,), ``depth_h`` (K,) are means of the readings nearest
    each keyframe (NaN where none); ``*_n`` their counts. ``height_mid`` (K-1,) is the depth
    sensor's height interpolated at each interval's midpoint (NaN without depth data). Arrays
    of a whole stream (:func:`keyframe_data`), lists while an online run grows them
    (:class:`KeyframeAccumulator`).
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


class KeyframeAccumulator:
    """Readings arranged per keyframe as they arrive (:class:`KeyframeData` as growing columns).

    A reading belongs to the keyframe nearest its time (on the IMU grid); one gravimeter
    sample per ``gravity_interval_s`` is used (:func:`gravnav_fg.measurements.gravity_sample_mask`).
    Keyframe k is closed (:meth:`close`) once a sample later than any reading that could be
    nearest to it has arrived (``now``) and the depth sensor has a sample at or after the
    midpoint of interval k-1 (its height is interpolated there).

    Parameters
    ----------
    t0 : float
        Keyframe 0's time (``nav_init.t0``), s.
    rate_hz : float
        IMU rate.
    dt_kf_s : float
        Keyframe interval (rounded to whole IMU samples).
    gravity_interval_s : float
    """

    def __init__(self, t0, rate_hz, dt_kf_s, gravity_interval_s=0.0):
        self.t0, self.rate, self.gravity_interval_s = float(t0), float(rate_hz), gravity_interval_s
        self.step = max(1, int(round(dt_kf_s * rate_hz)))
        self.data = KeyframeData(Column(), self.step, Column((2,)), Column((), np.int64), Column(),
                                 Column((), np.int64), Column(), Column((), np.int64), Column())
        self.now = -np.inf
        self._open = {}             # keyframe -> [log sum (2,), n, gravity sum, n, depth sum, n]
        self._grav_bin = None
        self._depth_t, self._depth_h, self._depth_lo = [], [], 0

    def time(self, k):
        """Keyframe k's time, s."""
        return self.t0 + k * self.step / self.rate

    def _slot(self, t):
        t = float(t)
        self.now = max(self.now, t)
        k = round(round((t - self.t0) * self.rate) / self.step)      # Python's round is np.rint's, half to even
        if k < len(self.data.t) or k < 0:
            return None             # before keyframe 0, or the keyframe is closed (a late reading)
        return self._open.setdefault(k, [np.zeros(2), 0, 0.0, 0, 0.0, 0])

    def add_log(self, t, v):
        """A log velocity (2,) m/s at ``t``."""
        slot = self._slot(t)
        if slot is not None:
            slot[0] = slot[0] + np.asarray(v, float)
            slot[1] += 1

    def add_gravity(self, t, g):
        """A gravimeter reading (m/s^2) at ``t`` (used if it is its interval's first)."""
        slot = self._slot(t)
        if self.gravity_interval_s > 0:
            b = int(measurements.gravity_bin(t - self.t0, self.gravity_interval_s))
            first, self._grav_bin = b != self._grav_bin, b
            if not first:
                return
        if slot is not None:
            slot[2] += float(g)
            slot[3] += 1

    def add_depth(self, t, h):
        """A depth-sensor height (m, up) at ``t``."""
        slot = self._slot(t)
        self._depth_t.append(float(t))
        self._depth_h.append(float(h))
        if slot is not None:
            slot[4] += float(h)
            slot[5] += 1

    def closable(self, k, final=False):
        """Whether keyframe k (the next to close) has all its readings and its interval's
        midpoint height."""
        if final:
            return True
        bound = self.t0 + ((k + 0.5) * self.step + 0.5) / self.rate     # latest time nearest to k
        mid = 0.5 * (self.time(k - 1) + self.time(k))
        return self.now > bound and (k == 0 or (self._depth_t and self._depth_t[-1] >= mid))

    def close(self):
        """Close the next keyframe: append its means (and interval k-1's midpoint height)."""
        data, k = self.data, len(self.data.t)
        log, n_log, grav, n_grav, depth, n_depth = self._open.pop(k, [np.zeros(2), 0, 0.0, 0, 0.0, 0])
        with np.errstate(invalid="ignore", divide="ignore"):
            data.log_v.append(log / np.float64(n_log))
            data.grav_g.append(np.float64(grav) / n_grav)
            data.depth_h.append(np.float64(depth) / n_depth)
        data.log_n.append(n_log)
        data.grav_n.append(n_grav)
        data.depth_n.append(n_depth)
        t = self.time(k)
        if k > 0:
            data.height_mid.append(self._height_at(0.5 * (t + data.t[-1])))
        data.t.append(t)
        return k

    def _height_at(self, t):
        """Depth height interpolated at ``t`` (np.interp of the bracketing samples, held at the
        ends; NaN without depth data); forgets the samples before the bracket."""
        times, heights = self._depth_t, self._depth_h
        if not times:
            return np.nan
        j = bisect.bisect_right(times, t, lo=self._depth_lo)
        lo = max(self._depth_lo, j - 1)
        h = float(np.interp(t, times[lo:j + 1], heights[lo:j + 1]))
        self._depth_lo = lo
        if lo > 4096:                       # drop the samples behind, now and then
            del times[:lo], heights[:lo]
            self._depth_lo = 0
        return h

    def arrays(self):
        """The keyframe data as arrays."""
        d = self.data
        return KeyframeData(np.asarray(d.t), d.step, np.asarray(d.log_v), np.asarray(d.log_n), np.asarray(d.grav_g),
                            np.asarray(d.grav_n), np.asarray(d.depth_h), np.asarray(d.depth_n),
                            np.asarray(d.height_mid))


def keyframe_data(stream, dt_kf_s, gravity_interval_s=0.0):
    """Arrange a stream's measurements per keyframe (see :class:`KeyframeData`), using one
    gravimeter sample per ``gravity_interval_s``: every reading added to a
    :class:`KeyframeAccumulator` and every keyframe up to the last IMU sample closed."""
    timeline = ImuTimeline(stream.imu_t, stream.nav_init.t0, stream.imu_rate_hz, source=stream.source)
    acc = KeyframeAccumulator(stream.nav_init.t0, stream.imu_rate_hz, dt_kf_s, gravity_interval_s)
    for add, times, values in ((acc.add_log, stream.log_t, stream.log_v), (acc.add_gravity, stream.grav_t, stream.grav_g),
                               (acc.add_depth, stream.depth_t, stream.depth_h)):
        for t, v in zip(np.asarray(times, float), values):
            add(t, v)
    for _ in range(timeline.n // acc.step + 1):
        acc.close()
    return acc.arrays()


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
        self._setup(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db, scenario, config, fix)
        self.kf = keyframe_data(stream, config.dt_kf_s, config.gravity_interval_s)
        timeline = ImuTimeline(stream.imu_t, stream.nav_init.t0, stream.imu_rate_hz, source=stream.source)
        self.imu_block = lambda a, b: timeline.block(stream.imu_dtheta, stream.imu_dv, a, b)
        self.map_error_kf = np.array([self.carries_map_error(k, n) for k, n in enumerate(self.kf.grav_n)], bool)
        self.map_error_head = np.maximum.accumulate(np.where(self.map_error_kf, np.arange(self.n_kf), 0))
        self.last_kf = self.n_kf - 1
        if fix is not None:
            self.fix_kf = min(self.fix_kf, self.last_kf)

    @classmethod
    def online(cls, nav_init, imu_rate_hz, log_model, map_db, scenario, config, fix=None):
        """A builder whose keyframes are added as their readings arrive: ``accumulator``
        (:class:`KeyframeAccumulator`) takes the readings, ``imu_buffer``
        (:class:`gravnav_fg.imu_timeline.ImuBuffer`) the IMU samples, :meth:`close_keyframe`
        appends the next keyframe; ``last_kf`` is None until the caller knows the last one."""
        self = cls.__new__(cls)
        self._setup(nav_init, imu_rate_hz, log_model, map_db, scenario, config, fix)
        self.accumulator = KeyframeAccumulator(nav_init.t0, imu_rate_hz, config.dt_kf_s, config.gravity_interval_s)
        self.kf = self.accumulator.data
        self.imu_buffer = ImuBuffer(nav_init.t0, imu_rate_hz)
        self.imu_block = self.imu_buffer.take
        self.map_error_kf, self.map_error_head = Column((), bool), Column((), np.int64)
        self.last_kf = None
        error_field = self.map_error.field()
        if error_field is not None:
            self.field_lattice = NodeLattice(nav_init.lat, nav_init.lon, error_field.spacing_m)
            self.growing_field = GrowingField(error_field, self.field_lattice)
            self.field_nodes = self.growing_field.ids
        return self

    def _setup(self, nav_init, imu_rate_hz, log_model, map_db, scenario, config, fix):
        self.nav_init, self.log_model = nav_init, log_model
        self.map_db, self.scenario, self.config = map_db, scenario, config
        self.imu = noise.imu_noise(scenario.imu)
        self.dt_imu = 1.0 / imu_rate_hz
        self.imu_step = config.imu_step_samples(imu_rate_hz)
        self.gravity_model = GravityModel(config.lookup, config.gradient)
        self.map_error = (measurements.map_error_model_from_scenario(scenario) if config.map_error_state
                          else measurements.MapErrorModel())
        self.map_error.check_map(map_db)
        self.field_lattice, self.field_nodes, self.growing_field = None, None, None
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
            self.fix_kf = max(0, int(np.rint((fix.t_s - nav_init.t0) / config.dt_kf_s)))
            self.counters["position_fixes"] = 0

    @property
    def n_kf(self):
        """Number of keyframes (so far, online)."""
        return len(self.kf.t)

    def carries_map_error(self, k, grav_n):
        """Whether keyframe k, with ``grav_n`` gravimeter readings, holds a map-error state:
        keyframe 0 and every keyframe with a reading, with a map-error model."""
        return bool(self.map_error.enabled and self.growing_field is None and (k == 0 or grav_n > 0))

    def close_keyframe(self):
        """Online: append the next keyframe (:meth:`KeyframeAccumulator.close`); returns its index."""
        k = self.accumulator.close()
        self.map_error_kf.append(self.carries_map_error(k, self.kf.grav_n[k]))
        self.map_error_head.append(k if self.map_error_kf[k] else self.map_error_head[-1] if k else 0)
        return k

    def is_last(self, k):
        """Whether keyframe k is the run's last (known online only once the run has ended)."""
        return k == self.last_kf

    def state_keys(self, k):
        """Keys the estimate at keyframe k needs: X, V, B and, with a map-error model, the
        latest map error M(j), j <= k (the fixed-lag smoother keeps it in its window)."""
        return [X(k), V(k), B(k)] + ([M(self.map_error_head[k])] if self.map_error.enabled and self.growing_field is None else [])

    # ---------------------------------------------------------------- initial state and priors

    def initial_state(self):
        """(NavState, ConstantBias) of keyframe 0 from the stream's ``nav_init``."""
        n = self.nav_init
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
        if self.map_error.enabled and self.field_nodes is None:   # the latest map error, stationary sigma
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

    def use_map_field(self, lat, lon):
        """Carry the map error as the scenario's field (``model = "field"``) from now on:
        nodes within its margin of the points (lat, lon, rad; the track the graph starts
        from), on a lattice with node (0, 0) at the start. Returns the node residual factors
        (:func:`.factors.linear_vector_factor`, one per node); the gravity factors made after
        this call read the nodes of their keyframe's cell."""
        error_field = self.map_error.field()
        self.field_lattice = NodeLattice(self.nav_init.lat, self.nav_init.lon, error_field.spacing_m)
        nodes = self.field_lattice.nodes_near(lat, lon, error_field.margin_m)
        self.field_nodes = {tuple(p): n for n, p in enumerate(nodes.tolist())}
        stencil = stencil_matrix(nodes, error_field.kappa_h) * error_field.residual_scale
        return [factors.linear_vector_factor([N(n) for n in stencil.indices[a:b]], stencil.data[a:b])
                for a, b in zip(stencil.indptr[:-1], stencil.indptr[1:])]

    def field_node_keys(self, pose, vel):
        """The corners (4, 2) of the field lattice cell holding the keyframe, and their keys."""
        q, _ = factors.geodetic_jacobian(pose, vel)
        corners = self.field_lattice.cell(q[3], q[4])
        return corners, [N(self.field_nodes[tuple(p)]) for p in corners.tolist()]

    # ---------------------------------------------------------------- IMU

    def preintegrate(self, k, bias):
        """(params, pim) of interval k -> k+1, linearized at ``bias``."""
        a, b = k * self.kf.step, (k + 1) * self.kf.step
        # IMU gaps are bridged as in every estimator (gravnav_fg.imu_timeline); the graph does
        # not add the gap's extra process noise.
        dtheta, dv, _, _ = self.imu_block(a, b)
        params = pre.interval_params(self.imu, np.zeros(3))
        return params, pre.preintegrate_increments(params, dtheta, dv, self.dt_imu, self.imu_step, bias)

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
            make = factors.log_enu_factor if self.log_model == "enu" else factors.log_body_factor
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
                if self.field_nodes is not None:
                    corners, keys = self.field_node_keys(pose, vel)
                    out["gravity"] = factors.gravity_field_factor(X(k), V(k), keys, self.field_lattice, corners,
                                                                  self.map_db, kf.grav_g[k], noise, self.gravity_model)
                else:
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


class TrackRecorder:
    """Collects keyframe estimates in ECEF, with marginal covariances where they were computed
    (:class:`gravnav_fg.rows.RowTable`: a row costs its numbers only), and turns them into an
    ENU Track in one vectorized pass."""

    def __init__(self):
        self.rows = RowTable(t=(), r_e=(3,), c_be=(3, 3), v_e=(3,), bias=(6,))
        self.covs = RowTable(pose=(6, 6), vel=(3, 3), bias=(6, 6))
        self.cov_rows = []        # the row of each covariance entry

    def __len__(self):
        return len(self.rows)

    def add(self, t, pose, vel, bias, pose_cov=None, vel_cov=None, bias_cov=None):
        """Keyframe estimates at time ``t`` (s); the covariances are GTSAM marginals of X, V and
        B (tangent order: Pose3 [rotation, translation], bias [accelerometer, gyro])."""
        if pose_cov is not None:
            self.cov_rows.append(len(self.rows))
            self.covs.append(pose=pose_cov, vel=vel_cov, bias=bias_cov)
        self.rows.append(t=t, r_e=pose.translation(), c_be=pose.rotation().matrix(), v_e=vel, bias=bias.vector())

    def latest(self):
        """The Track of the newest row added."""
        return self.track(-1)

    def track(self, start=0):
        """The Track of the rows from ``start`` on (negative: from the end; default all), sorted
        by time, with the body-frame bias estimates and covariances (NaN where none were
        computed; the ENU covariances are computed at the covariance rows only)."""
        rows = self.rows.columns(start)
        n, first = len(rows["t"]), len(self.rows) - len(rows["t"])
        at = bisect.bisect_left(self.cov_rows, first)
        covs, where = self.covs.columns(at), np.array(self.cov_rows[at:], dtype=int) - first
        t, r_e, c_be, v_e, bias = (rows[name] for name in ("t", "r_e", "c_be", "v_e", "bias"))
        lat, lon, h, v_enu, q_bn = pre.geodetic_from_ecef(r_e, v_e, c_be)
        enu = enu_covariances(r_e[where], c_be[where], covs["pose"], covs["vel"])
        att_cov, vel_cov, pos_cov, accel_cov, gyro_cov = (
            _rows_at(n, where, cov) for cov in (*enu, covs["bias"][:, :3, :3], covs["bias"][:, 3:, 3:]))
        columns = dict(t=t, lat=np.atleast_1d(lat), lon=np.atleast_1d(lon), h=np.atleast_1d(h), v_enu=v_enu,
                       q_bn=q_bn, att_cov_rad2=att_cov, vel_cov_m2_s2=vel_cov, pos_cov_m2=pos_cov,
                       accel_bias_m_s2=bias[:, :3], gyro_bias_rad_s=bias[:, 3:],
                       accel_bias_cov_m2_s4=accel_cov, gyro_bias_cov_rad2_s2=gyro_cov)
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            columns = {name: value[order] for name, value in columns.items()}
        return Track(**columns)


def _rows_at(n, where, values):
    """``values`` (m, ...) placed at rows ``where`` of n rows, NaN elsewhere."""
    full = np.full((n, *values.shape[1:]), np.nan)
    full[where] = values
    return full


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

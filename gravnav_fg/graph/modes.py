"""Smoother modes on one graph builder: ``isam2``, ``fixed-lag`` and ``batch``.

One interface, :func:`run` (``run(stream, map_db, config) -> Solution``), and the dispatcher
entry :func:`run_graph` used by :mod:`gravnav_fg.estimators`; the online modes also take
samples pushed one by one (:class:`OnlineSmoother`, of which :func:`run` is a loop; the batch
works on a whole stream). Tracks in the solution:

- ``isam2``: ``causal`` (the estimate of each keyframe right after its own update, i.e.
  filtered) and ``smoothed`` (the whole trajectory at the end, refined by one Gauss-Newton
  step with every factor re-linearized there; primary).
- ``fixed-lag``: ``causal`` and ``lagged`` (each keyframe's estimate ``floor(lag_s / dt_kf_s)
  - 1`` keyframes after it, 59 s at 1-s keyframes and 55 s at 5-s ones for a 60-s lag, while
  it is still in the window, which marginalizes in blocks of ``fixed_lag_block_s``; primary).
  The last keyframes of the run are reported with the lag they reached.
- ``batch``: ``smoothed`` from Gauss-Newton with step control over the whole run (QR),
  initialized from the fixed-lag solution (default), dead reckoning or the point-mass
  filter's start track (:func:`gravnav_fg.pmf.start_track`); every iteration
  re-linearizes every factor and re-sets the IMU factors' gravitation at the current estimate,
  until a step decreases the nonlinear error by less than ``batch_relative_decrease`` of it
  (``meta["converged"]``, :func:`run_batch`).

The online modes record the innovations of the gravity and log factors as the EKF does
(:class:`InnovationRecorder`); the batch mode has none (it has no prediction step).

With a map-error field (``[estimator.map_error] model = "field"``) every mode carries the
field's nodes: the batch over the whole track, the online modes as they go
(:mod:`.field_nodes`; the fixed-lag smoother marginalizes a node ``lag_s`` after the vehicle
was last near it). Every mode reports the node estimates (``Solution.map_error_nodes``):
``isam2`` and ``batch`` those of the whole-run solution, the fixed-lag smoother each node's
estimate as it left the window (a lattice point revisited later: its latest node's).

Linearization of the online modes (``GraphConfig.linearization``):

- ``"relinearize"``: ISAM2 relinearizes every variable whose update exceeds its
  threshold (``relinearize_*``), and the measurement factors are in the graph as Python custom
  factors, so GTSAM re-evaluates their Jacobians at each new linearization point. The
  map-error priors and links stay native linear factors on vector keys, exact at any
  linearization point (a vector's tangent is additive).
- ``"once"`` (default): each measurement factor is linearized at the keyframe's prediction (as the EKF
  does) into a native linear factor (:func:`.factors.freeze`) and ISAM2 runs without
  relinearization. Frozen factors and relinearization do not mix: GTSAM's
  ``LinearContainerFactor`` keeps its Jacobian in the tangent space of its own linearization
  point, and the Pose3 tangent's translation is in the body frame, which turns with every
  attitude correction; after ISAM2 moved the pose's linearization point, a frozen depth factor
  (0.1 m) would read horizontal position corrections as height changes.

``"once"`` is the default because it measured as good or better: on 60-min paper-as-printed
streams (10 deg/h gyros) its heading RMS was at or below the equal-model EKF's, and
relinearizing did not lower it consistently (fixed-lag, seed 1: 2.8 deg once, 10.2 deg
relinearizing, EKF 6.5 deg; seed 2: 5.3 and 2.8 deg, EKF 10.2 deg) at 1.5 (fixed-lag) to 6
(isam2) times the wall time. The fixed-lag smoother's marginal factors are
``LinearContainerFactor`` objects on the window's oldest pose, so relinearizing that pose meets the
tangent-frame problem above.

All solvers use QR factorization: Cholesky fails on navigation-grade noise
(its information matrices span too many orders of magnitude).
1-sigma values come from marginal covariances of a QR Bayes tree, rotated to ENU
(:func:`.builder.enu_covariances`), every ``covariance_stride`` keyframes of every track and
at its last keyframe (NaN in between; default 10: every 10 s at 1-s keyframes, 50 s at 5-s
ones): a marginal away from the
Bayes tree's root costs more than the update itself.
"""

import contextlib
import time
from array import array

import gtsam
import numpy as np

from .. import earth
from ..online import TimeOrder, refuse_non_finite, run_pushed
from ..start import estimator_scenario
from ..solution import Innovations, Solution
from . import factors
from .builder import (B, GraphBuilder, M, N, TrackRecorder, V, X, graph_config_from_scenario, keyframe_values,
                      states_from_track)
from . import preintegration as pre

MODES = ("isam2", "fixed-lag", "batch")
#: Most halvings of a Gauss-Newton step that increases the nonlinear error (:func:`_gauss_newton`).
MAX_STEP_HALVINGS = 10


def relinearize_thresholds(config):
    """ISAM2's per-kind relinearization thresholds from a GraphConfig's ``relinearize_*``: Pose3
    tangent [rotation, translation], velocity, bias [accelerometer, gyro], and never for the
    map error and the field's nodes (every factor on them is linear in them)."""
    thresholds = gtsam.ISAM2ThresholdMap()
    for key, threshold in ((X, [config.relinearize_rotation_rad] * 3 + [config.relinearize_position_m] * 3),
                           (V, [config.relinearize_velocity_m_s] * 3),
                           (B, [config.relinearize_accel_bias_m_s2] * 3 + [config.relinearize_gyro_bias_rad_s] * 3),
                           (M, [np.inf]), (N, [np.inf])):
        thresholds.insert((chr(gtsam.Symbol(key(0)).chr()), np.array(threshold, float)))
    return thresholds


def isam2_params(config, wildfire_threshold=0.001):
    """ISAM2 parameters: QR factorization, relinearization as ``config`` says.

    Parameters
    ----------
    config : GraphConfig
        With ``linearization = "relinearize"``, relinearization with its thresholds
        (:func:`relinearize_thresholds`) and ``relinearize_skip``; with ``"once"``, none (see
        the module docstring).
    wildfire_threshold : float
        After an update, back-substitution goes down the Bayes tree only where the solution
        changed by more than this (GTSAM's default 0.001). ``np.inf`` solves just the
        re-eliminated cliques, which hold the newest keyframe: its estimate is exact, the older
        ones are left stale until ``calculateBestEstimate`` (the ``isam2`` mode, whose
        per-update cost otherwise grows with the run).

    Returns
    -------
    gtsam.ISAM2Params
    """
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.enableRelinearization = config.linearization == "relinearize"
    if params.enableRelinearization:
        params.setRelinearizeThreshold(relinearize_thresholds(config))
        params.relinearizeSkip = config.relinearize_skip
        params.enablePartialRelinearizationCheck = True     # only where the update reached
    wildfire = gtsam.ISAM2GaussNewtonParams()
    wildfire.setWildfireThreshold(float(wildfire_threshold))
    params.setOptimizationParams(wildfire)
    return params


def _estimate(solver, k):
    return (solver.calculateEstimatePose3(X(k)), solver.calculateEstimateVector(V(k)),
            solver.calculateEstimateConstantBias(B(k)))


def _record(recorder, solver, builder, k, state=None):
    """Add keyframe k's estimate to ``recorder`` (``state`` (pose, velocity, bias), default the
    solver's, ``solver.estimate(k)``), with its marginal covariances (``solver.covariances``)
    every ``covariance_stride`` keyframes and at the last keyframe."""
    pose, vel, bias = state or solver.estimate(k)
    if k % builder.config.covariance_stride == 0 or builder.is_last(k):
        recorder.add(builder.kf.t[k], pose, vel, bias, *solver.covariances([X(k), V(k), B(k)]))
    else:
        recorder.add(builder.kf.t[k], pose, vel, bias)
    return pose, vel, bias


def _graph(factor_list):
    graph = gtsam.NonlinearFactorGraph()
    for f in factor_list:
        graph.add(f)
    return graph


#: Start of the message of GTSAM's IndeterminantLinearSystemException (a RuntimeError in Python).
INDETERMINATE = "Indeterminate linear system"


def _is_indeterminate(exc):
    return INDETERMINATE in str(exc)


#: Measurement kinds whose innovations the online modes record (as the EKF does).
INNOVATION_KINDS = ("gravity", "log")


class InnovationRecorder:
    """Innovations of the online modes: each measurement's residual at the keyframe's
    prediction and its predicted covariance S = H P H^T + R, from the marginals of the
    prediction before the measurement update (paper Eq. (2)-(8) in the EKF's notation).

    P is the joint marginal over the factor's keys (pose, velocity, the map error M or the four
    nodes of a map-error field, whose neighbours are strongly correlated), so H P H^T has
    their cross-covariances. Recorded at every gravity keyframe and every
    ``covariance_stride``-th log keyframe; not with a robust kernel (its residuals are not
    chi-square distributed).
    """

    def __init__(self, builder):
        self.builder = builder
        self.rows = {kind: ([], [], []) for kind in INNOVATION_KINDS}
        self.active = builder.config.innovations and builder.config.robust == "none"

    def due(self, k, meas):
        """The kinds of keyframe k's factors ``meas`` to record now."""
        if not self.active:
            return []
        stride = self.builder.config.covariance_stride
        return [kind for kind in meas if kind == "gravity" or (kind == "log" and k % stride == 0)]

    def add(self, k, kind, factor, values, joint):
        """Record keyframe k's ``kind`` innovation; ``factor`` is its measurement factor, here
        linearized at the prediction ``values``, ``joint(keys)`` the prediction's joint marginal
        covariance of keys, blocks in their order."""
        a, b = factor.linearize(values).jacobian()           # whitened: A = H / sigma, b = -z / sigma
        sigma = self.builder.measurement_sigma(kind, k)      # columns of A in key order, as joint's blocks
        t, z, s = self.rows[kind]
        t.append(self.builder.kf.t[k])
        z.append(-b * sigma)
        s.append((a @ joint(factor.keys()) @ a.T + np.eye(len(b))) * sigma**2)

    def innovations(self):
        out = {}
        for kind, (t, z, s) in self.rows.items():
            dim = {"gravity": 1, "log": 2}[kind]
            out[kind] = Innovations(t=np.array(t, float), z=np.array(z, float).reshape(-1, dim),
                                    s=np.array(s, float).reshape(-1, dim, dim), accepted=np.ones(len(t), bool))
        return out


class _OnlineLoop:
    """The keyframe loop shared by the online modes, one keyframe per :meth:`step`.

    Keyframe 0 (:meth:`start`) gets the priors; each next keyframe the IMU factor and the
    prediction from the last causal estimate, and its measurement factors (frozen at that
    prediction with ``linearization = "once"``, :func:`.factors.freeze`). After each
    ``solver.update(graph, values, k)``, ``record(k)`` stores the estimates and returns
    keyframe k's causal (pose, velocity, bias). Where innovations are due
    (:class:`InnovationRecorder`), the keyframe is added in two updates: the IMU factor first,
    then, after the prediction's marginals are read, its measurement factors.

    With a map-error model, a keyframe with a map-error state gets M(k+1) predicted from the
    latest one over the distance travelled since, added with its Gauss-Markov link next to the
    IMU factor. With a map-error field (``model = "field"``, :mod:`.field_nodes`), each
    keyframe first gets the nodes within the margin of its prediction that do not exist yet,
    with their residuals and edge priors (and the edge priors that became residuals removed),
    and the node timestamps refreshed; the fixed-lag smoother marginalizes a node ``lag_s``
    after the vehicle last came within the margin of it.

    Recovery: if GTSAM finds the system indeterminate, ``solver.restart(k)`` replaces the
    solver by a fresh one, which starts at keyframe k's prediction with the initial
    uncertainty of ``[uncertainty]`` (the keyframe's measurements are dropped); counted in
    ``counters["solver_restarts"]``.

    With ``keep``, the loop keeps (native factors, measurement factors, IMU params) of the
    whole run in ``kept`` (for a final re-linearization); else nothing: the fixed-lag mode's
    memory does not grow with the run (the latencies, 8 bytes a keyframe, aside, and with a
    field the estimate of each node it has marginalized, ``left_nodes``).
    """

    def __init__(self, builder, solver, record, progress=None, keep=False):
        self.builder, self.solver, self.record, self.progress, self.keep = builder, solver, record, progress, keep
        self.relinearize = builder.config.linearization == "relinearize"
        self.innovations = InnovationRecorder(builder)
        self.latency = array("d")
        self.kept = None
        self.field = builder.growing_field
        self.field_factors = {}   # with ``keep``: solver slot -> field factor still in the solver
        self.left_nodes = {}      # lattice point -> (error m/s^2, variance) of a node as it left the solver

    def _added(self, meas, values):
        """Keyframe measurement factors ``{kind: factor}`` as the solver gets them: as they are
        (relinearized by the solver) or frozen at the prediction ``values``."""
        return meas if self.relinearize else {kind: factors.freeze(f, values) for kind, f in meas.items()}

    def _grow(self, k, pose, values):
        """The field's nodes around keyframe k's prediction ``pose`` (:meth:`GrowingField.grow`):
        their values go into ``values``; returns (growth, its factors: residuals then edge
        priors, the node keys' timestamps)."""
        if self.field is None:
            return None, [], {}
        lat, lon, _ = earth.ecef_to_geodetic(*pose.translation())
        growth = self.field.grow(lat, lon, self.builder.kf.t[k])
        for n in growth.nodes:
            values.insert(N(n), np.zeros(1))
        made = [factors.linear_vector_factor([N(n) for n in ids], c) for ids, c in growth.rows]
        made += [factors.map_error_prior(N(n), self.field.prior_sigma) for n in growth.priors]
        return growth, made, {N(n): self.builder.kf.t[k] for n in growth.seen}

    def _placed(self, growth, made, slots):
        """After the update that added ``growth``'s factors ``made`` (first in its graph) at the
        solver's ``slots``: record the edge priors' slots (and, with ``keep``, the factors)."""
        if growth is None:
            return
        slots = list(slots)[:len(made)]
        self.field.placed(growth.priors, slots[len(growth.rows):])
        if self.keep:
            for slot in growth.removed_slots:
                del self.field_factors[slot]
            self.field_factors.update(zip(slots, made))

    def _at_nodes(self, values, meas):
        """``values`` with the current estimate of the field nodes the gravity factor reads
        (where they are not new), for linearizing it at the prediction."""
        gravity = meas.get("gravity")
        if self.field is None or gravity is None:
            return values
        values = gtsam.Values(values)
        for key in gravity.keys()[2:]:
            if not values.exists(key):
                values.insert(key, self.solver.vector(key))
        return values

    def _solved(self, k, values, graph, made, stamps, growth):
        """``solver.update`` adding keyframe k's ``values`` and ``graph`` (the field's factors
        ``made`` first), then the field's bookkeeping."""
        slots = self.solver.update(graph, values, k, stamps, growth.removed_slots if growth else ())
        self._placed(growth, made, slots)

    def start(self):
        """Keyframe 0: priors and its measurements."""
        builder, solver = self.builder, self.solver
        state, bias = builder.initial_state()
        self.map_error = np.zeros(1) if builder.map_error.enabled and self.field is None else None
        self.travelled_m = 0.0
        values = keyframe_values(0, state.pose(), state.velocity(), bias, self.map_error)
        growth, made, stamps = self._grow(0, state.pose(), values)
        graph = _graph(made)
        graph.push_back(builder.priors(state, bias))
        meas = builder.measurement_factors(0, state.pose(), state.velocity())
        if self.keep:
            self.kept = (builder.priors(state, bias), list(meas.values()), [])
        for f in self._added(meas, values).values():
            graph.add(f)
        self._solved(0, values, graph, made, stamps, growth)
        self.pose, self.vel, self.bias = self.record(0)
        if self.map_error is not None:
            self.map_error = solver.vector(M(0))

    def step(self, k):
        """Add keyframe k + 1."""
        builder, solver = self.builder, self.solver
        tick = time.perf_counter()
        imu_factor, params, end = builder.imu_factor(k, gtsam.NavState(self.pose, self.vel), self.bias)
        process, new_map_error = [imu_factor], None
        if self.map_error is not None:
            self.travelled_m += float(np.linalg.norm(end.pose().translation() - self.pose.translation()))
            if builder.map_error_kf[k + 1]:
                process.append(builder.map_error_link(builder.map_error_head[k], k + 1, self.travelled_m))
                new_map_error, self.travelled_m = builder.predict_map_error(self.map_error, self.travelled_m), 0.0
        values = keyframe_values(k + 1, end.pose(), end.velocity(), self.bias, new_map_error)
        growth, made, stamps = self._grow(k + 1, end.pose(), values)
        meas = builder.measurement_factors(k + 1, end.pose(), end.velocity())
        at = self._at_nodes(values, meas)
        measured = self._added(meas, at)
        due = self.innovations.due(k + 1, meas)
        try:
            if due:
                self._solved(k + 1, values, _graph([*made, *process]), made, stamps, growth)
                for kind in due:
                    self.innovations.add(k + 1, kind, meas[kind], at, solver.joint)
                solver.update(_graph(measured.values()), gtsam.Values(), None)
            else:
                self._solved(k + 1, values, _graph([*made, *process, *measured.values()]), made, stamps, growth)
        except RuntimeError as exc:
            if not _is_indeterminate(exc):
                raise
            builder.counters["solver_restarts"] += 1
            solver.restart(k + 1)
            graph, meas = builder.priors(end, self.bias, k + 1), {}
            values = keyframe_values(k + 1, end.pose(), end.velocity(), self.bias, new_map_error)
            if self.map_error is not None and new_map_error is None:     # the fresh solver needs the latest M
                values.insert(M(builder.map_error_head[k + 1]), self.map_error)
            if self.keep:
                self.kept[0].push_back(graph)
            if self.field is not None:                                   # fresh nodes for the fresh solver
                self.field.reset()
                if self.keep:                # the old nodes' factors stay in the whole-run graph as they are
                    self.kept[0].push_back(_graph(self.field_factors.values()))
                    self.field_factors = {}
            growth, made, stamps = self._grow(k + 1, end.pose(), values)
            restarted = _graph(made)
            restarted.push_back(graph)
            self._solved(k + 1, values, restarted, made, stamps, growth)
        self.pose, self.vel, self.bias = self.record(k + 1)
        if new_map_error is not None:
            self.map_error = solver.vector(M(k + 1))
        if self.field is not None:        # the nodes leaving the window: their last estimate
            gone = self.field.forget(solver.horizon(builder.kf.t[k + 1]))
            self.left_nodes.update(node_estimates(gone, solver.vector, solver.marginal))
        mapping = solver.rebase_if_due(k + 1)
        if mapping is not None and self.field is not None:
            self.field.reslot(mapping)
        self.latency.append(time.perf_counter() - tick)
        if self.keep:
            for f in process:
                self.kept[0].add(f)
            self.kept[1].extend(meas.values())
            self.kept[2].append(params)
        if self.progress:
            self.progress(k + 1)


def _run_online(run):
    """Run an online mode (:class:`_Isam2Run`, :class:`_FixedLagRun`) over every keyframe of a
    whole-run builder. Returns (tracks, latencies, info)."""
    run.loop.start()
    for k in range(run.builder.n_kf - 1):
        run.loop.step(k)
    return run.finish()


class _IncrementalSolver:
    """The marginals of an online solver whose ISAM2 is ``self.isam2()``."""

    def joint(self, keys):
        """The joint marginal covariance of ``keys``, their blocks in that order."""
        return self.isam2().jointMarginalCovariance(list(keys)).fullMatrix()

    def covariances(self, keys):
        """Each key's marginal covariance, the diagonal blocks of their joint marginal: one
        marginalization for the keys of a keyframe instead of one per key, a fifth of the time
        at the fixed-lag smoother's lagged keyframe, deep in the Bayes tree (the same to 1e-9)."""
        joint = self.isam2().jointMarginalCovariance(list(keys))
        return [joint.at(key, key) for key in keys]


class _Isam2(_IncrementalSolver):
    """Full-history ISAM2 as an online solver of :class:`_OnlineLoop` (wildfire off: only the
    newest keyframe's estimate is kept up to date, see :func:`isam2_params`)."""

    def __init__(self, config):
        self.params = isam2_params(config, wildfire_threshold=np.inf)
        self.isam = gtsam.ISAM2(self.params)

    def update(self, graph, values, k, stamps=None, remove=()):
        """Add ``graph`` and ``values`` (removing the factor slots ``remove``); returns the new
        factors' slots."""
        return self.isam.update(graph, values, list(remove)).getNewFactorsIndices()

    @staticmethod
    def horizon(t):
        """Nothing is marginalized."""
        return -np.inf

    @staticmethod
    def rebase_if_due(k):
        return None

    def isam2(self):
        return self.isam

    def estimate(self, k):
        return _estimate(self.isam, k)

    def marginal(self, key):
        return self.isam.marginalCovariance(key)

    def vector(self, key):
        return self.isam.calculateEstimateVector(key)

    def restart(self, k):
        self.isam = gtsam.ISAM2(self.params)


class _Isam2Run:
    """Full-history ISAM2, one update per keyframe; at the end the whole trajectory
    re-linearized once (one Gauss-Newton step), after the ISAM2 is released (the step's
    linear system and the ISAM2's Bayes tree are each about as large as the whole run)."""

    def __init__(self, builder, progress=None):
        self.builder, self.solver, self.causal = builder, _Isam2(builder.config), TrackRecorder()
        self.loop = _OnlineLoop(builder, self.solver, lambda k: _record(self.causal, self.solver, builder, k),
                                progress, keep=True)

    def finish(self):
        """(tracks ``causal`` and ``smoothed``, latencies, info)."""
        builder, isam = self.builder, self.solver.isam
        native, custom, imu_params = self.loop.kept
        info = {"graph_factors": int(isam.getFactorsUnsafe().nrFactors()), "graph_variables": int(isam.size())}
        causal = self.causal.track()
        estimate = isam.calculateBestEstimate()
        self.solver.isam = isam = None      # free its Bayes tree before the whole run is re-linearized
        custom = custom + list(self.loop.field_factors.values())
        if builder.counters["solver_restarts"]:        # keyframes before the last restart: causal
            estimate = gtsam.Values(estimate)
            for k, (pose, vel, bias) in enumerate(zip(*states_from_track(causal))):
                if not estimate.exists(X(k)):
                    estimate.insert(keyframe_values(k, pose, vel, bias))
                if builder.map_error_kf[k] and not estimate.exists(M(k)):
                    estimate.insert(M(k), np.zeros(1))
            if builder.field_nodes is not None:        # the field's nodes before it: their prior mean
                for key in native.keyVector():
                    if gtsam.Symbol(key).chr() == ord("n") and not estimate.exists(key):
                        estimate.insert(key, np.zeros(1))
        smoothed, _, _, (values, marginals) = _gauss_newton(builder, native, custom, imu_params, estimate, 1)
        info["innovations"] = self.loop.innovations.innovations()
        if builder.field_nodes is not None:
            info.update(_field_info(builder, node_estimates(builder.field_nodes, values.atVector,
                                                            marginals.marginalCovariance)))
        return {"causal": causal, "smoothed": smoothed}, np.array(self.loop.latency), info


def run_isam2(builder, progress=None):
    """Full-history ISAM2 (:class:`_Isam2Run`). Returns (tracks, latencies, info)."""
    return _run_online(_Isam2Run(builder, progress))


def _regularized(builder, graph, values, solve):
    """``solve(graph)`` and the graph solved: with weak priors at ``values``
    (:func:`_weak_priors`, counted in ``solver_regularized``) when GTSAM finds the system
    indeterminate."""
    try:
        return solve(graph), graph
    except RuntimeError as exc:
        if not _is_indeterminate(exc):
            raise
    builder.counters["solver_regularized"] += 1
    graph = gtsam.NonlinearFactorGraph(graph)
    graph.push_back(_weak_priors(builder, values))
    return solve(graph), graph


class QRMarginals:
    """Marginal covariances of ``graph`` linearized at ``values``, from its multifrontal QR
    Bayes tree (:func:`_eliminate`).

    They hold where GTSAM's Cholesky marginals (``gtsam.Marginals``, its only factorization in
    Python) find the system indeterminate, and cost a small fraction of a fresh ISAM2's batch
    update, which was used before (90-min graph: 2 s against 100 s; equal to 1e-10).
    """

    def __init__(self, graph, values):
        self.tree = _eliminate(graph, values)

    def marginalCovariance(self, key):  # noqa: N802 (GTSAM's name)
        return np.linalg.inv(self.tree.marginalFactor(key, gtsam.EliminateQR).information())

    def covariances(self, keys):
        """Each key's marginal covariance (for :func:`_record`)."""
        return [self.marginalCovariance(key) for key in keys]


def _eliminate(graph, values):
    """``graph`` linearized at ``values`` and eliminated: COLAMD ordering, multifrontal QR."""
    linear = graph.linearize(values)
    ordering = gtsam.Ordering.Colamd(gtsam.VariableIndex(linear))
    return linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)


def _step(builder, graph, values):
    """The Gauss-Newton step of ``graph`` at ``values`` (:func:`_eliminate`: 60 times faster
    than a fresh ISAM2's batch update on a 30-min graph, the same step), and the graph solved
    (:func:`_regularized`)."""
    return _regularized(builder, graph, values, lambda g: _eliminate(g, values).optimize())


def _gauss_newton(builder, native, custom, imu_params, values, max_iterations, progress=None):
    """Gauss-Newton with step control over a whole run, QR.

    Each iteration re-sets the IMU factors' gravitation at the current estimate, linearizes
    every factor there and solves (:func:`_step`); the step is
    halved (at most :data:`MAX_STEP_HALVINGS` times, counted in ``step_halvings``) while it
    increases the nonlinear error. The iterations stop, converged, at a step that changes the
    error by less than ``batch_relative_decrease`` of it; unconverged when halving cannot
    decrease it or after ``max_iterations``.

    Parameters
    ----------
    builder : GraphBuilder
    native : gtsam.NonlinearFactorGraph
        The native factors (priors, IMU factors, map-error links).
    custom : list of gtsam.CustomFactor
        The measurement factors.
    imu_params : list
        Each IMU factor's preintegration params (the gravitation is re-set in place).
    values : gtsam.Values
        The initial estimate.
    max_iterations : int
    progress : callable, optional
        Called with the number of iterations done.

    Returns
    -------
    track : Track
        The estimate, with marginal covariances there (:class:`QRMarginals`).
    seconds : ndarray
        Wall time of each iteration.
    convergence : dict
        ``converged`` (bool), ``iterations``, ``error_decrease`` (the last step's decrease of the
        nonlinear error relative to it) and ``nonlinear_error`` (the final error, half the sum
        of squared whitened residuals).
    (values, marginals)
        The estimate and its :class:`QRMarginals`.
    """
    graph = gtsam.NonlinearFactorGraph(native)
    for f in custom:
        graph.add(f)
    tolerance = builder.config.batch_relative_decrease
    times, converged = [], False
    for it in range(max_iterations):
        tick = time.perf_counter()
        _set_all_gravitation(builder, imu_params, values)
        delta, solved = _step(builder, graph, values)
        error, step = solved.error(values), 1.0
        candidate = values.retract(delta)
        candidate_error = solved.error(candidate)
        while candidate_error > error and step > 0.5**MAX_STEP_HALVINGS:
            step *= 0.5
            builder.counters["step_halvings"] += 1
            candidate = values.retract(delta.scale(step))
            candidate_error = solved.error(candidate)
        decrease = (error - candidate_error) / error if error > 0 else 0.0
        if candidate_error <= error:
            values, error = candidate, candidate_error
        times.append(time.perf_counter() - tick)
        if progress:
            progress(it + 1)
        converged = abs(decrease) < tolerance
        if converged or decrease < 0:
            break
    marginals, _ = _regularized(builder, solved, values, lambda g: QRMarginals(g, values))
    smoothed = TrackRecorder()
    for k in range(builder.n_kf):
        _record(smoothed, marginals, builder, k,
                (values.atPose3(X(k)), values.atVector(V(k)), values.atConstantBias(B(k))))
    convergence = {"converged": bool(converged), "iterations": len(times), "error_decrease": float(decrease),
                   "nonlinear_error": float(error)}
    return smoothed.track(), np.array(times), convergence, (values, marginals)


def _weak_priors(builder, values, scale=1e3):
    """Priors at ``values`` on every keyframe with ``scale`` x the initial uncertainty: they
    make an indeterminate whole-run system solvable while adding no information that matters
    (1e3 x 100 m on position)."""
    graph = gtsam.NonlinearFactorGraph()
    for k in range(builder.n_kf):
        pose, vel, bias = values.atPose3(X(k)), values.atVector(V(k)), values.atConstantBias(B(k))
        graph.push_back(builder.priors(gtsam.NavState(pose, vel), bias, k, scale=scale))
    return graph


def _set_all_gravitation(builder, imu_params, values):
    for k, params in enumerate(imu_params):
        builder.set_gravitation(k, params, values.atPose3(X(k)).translation(), values.atPose3(X(k + 1)).translation())


class _FixedLag(_IncrementalSolver):
    """GTSAM's IncrementalFixedLagSmoother as an online solver of :class:`_OnlineLoop`."""

    def __init__(self, builder):
        cfg = builder.config
        self.t, self.keys, self.dt_kf_s = builder.kf.t, builder.state_keys, cfg.dt_kf_s
        # With a map-error field, one keyframe at a time: marginalizing several keyframes and
        # their lattice nodes in one GTSAM update moved error-free 5-min solutions by 3-18 mm
        # (0.9 mm one at a time; GTSAM's fixed-lag marginalization is known to be fragile
        # where the keys are not leaves of the Bayes tree, borglab/gtsam#1638).
        block_s = cfg.dt_kf_s if builder.growing_field is not None else cfg.fixed_lag_block_s
        self.block_kf = max(1, int(round(block_s / cfg.dt_kf_s)))
        self.lag_blocks = int(np.ceil(cfg.lag_s / (self.block_kf * cfg.dt_kf_s) - 1e-9))
        self.rebase_kf = max(1, int(round(cfg.fixed_lag_rebase_s / cfg.dt_kf_s)))
        self.params = isam2_params(cfg)
        self.smoother = self._fresh()
        self.first = 0            # first keyframe held by the present smoother

    def _fresh(self):
        """An empty smoother whose lag is ``lag_blocks`` blocks (the timestamps' unit)."""
        return gtsam.IncrementalFixedLagSmoother(float(self.lag_blocks), self.params)

    def block(self, t):
        """The block of keyframe time ``t`` (s): the timestamp GTSAM gets for keys stamped at
        ``t``. Keyframes in blocks of ``block_kf``: GTSAM marginalizes the keys whose block is
        more than ``lag_blocks`` before the newest one's, a whole block at a time (the window
        keeps at least ``lag_s``: ``lag_blocks`` = ceil(lag_s / block length))."""
        return float(int(round((t - self.t[0]) / self.dt_kf_s)) // self.block_kf)

    def update(self, graph, values, k, stamps=None, remove=()):
        """Add ``graph`` and ``values``, keyframe k's (None when they add no keyframe), with the
        times ``stamps`` (s) of other keys (the field's nodes), removing the factor slots
        ``remove``; returns the new factors' slots."""
        blocks = {key: self.block(t) for key, t in (stamps or {}).items()}
        if k is not None:
            blocks.update(dict.fromkeys(self.keys(k), self.block(self.t[k])))
        self.smoother.update(graph, values, blocks, list(remove))
        return self.smoother.getISAM2Result().getNewFactorsIndices()

    def horizon(self, t):
        """Keys last stamped before this time (at keyframe time ``t``) are marginalized now or
        at the next keyframe: those whose block is before the next keyframe's less
        ``lag_blocks``, i.e. stamped before that block's first keyframe (half a keyframe
        earlier, clear of rounding)."""
        first_kf = (self.block(t + self.dt_kf_s) - self.lag_blocks) * self.block_kf
        return self.t[0] + (first_kf - 0.5) * self.dt_kf_s

    def rebase_if_due(self, k):
        """Every ``fixed_lag_rebase_s``: :meth:`rebase`, returning its slot mapping; else None."""
        return self.rebase() if k % self.rebase_kf == 0 else None

    def rebase(self):
        """Replace the smoother by a fresh one holding the same factors (the measurement
        factors as they were added, custom or frozen), linearization point and timestamps (the
        same solution: the factors are linearized at the same point). GTSAM keeps an empty slot
        for every factor the smoother has marginalized out, four per keyframe here, so its
        memory otherwise grows with the run (``experiments/long_run_memory.py``). Returns
        {old factor slot: new slot}."""
        old = self.smoother
        stored, graph, kept = old.getFactors(), gtsam.NonlinearFactorGraph(), []
        for i in range(stored.size()):
            factor = stored.at(i)
            if factor is not None:
                graph.add(factor)
                kept.append(i)
        self.smoother = self._fresh()
        self.smoother.update(graph, old.getLinearizationPoint(), old.timestamps())
        return dict(zip(kept, self.smoother.getISAM2Result().getNewFactorsIndices()))

    def isam2(self):
        return self.smoother.getISAM2()

    def estimate(self, k):
        return _estimate(self.smoother, k)

    def marginal(self, key):
        return self.smoother.marginalCovariance(key)

    def vector(self, key):
        return self.smoother.calculateEstimateVector(key)

    def restart(self, k):
        self.smoother = self._fresh()
        self.first = k


class _FixedLagRun:
    """GTSAM's IncrementalFixedLagSmoother, one update per keyframe; each keyframe's estimate
    is recorded right after its update (``causal``) and ``floor(lag_s / dt_kf_s) - 1``
    keyframes after it (``lagged``;
    :class:`_FixedLag` marginalizes it up to a block later); ``recorder``: the class collecting
    each track (e.g. one that keeps nothing, to measure the smoother's own memory;
    experiments/long_run_memory.py)."""

    def __init__(self, builder, progress=None, recorder=TrackRecorder):
        cfg = builder.config
        self.builder, self.solver = builder, _FixedLag(builder)
        self.causal, self.lagged = recorder(), recorder()
        self.lag_kf = max(0, int(np.floor(cfg.lag_s / cfg.dt_kf_s)) - 1)
        self.loop = _OnlineLoop(builder, self.solver, self.record, progress)

    def record(self, k):
        solver, builder = self.solver, self.builder
        # after a restart, keyframes that left the old smoother un-reported are not reported
        if k - self.lag_kf >= solver.first:
            _record(self.lagged, solver, builder, k - self.lag_kf)
        return _record(self.causal, solver, builder, k)

    def finish(self):
        """(tracks ``causal`` and ``lagged``, latencies, info); the last keyframes are
        reported with the lag they reached."""
        builder, solver = self.builder, self.solver
        for j in range(max(solver.first, builder.n_kf - self.lag_kf), builder.n_kf):
            _record(self.lagged, solver, builder, j)
        smoother = solver.smoother
        info = {"graph_factors": int(smoother.getFactors().nrFactors()),
                "graph_variables": int(smoother.calculateEstimate().size()),
                "innovations": self.loop.innovations.innovations()}
        if builder.field_nodes is not None:        # the nodes marginalized on the way, then those held
            held = node_estimates(builder.field_nodes, solver.vector, solver.marginal)
            info.update(_field_info(builder, {**self.loop.left_nodes, **held}))
        return {"causal": self.causal.track(), "lagged": self.lagged.track()}, np.array(self.loop.latency), info


def run_fixed_lag(builder, progress=None, recorder=TrackRecorder):
    """IncrementalFixedLagSmoother (:class:`_FixedLagRun`). Returns (tracks, latencies, info)."""
    return _run_online(_FixedLagRun(builder, progress, recorder))


def dead_reckoning(builder):
    """Keyframe states predicted open loop from the initial state (zero bias), with
    gravitation at the depth sensor's height. Returns (poses, velocities, biases)."""
    state, bias = builder.initial_state()
    poses, vels = [state.pose()], [state.velocity()]
    for k in range(builder.n_kf - 1):
        params, pim = builder.preintegrate(k, bias)
        state = pre.predict_interval(state, params, pim, bias, height=builder.midpoint_height(k))
        poses.append(state.pose())
        vels.append(state.velocity())
    return poses, vels, [bias] * builder.n_kf


def whole_run_graph(builder, poses, vels, biases, prior_state, prior_bias):
    """The batch mode's graph over every keyframe, at the keyframe states (poses, vels,
    biases; map errors zero): priors at ``prior_state`` and ``prior_bias``, CombinedImuFactors
    preintegrated at the given biases, map-error links over the distance along the poses (the
    native factors), and the custom measurement factors; with a map-error field
    (``model = "field"``) its nodes around the poses instead of the map-error states and links
    (:meth:`GraphBuilder.use_map_field`; node values zero, their residuals custom factors).
    Returns (values, native graph, custom factors, each interval's preintegration params)."""
    spatial = builder.map_error.field() is not None
    custom = []
    if spatial:
        r_e = np.array([pose.translation() for pose in poses])
        lat, lon, _ = earth.ecef_to_geodetic(r_e[:, 0], r_e[:, 1], r_e[:, 2])
        custom = builder.use_map_field(lat, lon)
    values = gtsam.Values()
    for k in range(builder.n_kf):
        values.insert(keyframe_values(k, poses[k], vels[k], biases[k],
                                      np.zeros(1) if builder.map_error_kf[k] and not spatial else None))
    for n in (builder.field_nodes.values() if spatial else ()):
        values.insert(N(n), np.zeros(1))
    native = builder.priors(prior_state, prior_bias)
    imu_params = []
    for k in range(builder.n_kf - 1):
        factor, params, _ = builder.imu_factor(k, gtsam.NavState(poses[k], vels[k]), biases[k])
        native.add(factor)
        imu_params.append(params)
    if builder.map_error.enabled and not spatial:     # links over the distance along the initial track
        along = np.concatenate([[0.0], np.cumsum([np.linalg.norm(poses[k + 1].translation() - poses[k].translation())
                                                  for k in range(builder.n_kf - 1)])])
        kfs = np.flatnonzero(builder.map_error_kf)
        for j, k in zip(kfs[:-1], kfs[1:]):
            native.add(builder.map_error_link(j, k, along[k] - along[j]))
    for k in range(builder.n_kf):
        custom.extend(builder.measurement_factors(k, poses[k], vels[k]).values())
    return values, native, custom, imu_params


def run_batch(builder, init_track=None, progress=None):
    """Gauss-Newton with step control over the whole run (:func:`_gauss_newton`), from
    ``init_track`` or dead reckoning, at most ``batch_iterations``. Returns (tracks,
    per-iteration times, info); ``info`` has the graph's size and the convergence report
    (``converged``, ``iterations``, ``error_decrease``, ``nonlinear_error``)."""
    builder.counters = dict.fromkeys(builder.counters, 0)
    poses, vels, biases = states_from_track(init_track) if init_track is not None else dead_reckoning(builder)
    values, native, custom, imu_params = whole_run_graph(builder, poses, vels, biases, *builder.initial_state())
    smoothed, times, convergence, (values, marginals) = _gauss_newton(builder, native, custom, imu_params, values,
                                                                      builder.config.batch_iterations, progress)
    info = {"graph_factors": int(native.size() + len(custom)), "graph_variables": int(values.size()), **convergence}
    if builder.field_nodes is not None:
        info.update(_field_info(builder, node_estimates(builder.field_nodes, values.atVector,
                                                        marginals.marginalCovariance)))
    return {"smoothed": smoothed}, times, info


def _field_info(builder, estimates):
    """Solution info of a map-error field from its node ``estimates`` ({lattice point: (error
    m/s^2, variance)}, :func:`node_estimates`): ``map_error_nodes`` (:func:`field_node_estimates`)
    and ``map_error_field`` (its lattice and model)."""
    lattice, error_field = builder.field_lattice, builder.map_error.field()
    return {"map_error_nodes": field_node_estimates(lattice, estimates),
            "map_error_field": {"lat0_deg": float(np.degrees(lattice.lat0_rad)),
                                "lon0_deg": float(np.degrees(lattice.lon0_rad)), "spacing_m": lattice.spacing_m,
                                "sigma_mgal": error_field.sigma_mgal, "length_km": error_field.length_km,
                                "nodes": len(estimates), "map_identity": builder.map_db.identity}}


def node_estimates(nodes, vector, covariance):
    """{lattice point: (error m/s^2, variance)} of the field ``nodes`` ({lattice point: id}),
    from ``vector(key)`` and ``covariance(key)`` (a solver's, or values' and marginals')."""
    return {p: (float(vector(N(n))[0]), float(covariance(N(n))[0, 0])) for p, n in nodes.items()}


def field_node_estimates(lattice, estimates):
    """The map-error field's nodes as estimated: ``lat_deg``, ``lon_deg``, ``mgal`` (map minus
    truth) and ``sigma_mgal`` (marginal 1-sigma) arrays (:data:`gravnav_fg.solution.MAP_ERROR_NODE_FIELDS`)
    of the node ``estimates`` (:func:`node_estimates`) on ``lattice``."""
    points = np.array(list(estimates), np.int64).reshape(-1, 2)
    lat, lon = lattice.position(points)
    error, variance = np.array(list(estimates.values()), float).reshape(-1, 2).T
    return {"lat_deg": np.degrees(lat), "lon_deg": np.degrees(lon), "mgal": error / earth.MGAL,
            "sigma_mgal": np.sqrt(variance) / earth.MGAL}


def run(stream, map_db, config=None, mode="isam2", progress=False, scenario=None, fix=None, batch_start=None):
    """Run one smoother mode on a stream.

    Parameters
    ----------
    stream : gravnav_fg.stream.Stream
        Sensor data.
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    config : GraphConfig, optional
        Defaults to the scenario's ``[estimator.graph]`` table.
    mode : str
        ``"isam2"``, ``"fixed-lag"`` or ``"batch"``.
    progress : bool
        Show a progress bar.
    scenario : gravnav_fg.scenario.Scenario, optional
        As for :func:`gravnav_fg.ekf.filter.run_ekf`.
    fix : gravnav_fg.measurements.PositionFix, optional
        A handed-over position fix (:class:`gravnav_fg.graph.builder.GraphBuilder`).
    batch_start : gravnav_fg.solution.Solution, optional
        The batch's start when ``batch_init`` is ``"fixed-lag"``: that smoother's solution of
        the same stream with the same configuration (a study's fixed-lag run), whose lagged
        track is the start the batch would otherwise compute itself; its wall time is counted
        in the batch's (``meta["init_wall_s"]``).

    Returns
    -------
    gravnav_fg.solution.Solution
    """
    if mode not in MODES:
        raise ValueError(f"unknown smoother mode {mode!r} (expected one of {', '.join(MODES)})")
    scenario = scenario or estimator_scenario(stream)
    config = config or graph_config_from_scenario(scenario)
    def online(mode, tick):
        smoother = OnlineSmoother(stream.nav_init, stream.imu_rate_hz, stream.log_model, map_db, scenario, mode,
                                  config, fix, tick)
        return run_pushed(smoother, stream)

    if mode != "batch":
        total = int(round((float(stream.imu_t[-1]) - stream.nav_init.t0) / config.dt_kf_s))
        with _progress_bar(progress, total, mode) as tick:
            return online(mode, tick)
    builder = GraphBuilder(stream, map_db, scenario, config, fix)
    started = time.perf_counter()
    with _progress_bar(progress, builder.n_kf - 1, mode) as tick:
        init, given = None, config.batch_init == "fixed-lag" and batch_start is not None
        if given:
            _check_batch_start(batch_start, builder)
            init, started = batch_start.tracks["lagged"], started - batch_start.wall_time_s
        elif config.batch_init == "fixed-lag":       # the fixed-lag smoother's own run (with a field, its nodes)
            init = online("fixed-lag", tick).tracks["lagged"]
        elif config.batch_init == "pmf":
            from ..pmf import run_pmf, start_track
            # the nominal track's epochs start one propagation interval after the first keyframe
            init = start_track(run_pmf(stream, map_db, scenario=scenario)).nearest(builder.kf.t)
        init_wall_s = time.perf_counter() - started if init is not None else None
        tracks, latency, info = run_batch(builder, init)
    meta = {"batch_init": config.batch_init, "start_given": given,
            **({"init_wall_s": init_wall_s} if init_wall_s is not None else {})}
    return _solution("batch", builder, (tracks, latency, info), "smoothed", started, meta)


def _check_batch_start(solution, builder):
    """Refuse a batch start that is not a fixed-lag solution with one lagged estimate per
    keyframe of ``builder`` at its times."""
    lagged = solution.tracks.get("lagged")
    if solution.estimator != "fixed-lag" or lagged is None or not np.array_equal(lagged.t, builder.kf.t):
        raise ValueError(f"the batch's start must be a fixed-lag solution of the same stream (keyframes at "
                         f"{builder.kf.t[0]!r}..{builder.kf.t[-1]!r} s, {builder.n_kf}); got {solution.estimator!r}")


@contextlib.contextmanager
def _progress_bar(show, total, desc):
    """A keyframe progress bar's ``tick(n)`` callable (None without ``show``)."""
    if not show:
        yield None
        return
    from tqdm import tqdm
    with tqdm(total=total, desc=desc, unit="kf", mininterval=1.0) as bar:
        yield lambda n: bar.update(1)


def _solution(mode, builder, result, primary, started, meta=None):
    """The :class:`gravnav_fg.solution.Solution` of a mode's (tracks, latencies, info)."""
    tracks, latency, info = result
    cfg = builder.config
    map_error = "field" if builder.field_nodes is not None else "along-track" if builder.map_error.enabled else "none"
    meta = {"mode": mode, "dt_kf_s": cfg.dt_kf_s, "lookup": cfg.lookup, "gradient": cfg.gradient,
            "covariance_stride": cfg.covariance_stride, "map_error_model": map_error, **(meta or {})}
    innovations, nodes = info.pop("innovations", {}), info.pop("map_error_nodes", {})
    meta.update(info)
    return Solution(estimator=mode, tracks=tracks, primary=primary, innovations=innovations,
                    counters=dict(builder.counters), wall_time_s=time.perf_counter() - started,
                    update_latency_s=latency, meta=meta, map_error_nodes=nodes)


class OnlineSmoother:
    """The ``isam2`` or ``fixed-lag`` smoother fed sample by sample (the online interface;
    :func:`run` of those modes is a loop over it, :func:`gravnav_fg.online.run_pushed`).

    Push the samples in time order over all sensors (:mod:`gravnav_fg.online`). A keyframe is
    added (:class:`.builder.KeyframeAccumulator`) once a sample later than every reading
    nearest to it has arrived, the depth sensor has reached its interval's midpoint and the
    IMU has reached the next keyframe (so that the last keyframe is known to be last only at
    :meth:`finish`): the smoother runs about 1.5 keyframe intervals (and at most one depth
    interval) behind the newest sample. Read :meth:`estimate` whenever wanted.

    Parameters
    ----------
    nav_init : gravnav_fg.stream.NavInit
    imu_rate_hz : float
    log_model : str
    map_db : gravnav_fg.gravity.mapdb.MapDatabase
    scenario : gravnav_fg.scenario.Scenario
    mode : str
        ``"fixed-lag"`` (tracks ``causal`` and ``lagged``) or ``"isam2"`` (``causal``; at
        :meth:`finish` also ``smoothed``).
    config : GraphConfig, optional
        Default the scenario's ``[estimator.graph]`` table.
    fix : gravnav_fg.measurements.PositionFix, optional
        See :class:`.builder.GraphBuilder`.
    progress : callable, optional
        Called with the number of keyframes added.
    """

    def __init__(self, nav_init, imu_rate_hz, log_model, map_db, scenario, mode="fixed-lag", config=None, fix=None,
                 progress=None):
        if mode not in ("isam2", "fixed-lag"):
            raise ValueError(f"unknown online smoother mode {mode!r} (expected isam2 or fixed-lag)")
        config = config or graph_config_from_scenario(scenario)
        self.mode, self.started = mode, time.perf_counter()
        self.builder = GraphBuilder.online(nav_init, imu_rate_hz, log_model, map_db, scenario, config, fix)
        self.run = (_FixedLagRun if mode == "fixed-lag" else _Isam2Run)(self.builder, progress)
        self.order = TimeOrder()
        self.added = 0            # keyframes added to the smoother

    def push_imu(self, t, dtheta, dv):
        """IMU increments ending at ``t`` (a scalar and (3,) vectors, or a block (N,), (N, 3))."""
        refuse_non_finite("IMU", t, dtheta, dv)
        self.order.check(t, "IMU")
        self.builder.imu_buffer.push(t, dtheta, dv)
        self.order.arrive(t, "IMU")
        self.builder.accumulator.now = self.order.now
        self._advance()

    def push_log(self, t, v):
        """A log velocity (2,) m/s at ``t``."""
        refuse_non_finite("log", t, v)
        self.order.arrive(t, "log")
        self.builder.accumulator.add_log(t, v)
        self._advance()

    def push_gravity(self, t, g):
        """A gravimeter reading (m/s^2) at ``t``."""
        refuse_non_finite("gravimeter", t, g)
        self.order.arrive(t, "gravimeter")
        self.builder.accumulator.add_gravity(t, g)
        self._advance()

    def push_depth(self, t, h):
        """A depth-sensor height (m, up) at ``t``."""
        refuse_non_finite("depth", t, h)
        self.order.arrive(t, "depth")
        self.builder.accumulator.add_depth(t, h)
        self._advance()

    def _advance(self, final=False):
        builder = self.builder
        acc, imu, step = builder.accumulator, builder.imu_buffer, builder.accumulator.step
        while builder.n_kf * step <= imu.last and acc.closable(builder.n_kf, final):
            builder.close_keyframe()
        if final:
            builder.last_kf = builder.n_kf - 1
            if builder.fix is not None:
                builder.fix_kf = min(builder.fix_kf, builder.last_kf)
        while self.added < builder.n_kf:
            k = self.added
            if not final and imu.last < (k + 1) * step:      # not known yet whether k is the last
                break
            if k and not imu.ready(k * step, final):
                break
            if k:
                self.run.loop.step(k - 1)
            else:
                self.run.loop.start()
            self.added += 1

    def _recorders(self):
        return {"causal": self.run.causal} | ({"lagged": self.run.lagged} if self.mode == "fixed-lag" else {})

    def estimate(self):
        """The newest estimates: {track name: one-epoch Track} (``causal``, and ``lagged`` in
        the fixed-lag mode; empty before the first keyframe)."""
        return {name: rec.latest() for name, rec in self._recorders().items() if len(rec)}

    def recorded(self):
        """{track name: epochs recorded so far}."""
        return {name: len(rec) for name, rec in self._recorders().items()}

    def track_rows(self, name, start):
        """Track ``name``'s epochs from ``start`` on (in the order recorded)."""
        return self._recorders()[name].track(start)

    def finish(self):
        """Add the keyframes still waiting and return the :class:`gravnav_fg.solution.Solution`."""
        if not self.builder.imu_buffer.last:
            raise ValueError("no IMU sample was pushed; the smoother needs at least one keyframe")
        self._advance(final=True)
        meta = {"lag_s": self.builder.config.lag_s} if self.mode == "fixed-lag" else {}
        return _solution(self.mode, self.builder, self.run.finish(),
                         "lagged" if self.mode == "fixed-lag" else "smoothed", self.started, meta)


def run_graph(name, stream, map_db, scenario, lag_s=None, progress=False, batch_start=None):
    """Entry point of :func:`gravnav_fg.estimators.run_estimator` for the smoother modes
    (``lag_s``, if given, overrides the ``[estimator.graph]`` table's; ``batch_start`` as for
    :func:`run`)."""
    return run(stream, map_db, graph_config_from_scenario(scenario, lag_s=lag_s), mode=name, progress=progress,
               scenario=scenario, batch_start=batch_start)

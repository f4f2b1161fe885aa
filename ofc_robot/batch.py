"""
Batch simulation: many sampled closed loops advanced together, one numpy operation per step.

:func:`simulate_batch` runs the algorithm of :func:`ofc_robot.simulation.simulate_sampled`
(same integer-nanosecond sample times, same delay line for the poses, same plant RK4
substeps, same events, same observer discretization, same sampled-data scheme, same control
law, same reference) for ``n`` robots at once. It implements no equation itself: it calls the
library's functions (:func:`~ofc_robot.model.rk4_substeps`,
:func:`~ofc_robot.observer.pose_terms` and :func:`~ofc_robot.observer.advance`,
:func:`~ofc_robot.sampled.model_step` and :func:`~ofc_robot.sampled.hold_correction` of the
schemes, :func:`~ofc_robot.controller.control_signals`,
:func:`~ofc_robot.controller.tracking_errors` and
:func:`~ofc_robot.simulation.observation_error_norm` for the logged columns, the profiles' pose
and velocity functions) with ``xp=numpy`` and arrays of shape ``(n,)`` where the scalar loop
passes ``math`` and floats. So each run reproduces ``simulate_sampled(scenario)`` to
round-off: the same IEEE operations in the same order, ``+ - * / sqrt`` correctly rounded in
both, and only ``cos``, ``sin``, ``asin``, ``tanh``, ``exp`` and ``log1p`` possibly an ulp
apart between ``math`` and numpy.

Both schemes run (``midpoint``, the default of the nodes, and ``zoh``), with pose latency,
latency jitter and computation delay. Where the runs differ in what the loop does at a
sample (their newest pose is of another age, their first torque came later), the batch splits
them into groups that take the same steps, so that each run still takes its own
simulate_sampled steps.

The adaptation extension (``adaptation.method`` ``regressor`` or ``disturbance-observer``)
runs as :class:`~ofc_robot.adaptation.AdaptiveExtension` does for one run: ``theta_hat`` of
every run in an array of shape ``(4, n)``, updated by the extension's own step
(:func:`~ofc_robot.adaptation.updated_estimate`, ``xp=numpy``), the observer, the prediction
and the law on the estimated damping and on the torques plus the estimated bias, the bias
taken off the torque sent. The plant's slope and
Coulomb friction (``disturbance``) enter its RK4 substeps as in ``simulate_sampled``. With
both off the batch takes the steps it took without them.

It refuses what it does not model (:func:`unsupported_settings`): ``recovery.enabled``.

The runs may differ in anything that does not change the time grid: initial pose, wheel
speeds and estimate, robot parameters, observer and controller gains, reference profile and
reference pose, events, pose latency, its jitter and seed; they must share the control rate,
the duration, the observer method, ``max_substep``, the sampling scheme,
``computation_delay``, ``latency_compensation``, ``adaptation`` and ``disturbance``. A
:class:`BatchRun` adds what a scenario cannot say: a plant whose parameters differ from the
ones that the observer and the controller use (model mismatch), Gaussian noise on the measured
pose with its own seed, and a per-wheel torque limit.
"""

import copy
from dataclasses import dataclass, field, fields
import math
import time
from types import SimpleNamespace

import numpy as np
from ofc_robot.adaptation import ESTIMATE_NAMES, make_extension, updated_estimate
from ofc_robot.baselines import make_baseline
from ofc_robot.controller import (control_signals, ControllerGains, ControlOutput,
                                  ReferenceSample, tracking_errors)
from ofc_robot.model import (require_finite_vector, require_positive, rk4_substeps, RobotModel,
                             RobotParameters, substep_count)
from ofc_robot.observer import (advance, OBSERVER_METHODS, OBSERVER_STATE_NAMES,
                                PassiveObserver, pose_terms, velocity_estimate)
from ofc_robot.reference import (constant_twist_pose, ConstantTwist, NearestBranch,
                                 tanh_stop_pose, tanh_stop_velocities, TanhStop)
from ofc_robot.sampled import (check_scheme, hold_correction, MIDPOINT_PASSES, model_step,
                               PREDICTION_SUBSTEP)
from ofc_robot.sampled_loop import arrival_delays_ns
from ofc_robot.scenario import POSE_FIELDS, Scenario
from ofc_robot.simulation import (apply_initial_events, check_pose_latency, ns_to_s,
                                  observation_error_norm, period_ns, SimulationResult,
                                  TRAJECTORY_COLUMNS)

NON_FINITE_POLICIES = ('raise', 'flag')
# Scenario fields that change what every sample does: the runs of a batch share them.
SHARED_LOOP_FIELDS = ('sampling_scheme', 'computation_delay', 'latency_compensation')
# Scenario fields of the plant and of the law that the runs of a batch share: the adaptation
# extension (off, or one law for every run) and the plant's disturbance.
SHARED_MODEL_FIELDS = ('adaptation', 'disturbance')
# first_start of a run that has sent no torque yet (a period later than any).
NO_TORQUE = np.iinfo(np.int64).max // 4
PLANT_COLUMNS = ('x', 'y', 'phi', 'omega_1', 'omega_2')
# Closed-form references of one kind are evaluated with numpy once a batch holds at least
# this many distinct ones; fewer are evaluated one by one with VirtualRobot.sample.
VECTORIZE_REFERENCES_FROM = 4
# Samples of measurement noise drawn at once per run (the stream does not depend on it).
NOISE_BLOCK = 256


@dataclass(frozen=True)
class BatchRun:
    """
    One run of a batch: a scenario, and optionally a mismatched plant and measurement noise.

    Attributes
    ----------
    scenario : Scenario
        What the observer and the controller know, and the initial conditions.
    plant_robot : RobotParameters or None
        Parameters of the simulated plant; ``None`` (the default) for ``scenario.robot``.
        The observer and the controller always use ``scenario.robot``.
    pose_noise_std : float or tuple of float
        Standard deviation of the Gaussian noise added to the measured ``(x, y, phi)``
        [m, m, rad]; one number for all three. Zero (the default) for exact measurements.
    noise_seed : int or None
        Seed of the run's own ``numpy.random.default_rng``; required when there is noise.
        At sample ``k`` the measured pose is ``eta + rng.normal(0.0, pose_noise_std)``, the
        ``k``-th draw of three, as the plant simulator node does.
    torque_limit : float or None
        Per-wheel torque limit [N m]; ``None`` (the default) for none. As in the nodes (the
        controller saturates what it sends and keeps what it sent for its prediction, the
        observer integrates the saturated torque), the plant, the observer and the scheme's
        torque history receive each torque clipped to ``[-torque_limit, torque_limit]``; the
        recorded ``tau_1`` and ``tau_2`` stay the law's torques, so that they show what the
        law asked for.

    """

    scenario: Scenario
    plant_robot: RobotParameters = None
    pose_noise_std: tuple = (0.0, 0.0, 0.0)
    noise_seed: int = None
    torque_limit: float = None

    def __post_init__(self):
        """Validate the run, naming the field that is wrong."""
        if not isinstance(self.scenario, Scenario):
            raise ValueError(f'scenario must be a Scenario, got {type(self.scenario).__name__}')
        # The plant of a run is BatchRun.plant_robot: one way to say it, never two.
        if self.scenario.plant_robot is not None:
            raise ValueError('the batch simulator takes the simulated robot from '
                             "BatchRun.plant_robot, not from the scenario's plant_robot")
        if self.plant_robot is not None and not isinstance(self.plant_robot, RobotParameters):
            raise ValueError('plant_robot must be RobotParameters or None, got '
                             f'{type(self.plant_robot).__name__}')
        std = self.pose_noise_std
        if isinstance(std, (int, float)) and not isinstance(std, bool):
            std = (std, std, std)
        std = require_finite_vector('pose_noise_std', std, 3)
        if min(std) < 0.0:
            raise ValueError(f'pose_noise_std must be >= 0, got {list(std)}')
        object.__setattr__(self, 'pose_noise_std', std)
        if self.noisy:
            seed = self.noise_seed
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError('noise_seed must be an integer >= 0 when pose_noise_std is '
                                 f'not zero, got {seed!r}')
        if self.torque_limit is not None:
            object.__setattr__(self, 'torque_limit',
                               require_positive('torque_limit', self.torque_limit))

    @property
    def noisy(self):
        """Return True when the measured pose is noisy."""
        return any(self.pose_noise_std)

    @property
    def plant(self):
        """Return the parameters of the simulated plant."""
        return self.scenario.robot if self.plant_robot is None else self.plant_robot


@dataclass
class BatchResult:
    """
    The runs of a batch.

    Attributes
    ----------
    runs : tuple of BatchRun
        What was simulated, in order.
    rate_hz : float
        Control rate [Hz].
    observer_method : str
        Observer discretization.
    t : numpy.ndarray
        Sample times [s], shape ``(n_steps + 1,)``, shared by every run.
    columns : dict of numpy.ndarray
        The recorded columns of ``TRAJECTORY_COLUMNS`` (``t`` excepted), and of
        ``ofc_robot.adaptation.ESTIMATE_NAMES`` if asked for, each of shape
        ``(n_runs, n_steps + 1)``; row ``i`` is run ``i``. They are transposed views of
        time-major arrays: ``np.ascontiguousarray`` makes a row contiguous.
    wall_time : float
        Wall-clock time of the whole batch [s].
    failures : dict
        Run index to message, for the runs that became non-finite (only with
        ``on_non_finite='flag'``); their columns are NaN from the failing sample on.
    final_estimates : dict of numpy.ndarray
        With the extension on, ``theta_hat`` of every run at the end, one array of shape
        ``(n_runs,)`` per name of ``ofc_robot.adaptation.ESTIMATE_NAMES`` (NaN for a flagged
        run); empty with it off.

    """

    runs: tuple
    rate_hz: float
    observer_method: str
    t: np.ndarray
    columns: dict
    wall_time: float
    failures: dict = field(default_factory=dict)
    final_estimates: dict = field(default_factory=dict)

    def __len__(self):
        """Return the number of runs."""
        return len(self.runs)

    def run(self, index):
        """
        Return run ``index`` as the result of a single-robot simulation.

        Parameters
        ----------
        index : int
            Run index.

        Returns
        -------
        SimulationResult
            The recorded columns of the run, plus ``t``; ``wall_time`` is the whole batch's.

        """
        columns = {'t': self.t}
        columns.update({name: values[index] for name, values in self.columns.items()
                        if name not in ESTIMATE_NAMES})
        estimates = {name: self.columns[name][index] for name in ESTIMATE_NAMES
                     if name in self.columns}
        return SimulationResult(self.runs[index].scenario, 'sampled', self.rate_hz, columns,
                                self.wall_time, estimates=estimates or None)


def simulate_batch(runs, rate_hz=None, observer_method=None, duration=None,
                   record=TRAJECTORY_COLUMNS, on_non_finite='raise', controller='paper',
                   scheme=None):
    """
    Simulate many sampled closed loops together; each run as :func:`simulate_sampled` would.

    Parameters
    ----------
    runs : sequence of Scenario or BatchRun
        The runs; a bare scenario is a run with its own robot as the plant and no noise. They
        must share ``rate_hz``, ``duration``, ``observer_method`` and ``sampling_scheme``
        (unless given here), ``max_substep``, ``computation_delay`` and
        ``latency_compensation``. Each run's ``pose_latency``, ``pose_latency_jitter`` and
        ``latency_seed`` are its own.
    rate_hz : float, optional
        Control rate [Hz]; the runs' by default.
    observer_method : str, optional
        Observer discretization; the runs' by default.
    duration : float, optional
        Simulated time [s]; the runs' by default.
    record : sequence of str
        Columns to keep, among ``TRAJECTORY_COLUMNS`` (``t`` is always kept), and with the
        extension on ``ofc_robot.adaptation.ESTIMATE_NAMES`` (``theta_hat`` at each row, as
        ``SimulationResult.estimates``); every trajectory column by default. Each costs
        ``8 n_runs (n_steps + 1)`` bytes; only those asked for are computed.
    on_non_finite : str
        ``raise`` (the default): raise ``ValueError`` naming the run, the field and the time as
        soon as a run's plant state, measured pose, estimate, adaptation estimate
        ``theta_hat`` or torque is not finite (NaN never propagates silently). ``flag``: report
        the run in ``BatchResult.failures`` instead, set its columns to NaN from that sample
        on, and let it go on with its non-finite state, estimate or torque replaced by zeros
        and its ``theta_hat`` by the initial one (so that it costs no more than the others);
        the other runs are not affected.
    controller : str
        ``paper`` (the default), ``state-feedback`` or ``kanayama-pi``: the law of every run,
        as ``controller`` of :func:`simulate_sampled`. A baseline computes its torque at
        ``t_k`` from the pose of ``t_k``: the batch refuses it with pose latency, jitter or
        computation delay.
    scheme : str, optional
        Sampled-data scheme of the paper's law, one of
        ``ofc_robot.sampled.SAMPLING_SCHEMES``; the runs' ``sampling_scheme`` by default.

    Returns
    -------
    BatchResult
        One row per run, one column per control period.

    Notes
    -----
    With a mismatched plant (``BatchRun.plant_robot``), ``v`` and ``w`` are the true body
    velocities (the plant's ``r`` and ``b``), and ``obs_err_norm`` compares ``X_hat`` with
    ``Q(phi) omega`` for the observer's model, the quantity that the observer estimates. Without
    mismatch every column is the one of :func:`simulate_sampled`.

    Every period costs a fixed number of numpy operations whatever the number of runs (one
    per arithmetic operation of the scalar loop), so the batch pays from about ten runs on;
    ``bench/batch_bench.py`` times 1000 runs of paper-1 at 200 Hz (BENCHMARKS.md).

    """
    runs = tuple(run if isinstance(run, BatchRun) else BatchRun(run) for run in runs)
    if not runs:
        raise ValueError('runs must hold at least one Scenario or BatchRun')
    if on_non_finite not in NON_FINITE_POLICIES:
        raise ValueError(f'on_non_finite must be one of {NON_FINITE_POLICIES}, '
                         f'got {on_non_finite!r}')
    scenarios = [run.scenario for run in runs]
    for index, scenario in enumerate(scenarios):
        unsupported = unsupported_settings(scenario)
        if unsupported:
            raise ValueError(f'run {index} ({scenario.name}): simulate_batch does not model '
                             f'{", ".join(unsupported)}; set it to false or use '
                             'simulate_sampled')
    scheme = check_scheme(_shared(scenarios, 'sampling_scheme', scheme))
    loop_settings = [_shared(scenarios, name, None, overridable=False)
                     for name in SHARED_LOOP_FIELDS[1:]]
    for name in SHARED_MODEL_FIELDS:
        _shared(scenarios, name, None, overridable=False)
    if controller != 'paper' and scenarios[0].adaptation.enabled:
        raise ValueError(f'controller {controller!r} has no adaptation extension: set '
                         'adaptation.method to off')
    if controller != 'paper':
        for index, scenario in enumerate(scenarios):
            late = [name for name in ('pose_latency', 'pose_latency_jitter', 'computation_delay')
                    if getattr(scenario, name)]
            if late:
                raise ValueError(f'run {index} ({scenario.name}): controller {controller!r} '
                                 'computes its torque at t_k from the pose of t_k; the batch '
                                 f'does not run it with {", ".join(late)}: use '
                                 'simulate_sampled')
    rate_hz = _shared(scenarios, 'rate_hz', rate_hz)
    duration = _shared(scenarios, 'duration', duration)
    method = observer_method or _shared(scenarios, 'observer_method', None)
    max_substep = _shared(scenarios, 'max_substep', None, overridable=False)
    if method not in OBSERVER_METHODS:
        raise ValueError(f'observer_method must be one of {OBSERVER_METHODS}, got {method!r}')
    record = tuple(record)
    allowed = TRAJECTORY_COLUMNS + (ESTIMATE_NAMES if scenarios[0].adaptation.enabled else ())
    unknown = sorted(set(record) - set(allowed))
    if unknown:
        raise ValueError(f'record: unknown column(s) {unknown}; allowed: {list(allowed)} '
                         '(the estimates with adaptation.method other than off)')
    step_ns = period_ns(rate_hz)
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be a finite positive number, got {duration!r}')
    steps = int(round(duration * 1e9 / step_ns))
    loop = _BatchLoop(runs, step_ns, steps, method, max_substep,
                      [name for name in allowed if name in record and name != 't'],
                      on_non_finite == 'raise', scheme, *loop_settings)
    loop.baseline = make_baseline(controller, loop.model, loop.gains, ns_to_s(step_ns), np)
    started = time.perf_counter()
    with np.errstate(all='ignore'):
        loop.run()
    wall = time.perf_counter() - started
    times = np.array([ns_to_s(k * step_ns) for k in range(steps + 1)])
    columns = {name: buffer.T for name, buffer in loop.buffers.items()}
    final = {} if loop.theta is None else dict(zip(ESTIMATE_NAMES, loop.theta.copy()))
    for index, first in loop.first_bad.items():
        for values in columns.values():
            values[index, first:] = math.nan
        for values in final.values():
            values[index] = math.nan
    return BatchResult(runs, rate_hz, method, times, columns, wall, dict(loop.failures), final)


def unsupported_settings(scenario):
    """
    Return the names of the settings of ``scenario`` that the batch does not model.

    ``recovery.enabled``: recovery at rest replans each run from its own measured pose
    (``simulate_sampled`` gives the reference each newest pose), which the batch's shared
    references do not do; a study would count regulation as recovery.
    """
    return ['recovery.enabled'] if scenario.recovery.enabled else []


def _shared(scenarios, name, override, overridable=True):
    """Return the override, or the value of ``name`` that every scenario shares."""
    if override is not None:
        return override
    first = getattr(scenarios[0], name)
    for index, scenario in enumerate(scenarios):
        value = getattr(scenario, name)
        if value != first:
            hint = f'; pass {name}= to simulate_batch to override' if overridable else ''
            raise ValueError(f'{name} must be the same for every run of a batch: run 0 has '
                             f'{first!r}, run {index} has {value!r}{hint}')
    return first


def _per_run(values):
    """
    Return a per-run value: a 0-d array when every run has the same one, else shape (n,).

    A 0-d array rather than a float: numpy multiplies an array by a 0-d array faster than by
    a Python float, and the result is the same.
    """
    first = values[0]
    if all(value == first for value in values):
        return np.array(float(first))
    return np.array(values, dtype=float)


def _subset(value, index):
    """Return the entries ``index`` of a per-run value (a shared 0-d value stays as it is)."""
    return value if value.ndim == 0 else value[index]


class _ModelArrays:
    """The attributes of :class:`RobotModel` that the equations read, one entry per run."""

    # m_c, a and m: the slope's torque (PlantDisturbance.wheel_torques).
    PARAMS = ('r', 'b', 'd11', 'd22', 'm_c', 'a')
    DERIVED = ('n11', 'n12', 'm11', 'm12', 'c', 'delta', 'q_rate', 'm')
    wheel_to_body = RobotModel.wheel_to_body
    body_to_wheel = RobotModel.body_to_wheel

    def __init__(self, models):
        self.params = SimpleNamespace(**{name: _per_run([getattr(m.params, name) for m in models])
                                         for name in self.PARAMS})
        for name in self.DERIVED:
            setattr(self, name, _per_run([getattr(m, name) for m in models]))

    def subset(self, index):
        """Return the parameters of the runs ``index``."""
        other = object.__new__(_ModelArrays)
        other.params = SimpleNamespace(**{name: _subset(value, index)
                                          for name, value in vars(self.params).items()})
        for name in self.DERIVED:
            setattr(other, name, _subset(getattr(self, name), index))
        return other

    def with_damping(self, d11, d22):
        """Return these parameters with ``D = diag(d11, d22)``: the adapted model."""
        other = object.__new__(_ModelArrays)
        other.params = SimpleNamespace(**{**vars(self.params), 'd11': d11, 'd22': d22})
        for name in self.DERIVED:
            setattr(other, name, getattr(self, name))
        return other


def _gain_arrays(gains, fields):
    """Return the gains of every run as per-run values under the same names."""
    values = {}
    for name in fields:
        first = getattr(gains[0], name)
        if isinstance(first, tuple):
            values[name] = tuple(_per_run([getattr(g, name)[i] for g in gains])
                                 for i in range(len(first)))
        else:
            values[name] = _per_run([getattr(g, name) for g in gains])
    return SimpleNamespace(**values)


class _ReferenceBank:
    """
    The virtual robots of a batch, sampled together.

    Runs whose profile spec and reference pose are equal share one virtual robot (a group).
    ``sample(t)`` returns eight rows in the order of :class:`ReferenceSample`, each of shape
    ``(n,)`` (0-d for a single group). As :class:`NearestBranch` in simulate_sampled, the yaw
    of each run is then moved by the whole turns that bring it nearest the run's initial yaw.
    """

    def __init__(self, scenarios, yaws):
        keys = {}
        self.group_of_run = []
        robots = []
        for scenario in scenarios:
            key = (repr(sorted(scenario.profile.items())), scenario.reference_pose)
            if key not in keys:
                keys[key] = len(robots)
                robots.append(scenario.make_reference())
            self.group_of_run.append(keys[key])
        self.group_of_run = np.array(self.group_of_run)
        self.cache = {}
        self.single = len(robots) == 1
        self.values = np.zeros((8, len(robots)))
        tanh = [g for g, robot in enumerate(robots) if type(robot.profile) is TanhStop]
        twist = [g for g, robot in enumerate(robots) if type(robot.profile) is ConstantTwist]
        straight = [g for g in twist if robots[g].profile.w_d == 0.0]
        turning = [g for g in twist if robots[g].profile.w_d != 0.0]
        vectorized = set()
        self.tanh = self.straight = self.turning = None
        if len(tanh) >= VECTORIZE_REFERENCES_FROM:
            self.tanh = self._columns(robots, tanh, ('speed', 't_s'))
            vectorized.update(tanh)
        if len(twist) >= VECTORIZE_REFERENCES_FROM:
            self.straight = self._columns(robots, straight, ('v_d', 'w_d')) if straight else None
            self.turning = self._columns(robots, turning, ('v_d', 'w_d')) if turning else None
            vectorized.update(twist)
            # Velocities of a constant twist: (v_d, w_d, 0, 0, 0) at every time.
            for g in twist:
                self.values[3, g] = robots[g].profile.v_d
                self.values[4, g] = robots[g].profile.w_d
        self.looped = [(g, robots[g]) for g in range(len(robots)) if g not in vectorized]
        # One group: 0-d views of its column, which numpy broadcasts faster than (1,) arrays.
        self.views = tuple(self.values[i, 0:1].reshape(()) for i in range(8))
        offsets = [NearestBranch(robots[g], yaw).offset
                   for g, yaw in zip(self.group_of_run, yaws)]
        self.offsets = np.array(offsets) if any(offsets) else None

    @staticmethod
    def _columns(robots, groups, names):
        """Collect the profile parameters and the initial poses of some groups as arrays."""
        poses = np.array([robots[g].initial_pose for g in groups])
        return (np.array(groups), tuple(poses.T),
                *(np.array([getattr(robots[g].profile, name) for g in groups])
                  for name in names))

    def copy_at(self, t):
        """Return :meth:`sample` at ``t`` in arrays of its own (``sample`` reuses its rows)."""
        if t not in self.cache:
            if len(self.cache) > 8:
                self.cache.clear()
            self.cache[t] = ReferenceSample(*(np.array(row) for row in self.sample(t)))
        return self.cache[t]

    def sample(self, t):
        """Return the reference of every run at ``t``: eight rows of shape (n,) or ()."""
        values = self.values
        if self.tanh is not None:
            groups, pose, speed, t_s = self.tanh
            values[0:3, groups] = tanh_stop_pose(speed, t_s, t, pose, np)
            velocities = tanh_stop_velocities(speed, t_s, t, np)
            # evaluate's order (v_d, v_d_dot, v_d_ddot, w_d, w_d_dot) into ReferenceSample's.
            values[3, groups], values[5, groups], values[6, groups] = velocities[0:3]
        for columns, straight in ((self.straight, True), (self.turning, False)):
            if columns is not None:
                groups, pose, v_d, w_d = columns
                values[0:3, groups] = constant_twist_pose(v_d, w_d, t, pose, straight, np)
        for group, robot in self.looped:
            values[:, group] = robot.sample(t)
        rows = self.views if self.single else values[:, self.group_of_run]
        if self.offsets is None:
            return ReferenceSample(*rows)
        # NearestBranch adds the offset where it is not zero; x + 0.0 is x.
        return ReferenceSample(rows[0], rows[1], rows[2] + self.offsets, *rows[3:])


def _groups(rows, *keys):
    """
    Split ``rows`` by the values of ``keys`` (integer arrays of the same length).

    Returns a list of ``(key, rows)``: one entry when every row has the same key, which is
    the common case (runs that differ neither in latency nor in their start).
    """
    stacked = np.stack([np.broadcast_to(key, rows.shape) for key in keys], axis=1)
    if (stacked == stacked[0]).all():
        return [(tuple(stacked[0]), rows)]
    unique, inverse = np.unique(stacked, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    return [(tuple(key), rows[inverse == index]) for index, key in enumerate(unique)]


class _Part:
    """The model, gains, observer and reference of some runs of a batch (all for ``None``)."""

    bias = None  # the estimated torque bias of these runs; None: the paper's law

    def __init__(self, loop, rows):
        self.rows = rows
        self.loop = loop
        if rows is None:
            self.model, self.gains = loop.model, loop.gains
            self.observer = loop.observer
        else:
            self.model = loop.model.subset(rows)
            self.gains = _gains_subset(loop.gains, rows)
            self.observer = SimpleNamespace(model=self.model,
                                            gains=_gains_subset(loop.observer.gains, rows))

    def adapted(self, theta):
        """Return these runs on the estimates ``theta`` (ESTIMATE_NAMES, rows of these runs)."""
        other = copy.copy(self)
        other.model = self.model.with_damping(theta[0], theta[1])
        other.observer = SimpleNamespace(model=other.model, gains=self.observer.gains)
        other.bias = (theta[2], theta[3])
        return other

    def reference(self, t):
        """Return the reference of these runs at ``t`` [s]."""
        sample = self.loop.reference.copy_at(t)
        if self.rows is None:
            return sample
        return ReferenceSample(*(_subset(np.asarray(row), self.rows) for row in sample))


def _gains_subset(gains, rows):
    """Return the per-run gains of :func:`_gain_arrays` for the runs ``rows``."""
    return SimpleNamespace(**{
        name: tuple(_subset(item, rows) for item in value) if isinstance(value, tuple)
        else _subset(value, rows) for name, value in vars(gains).items()})


class _DelayLine:
    """
    The poses on their way, per run: the newest stamp that has arrived at each sample.

    The pose of sample ``j`` arrives at ``t_j`` plus
    :func:`ofc_robot.sampled_loop.arrival_delays_ns`, the delay of simulate_sampled's and the
    plant simulator node's :class:`~ofc_robot.sampled_loop.PoseDelayLine` (the same draws of
    the jitter from the run's ``latency_seed``); at sample ``k`` the loop uses the newest
    stamp that has arrived by ``t_k``, as ``PoseDelayLine.newest``. The poses themselves wait
    in a ring of the samples that may still arrive.
    """

    def __init__(self, scenarios, step_ns, steps):
        self.n = len(scenarios)
        for index, scenario in enumerate(scenarios):
            try:
                check_pose_latency(scenario.pose_latency, steps, step_ns)
            except ValueError as error:
                raise ValueError(f'run {index} ({scenario.name}): {error}') from None
        late = [index for index, scenario in enumerate(scenarios)
                if scenario.pose_latency > 0.0 or scenario.pose_latency_jitter > 0.0]
        self.immediate = not late
        self.late = np.array(late, dtype=np.intp)
        self.newest_late = np.empty((steps + 1, len(late)), dtype=np.int32)
        samples = np.arange(steps + 1)
        longest = 0
        for column, index in enumerate(late):
            scenario = scenarios[index]
            delays = arrival_delays_ns(scenario.pose_latency, scenario.pose_latency_jitter,
                                       np.random.default_rng(scenario.latency_seed), steps + 1)
            longest = max(longest, int(delays.max()))
            # The first sample at which each pose has arrived (due by t_k: arrival <= t_k).
            first = -(-(samples * step_ns + delays) // step_ns)
            newest = np.full(steps + 1, -1)
            arrives = first <= steps
            np.maximum.at(newest, first[arrives], samples[arrives])
            self.newest_late[:, column] = np.maximum.accumulate(newest)
        # Every pose arrives within `window` samples of its stamp.
        self.window = -(-longest // step_ns) + 2
        self.eta = np.zeros((self.window, 3, self.n))
        self.columns = np.arange(self.n)

    def send(self, k, eta):
        """Put the pose measured at sample ``k`` on its way."""
        if self.immediate:
            self.k, self.current = k, eta
        else:
            self.eta[k % self.window] = eta

    def newest(self, k):
        """Return the newest stamp that has arrived at sample ``k`` (in samples; -1 for none)."""
        if self.immediate:
            return np.full(self.n, self.k), np.asarray(self.current)
        newest = np.full(self.n, k)
        newest[self.late] = self.newest_late[k]
        return newest, self.eta[newest % self.window, :, self.columns].T


class _BatchLoop:
    """The state of a batch and its step; see :func:`simulate_batch`."""

    baseline = None  # the paper's law; simulate_batch may set a baseline

    def __init__(self, runs, step_ns, steps, method, max_substep, record, strict, scheme,
                 computation_delay, latency_compensation):
        self.runs = runs
        self.scheme = scheme
        self.delay_periods = 1 if computation_delay else 0
        self.latency_compensation = latency_compensation
        self.n = len(runs)
        self.step_ns = step_ns
        self.steps = steps
        self.method = method
        self.max_substep = max_substep
        self.strict = strict
        self.failures = {}
        self.first_bad = {}
        scenarios = [run.scenario for run in runs]
        cache = {}
        models = []
        for scenario in scenarios:
            key = (scenario.robot, scenario.observer_gains)
            if key not in cache:
                # Checks (13) as simulate_sampled does through make_observer.
                cache[key] = PassiveObserver(RobotModel(scenario.robot), scenario.observer_gains)
            models.append(cache[key].model)
        plant_models = {}
        for run in runs:
            if run.plant not in plant_models:
                plant_models[run.plant] = RobotModel(run.plant)
        self.model = _ModelArrays(models)
        self.plant_model = _ModelArrays([plant_models[run.plant] for run in runs])
        self.mismatched = any(run.plant_robot is not None for run in runs)
        self.observer = SimpleNamespace(
            model=self.model,
            gains=_gain_arrays([s.observer_gains for s in scenarios], ('k01', 'p01', 'p02')))
        self.gains = _gain_arrays([s.controller_gains for s in scenarios],
                                  [item.name for item in fields(ControllerGains)])
        self.plant = np.array([apply_initial_events(s.initial_pose + s.initial_wheel_speeds,
                                                    s.events) for s in scenarios]).T.copy()
        self.reference = _ReferenceBank(scenarios, [float(yaw) for yaw in self.plant[2]])
        self.x_hat = np.array([s.initial_estimate for s in scenarios]).T.copy()
        self._set_adaptation(scenarios, cache)
        # The plant's slope and Coulomb friction (None: model (1) as it is).
        self.disturbance = scenarios[0].disturbance.acting
        self._set_events(scenarios)
        self._set_noise()
        self._set_torque_limits()
        self.delay_line = _DelayLine(scenarios, step_ns, steps)
        # The sampled loop's bookkeeping, per run: the stamp (in periods) of the pose that the
        # observer is at (-1 before the first), that pose, and the period from which the
        # run's first torque acts.
        self.used = np.full(self.n, -1)
        self.used_eta = np.zeros((3, self.n))
        self.first_start = np.full(self.n, NO_TORQUE)
        # The torques sent, by the sample that computed them; long enough for the oldest one
        # that a prediction or an observer step can need.
        self.history = np.zeros((2 * self.delay_line.window + 4, 2, self.n))
        self.everything = _Part(self, None)
        self.record = record
        self.buffers = {name: np.empty((steps + 1, self.n)) for name in record}

    def _set_events(self, scenarios):
        """Index the events of every run by the step whose interval ``(start, end]`` holds it."""
        by_step = {}
        for run_index, scenario in enumerate(scenarios):
            per_step = {}
            for event in scenario.events:
                event_ns = int(round(event.time * 1e9))
                # advance_plant applies an event when start < event_ns <= end.
                if event_ns <= 0 or event_ns > self.steps * self.step_ns:
                    continue
                step = (event_ns - 1) // self.step_ns
                per_step.setdefault(step, []).append((event_ns, event))
            for step, events in per_step.items():
                key = tuple(event_ns for event_ns, _ in events)
                group = by_step.setdefault(step, {}).setdefault(key, [])
                group.append((run_index, [event for _, event in events]))
        self.events = by_step

    def _set_adaptation(self, scenarios, observers):
        """Prepare ``theta_hat`` of every run (shape (4, n)), or None when the extension is off."""
        settings = scenarios[0].adaptation
        self.adaptation = settings if settings.enabled else None
        self.theta = None
        if self.adaptation is None:
            return
        initial = []
        for index, scenario in enumerate(scenarios):
            observer = observers[(scenario.robot, scenario.observer_gains)]
            try:
                initial.append(make_extension(observer, settings).initial_estimate())
            except ValueError as error:
                raise ValueError(f'run {index} ({scenario.name}): {error}') from None
        self.initial_theta = np.array(initial).T.copy()
        self.theta = self.initial_theta.copy()

    def _set_noise(self):
        """Prepare the per-run generators of the measurement noise."""
        self.noisy = [(i, run) for i, run in enumerate(self.runs) if run.noisy]
        self.generators = [np.random.default_rng(run.noise_seed) for _, run in self.noisy]
        self.noise = np.zeros((NOISE_BLOCK, 3, self.n)) if self.noisy else None

    def _set_torque_limits(self):
        """Prepare the per-run torque limits: ``None`` when no run has one."""
        limits = [math.inf if run.torque_limit is None else run.torque_limit
                  for run in self.runs]
        self.torque_limit = None if all(map(math.isinf, limits)) else _per_run(limits)

    def _applied(self, tau):
        """Return the torques that the plant and the observer receive: ``tau`` clipped."""
        if self.torque_limit is None:
            return tau
        return np.clip(tau, -self.torque_limit, self.torque_limit)

    def _draw_noise(self, count):
        """Draw the next ``count`` samples of noise of every noisy run."""
        for (index, run), generator in zip(self.noisy, self.generators):
            draws = generator.normal(0.0, run.pose_noise_std, size=(count, 3))
            self.noise[:count, :, index] = draws

    # -- one step ------------------------------------------------------------------------
    def run(self):
        """Run every step as simulate_sampled does, with the same functions on arrays."""
        step_ns = self.step_ns
        for k in range(self.steps + 1):
            t_ns = k * step_ns
            t = ns_to_s(t_ns)
            if self.noise is None:
                eta = self.plant[0:3]
            else:
                block = k % NOISE_BLOCK
                if block == 0:
                    self._draw_noise(min(NOISE_BLOCK, self.steps + 1 - k))
                eta = self.plant[0:3] + self.noise[block]
            self.delay_line.send(k, eta)
            self._receive(k)
            ref = self.reference.copy_at(t)
            output, v_hat, w_hat = self._compute(k, t, eta, ref)
            tau = np.array((output.tau_1, output.tau_2))
            self._check_torque(k, t, tau, eta)
            self._record(k, t, ref, output, v_hat, w_hat)
            applied = self._send(k, tau)
            if k < self.steps:
                self.plant = self._advance_plant(self.plant, applied, k)
                self._check_plant(k + 1, ns_to_s((k + 1) * step_ns))

    # -- the observer: the newest pose that arrived ----------------------------------------
    def _receive(self, k):
        """Advance the observer of every run to the newest pose that has arrived at ``k``."""
        newest, newest_eta = self.delay_line.newest(k)
        fresh = newest > self.used
        if not fresh.any():
            return
        moved = np.flatnonzero(fresh & (self.used >= 0))
        if moved.size:
            gap = newest[moved] - self.used[moved]
            lead = np.clip(self.first_start[moved] - self.used[moved], 0, gap)
            for (gap_periods, lead_periods), rows in _groups(moved, gap, lead):
                self._advance_observer(rows, int(gap_periods), int(lead_periods),
                                       newest_eta[:, rows], newest[rows])
        self.used_eta[:, fresh] = newest_eta[:, fresh]
        self.used[fresh] = newest[fresh]

    def _advance_observer(self, rows, gap, lead, end_eta, end_period):
        """
        advance_observer of the runs ``rows``: from their pose in use to ``end_eta``.

        With the extension, as AdaptiveExtension.advance: the observer on the estimated
        damping and the torques plus the estimated bias, then ``theta_hat``'s update at the
        new pose (of period ``end_period``).
        """
        nominal = self._part(rows)
        part = self._adapted(nominal, rows)
        start_eta = self.used_eta[:, rows]
        span_ns = gap * self.step_ns
        pieces = self._pieces(rows, self.used[rows], gap, lead, part.bias)

        def terms_at(offset_ns):
            if offset_ns in (0, span_ns):
                eta = start_eta if offset_ns == 0 else end_eta
            else:
                weight = offset_ns / span_ns
                eta = start_eta + weight * (end_eta - start_eta)
            return pose_terms(part.observer, tuple(eta), np)

        x_hat = tuple(self.x_hat[:, rows])
        begin_terms = terms_at(0)
        for begin_ns, end_ns, tau in pieces:
            end_terms = terms_at(end_ns)
            x_hat = advance(part.observer, x_hat, begin_terms, end_terms, tau,
                            (end_ns - begin_ns) / 1e9, self.method, np)
            begin_terms = end_terms
        self.x_hat[:, rows] = np.array(x_hat)
        if self.theta is not None:
            self._adapt(nominal, rows, x_hat, tuple(end_eta), span_ns, end_period)

    def _adapt(self, nominal, rows, x_hat, eta, span_ns, end_period):
        """AdaptiveExtension.update of the runs ``rows`` at their new pose, after the delay."""
        theta = self.theta[:, rows]
        updated = updated_estimate(nominal.observer, self.adaptation, theta, x_hat, eta,
                                   span_ns / 1e9, np)
        # The estimates stay until start_delay after the first pose (stamp 0).
        waiting = end_period * self.step_ns < self.adaptation.start_delay * 1e9
        self.theta[:, rows] = np.where(waiting, theta, np.array(updated))

    def _adapted(self, part, rows):
        """
        Return ``part`` on the estimates of the runs ``rows``, with their bias as ``bias``.

        AdaptiveExtension.adapted_observer's model (``D`` the estimated damping) for the
        observer, the prediction and the law; ``bias`` is what AdaptiveExtension.shifted adds
        to every torque sent, ``None`` (and ``part`` as it is) when the extension is off.
        """
        if self.theta is None:
            return part
        return part.adapted(self.theta if part.rows is None else self.theta[:, rows])

    def _pieces(self, rows, first_period, periods, lead, bias=None):
        """
        Return the torque pieces of ``periods`` periods from ``first_period``, as torque_pieces.

        The first ``lead`` periods come before the run's first torque: one piece of zero
        torque, as torque_pieces makes it; then one piece per period, of the torque sent for
        it, plus ``bias`` if given (AdaptiveExtension.shifted). Times are relative to the
        start [ns].
        """
        step_ns = self.step_ns
        pieces = []
        if lead:
            zero = np.zeros(len(rows))
            pieces.append((0, lead * step_ns, (zero, zero)))
        for offset in range(lead, periods):
            pieces.append((offset * step_ns, (offset + 1) * step_ns,
                           self._sent(rows, first_period + offset, bias)))
        return pieces

    # -- the controller ------------------------------------------------------------------
    def _compute(self, k, t, eta, ref):
        """Return the law's output of every run at sample ``k``, and the logged velocities."""
        has_pose = self.used >= 0
        phi = np.where(has_pose, self.used_eta[2], self.plant[2])
        v_hat, w_hat = velocity_estimate(phi, tuple(self.x_hat), self.model, np)[2:]
        if self.baseline is not None:
            # Refused with latency: every run has the pose of t_k.
            return self.baseline.step(t, eta, self.plant, ref)
        columns = np.zeros((len(ControlOutput._fields), self.n))
        rows = np.flatnonzero(has_pose)
        if rows.size:
            stamp = self.used[rows]
            start = (k + self.delay_periods) if self.latency_compensation else stamp
            start = np.broadcast_to(start, stamp.shape)
            horizon = start - stamp
            first = self.first_start[rows]
            lead = np.clip(first - stamp, 0, horizon)
            # hold_correction uses the torques of the two periods before the hold.
            known = (first <= start - 1).astype(int) + (first <= start - 2)
            for (stamp_k, horizon_k, lead_k, known_k), group in _groups(
                    rows, stamp, horizon, lead, known):
                output = self._held_torque(group, int(stamp_k), int(horizon_k), int(lead_k),
                                           int(known_k))
                for index, value in enumerate(output):
                    columns[index, group] = value
        return ControlOutput(*columns), v_hat, w_hat

    def _held_torque(self, rows, stamp, horizon, lead, known):
        """
        held_torque of the runs ``rows``, whose newest pose is at period ``stamp``.

        With the extension, as AdaptiveExtension.held_torque: on the adapted model and the
        torques sent plus the estimated bias; the bias is taken off the torque to send.
        """
        part = self._adapted(self._part(rows), rows)
        step_ns = self.step_ns
        start = stamp + horizon
        pose = tuple(self.used_eta[:, rows]), tuple(self.x_hat[:, rows])
        # As held_torque: the prediction to the start of the hold, once for every pass.
        at_start = self._predict(part, pose, self._pieces(rows, stamp, horizon, lead, part.bias))

        def law(time_ns, predicted):
            eta, x_hat = predicted
            v_hat, w_hat = velocity_estimate(eta[2], x_hat, part.model, np)[2:]
            t = ns_to_s(time_ns)
            return control_signals(t, eta, v_hat, w_hat, part.reference(t), part.gains,
                                   part.model, np)

        if self.scheme == 'zoh':
            return self._unbiased(law(start * step_ns, at_start), part.bias)
        sent = [((start - back) * step_ns, self._sent(rows, start - back, part.bias))
                for back in range(known, 0, -1)]
        if sent:
            previous = guess = sent[-1][1]
        else:
            # No torque sent before the hold: the law on the newest pose itself.
            first = law(stamp * step_ns, pose)
            previous = guess = (first.tau_1, first.tau_2)
        for _ in range(MIDPOINT_PASSES):
            ramp = tuple(0.75 * g + 0.25 * p for g, p in zip(guess, previous))
            predicted = self._predict(part, at_start, [(0, step_ns // 2, ramp)])
            result = law(start * step_ns + step_ns // 2, predicted)
            guess = (result.tau_1, result.tau_2)
        tau = hold_correction(guess, sent, start * step_ns, step_ns, part.model)
        return self._unbiased(result._replace(tau_1=tau[0], tau_2=tau[1]), part.bias)

    @staticmethod
    def _unbiased(output, bias):
        """Return the law's ``output`` with the estimated ``bias`` taken off its torque."""
        if bias is None:
            return output
        return output._replace(tau_1=output.tau_1 - bias[0], tau_2=output.tau_2 - bias[1])

    @staticmethod
    def _predict(part, predicted, pieces):
        """predict_state's substeps of ``(eta, x_hat)`` over ``pieces`` (begin, end, tau)."""
        eta, x_hat = predicted
        for begin, end, tau in pieces:
            duration = (end - begin) / 1e9
            count = substep_count(duration, PREDICTION_SUBSTEP)
            for _ in range(count):
                eta, x_hat = model_step(part.observer, eta, x_hat, tau, duration / count, np)
        return eta, x_hat

    def _sent(self, rows, period, bias=None):
        """
        Return the torque sent for ``period`` (acting from it) by the runs ``rows``.

        Plus ``bias`` if given: the torque that the adapted observer sees.
        """
        tau = self.history[(period - self.delay_periods) % len(self.history), :, rows]
        if bias is None:
            return (tau[:, 0], tau[:, 1])
        return (tau[:, 0] + bias[0], tau[:, 1] + bias[1])

    def _send(self, k, tau):
        """Send the torques of sample ``k``: saturated, as the controller node sends them."""
        sent = self._applied(tau)
        self.history[k % len(self.history)] = sent
        started = (self.used >= 0) & (self.first_start == NO_TORQUE)
        self.first_start[started] = k + self.delay_periods
        # The torque acting at t_k: the one sent for period k, zero before the first.
        acting = self.history[(k - self.delay_periods) % len(self.history)]
        return np.where(self.first_start <= k, acting, 0.0)

    def _part(self, rows):
        """Return the model, gains, observer and reference of the runs ``rows``."""
        if len(rows) == self.n:
            return self.everything
        return _Part(self, rows)

    def _plant_step(self, model, state, tau, dt):
        """Vectorized plant_step: ``dt`` in equal RK4 substeps of at most ``max_substep``."""
        count = substep_count(dt, self.max_substep)
        return np.array(rk4_substeps(model, tuple(state), tau[0], tau[1], dt / count, count,
                                     np, self.disturbance))

    def _advance_plant(self, state, tau, k):
        """Vectorized advance_plant from sample ``k`` to ``k + 1``, with the events."""
        start = k * self.step_ns
        end = start + self.step_ns
        result = self._plant_step(self.plant_model, state, tau, ns_to_s(self.step_ns))
        for times, members in self.events.get(k, {}).items():
            index = np.array([run_index for run_index, _ in members])
            sub = state[:, index]
            sub_tau = tau[:, index]
            model = self.plant_model.subset(index)
            position = start
            for j, event_ns in enumerate(times):
                # Two events at the same time: no zero-length step between them.
                if event_ns > position:
                    sub = self._plant_step(model, sub, sub_tau, ns_to_s(event_ns - position))
                for row, (_, events) in enumerate(members):
                    event = events[j]
                    column = POSE_FIELDS.index(event.field)
                    if event.mode == 'set':
                        sub[column, row] = event.value
                    else:
                        sub[column, row] = sub[column, row] + event.value
                position = event_ns
            if position < end:
                sub = self._plant_step(model, sub, sub_tau, ns_to_s(end - position))
            result[:, index] = sub
        return result

    # -- checks and logging --------------------------------------------------------------
    def _check_torque(self, k, t, tau, eta):
        """Raise or flag the runs whose torque (so estimate or measurement) is not finite."""
        finite = np.isfinite(tau[0] + tau[1])
        estimates = () if self.theta is None else self.theta
        if self.theta is not None:
            finite &= np.isfinite(self.theta).all(axis=0)
        if finite.all():
            return
        bad = np.flatnonzero(~finite)
        named = ([(f'measured {n}', eta[i]) for i, n in enumerate(POSE_FIELDS)]
                 + [(f'observer state {n}', self.x_hat[i])
                    for i, n in enumerate(OBSERVER_STATE_NAMES)]
                 + [(f'adaptation estimate {n}', values)
                    for n, values in zip(ESTIMATE_NAMES, estimates)]
                 + [('torque tau_1', tau[0]), ('torque tau_2', tau[1])])
        self._fail(bad, k, t, named, 'tau_1 + tau_2 overflows')
        # A flagged run goes on from zero estimate and torque, so that it stays cheap, and
        # from the initial theta_hat.
        self.x_hat[:, bad] = 0.0
        tau[:, bad] = 0.0
        if self.theta is not None:
            self.theta[:, bad] = self.initial_theta[:, bad]

    def _check_plant(self, k, t):
        """Raise or flag the runs whose plant state is not finite at sample ``k``."""
        finite = np.isfinite(self.plant)
        if finite.all():
            return
        bad = np.flatnonzero(~finite.all(axis=0))
        named = [(f'plant state {n}', self.plant[i]) for i, n in enumerate(PLANT_COLUMNS)]
        self._fail(bad, k, t, named, 'non-finite')
        self.plant[:, bad] = 0.0

    def _fail(self, bad, k, t, named, fallback):
        """Raise for the first run of ``bad``, or flag those that were not flagged yet."""
        for index in bad:
            index = int(index)
            if index in self.failures:
                continue
            name = self.runs[index].scenario.name
            message = f'run {index} ({name}): {fallback} at t={t!r} s'
            for what, values in named:
                value = float(values[index])
                if not math.isfinite(value):
                    message = (f'run {index} ({name}): {what} is not finite ({value!r}) at '
                               f't={t!r} s')
                    break
            if self.strict:
                raise ValueError(message)
            self.failures[index] = message
            self.first_bad[index] = k

    def _record(self, k, t, ref, output, v_hat, w_hat):
        """Store row ``k`` of the recorded columns, computing only what they need."""
        wanted = self.record
        if not wanted:
            return
        plant = self.plant
        row = dict(zip(PLANT_COLUMNS, plant))
        row.update(zip(OBSERVER_STATE_NAMES, self.x_hat))
        row.update(output._asdict())
        if self.theta is not None:
            row.update(zip(ESTIMATE_NAMES, self.theta))
        row.update({'t': t, 'x_d': ref.x_d, 'y_d': ref.y_d, 'phi_d': ref.phi_d, 'v_hat': v_hat,
                    'w_hat': w_hat})
        # As trajectory_row: the errors of the true pose, the plant's true body velocities.
        if not {'x_e', 'y_e', 'phi_e', 'err_norm'}.isdisjoint(wanted):
            x_e, y_e, phi_e = tracking_errors(plant, ref, np)
            row.update({'x_e': x_e, 'y_e': y_e, 'phi_e': phi_e,
                        'err_norm': np.sqrt(x_e * x_e + y_e * y_e + phi_e * phi_e)})
        if 'obs_err_norm' in wanted:
            row['obs_err_norm'] = observation_error_norm(plant, self.x_hat, self.model, np)
        if 'v' in wanted or 'w' in wanted:
            row['v'], row['w'] = self.plant_model.wheel_to_body(plant[3], plant[4])
        buffers = self.buffers
        for name in wanted:
            buffers[name][k] = row[name]

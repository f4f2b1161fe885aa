"""
Batch simulation: many sampled closed loops advanced together, one numpy operation per step.

:func:`simulate_batch` runs the algorithm of :func:`ofc_robot.simulation.simulate_sampled`
(same integer-nanosecond sample times, same plant RK4 substeps, same events, same observer
discretization, same control law, same reference) for ``n`` robots at once: every scalar of
the single-robot loop becomes an array of shape ``(n,)``, and each arithmetic operation is
written in the same order as in the scalar code, so that each run reproduces
``simulate_sampled`` of its scenario to round-off (the elementary operations ``+ - * / sqrt``
are correctly rounded in both; only ``cos``, ``sin``, ``asin``, ``tanh``, ``exp`` and
``log1p`` may differ by an ulp between ``math`` and numpy).

The runs may differ in anything that does not change the time grid: initial pose, wheel
speeds and estimate, robot parameters, observer and controller gains, reference profile and
reference pose, events; they must share the control rate, the duration, the observer method
and ``max_substep``. A :class:`BatchRun` adds what a scenario cannot say: a plant whose
parameters differ from the ones that the observer and the controller use (model mismatch),
and Gaussian noise on the measured pose with its own seed.
"""

from dataclasses import dataclass, field
import math
import time

import numpy as np
from ofc_robot.model import require_finite_vector, RobotModel, RobotParameters, substep_count
from ofc_robot.observer import OBSERVER_METHODS, OBSERVER_STATE_NAMES, PassiveObserver
from ofc_robot.reference import ConstantTwist, log_cosh, NearestBranch, TanhStop
from ofc_robot.scenario import POSE_FIELDS, Scenario
from ofc_robot.simulation import (apply_initial_events, ns_to_s, period_ns, SimulationResult,
                                  TRAJECTORY_COLUMNS)

NON_FINITE_POLICIES = ('raise', 'flag')
PLANT_COLUMNS = ('x', 'y', 'phi', 'omega_1', 'omega_2')
# Closed-form references of one kind are evaluated with numpy once a batch holds at least
# this many distinct ones; fewer are evaluated one by one with VirtualRobot.sample.
VECTORIZE_REFERENCES_FROM = 4
# Samples of measurement noise drawn at once per run (the stream does not depend on it).
NOISE_BLOCK = 256
_LOG_2 = math.log(2.0)
# Constants as 0-d arrays: numpy multiplies by them faster than by Python floats.
_HALF = np.array(0.5)
_ONE = np.array(1.0)
_TWO = np.array(2.0)
_THREE = np.array(3.0)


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

    """

    scenario: Scenario
    plant_robot: RobotParameters = None
    pose_noise_std: tuple = (0.0, 0.0, 0.0)
    noise_seed: int = None

    def __post_init__(self):
        """Validate the run, naming the field that is wrong."""
        if not isinstance(self.scenario, Scenario):
            raise ValueError(f'scenario must be a Scenario, got {type(self.scenario).__name__}')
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
        The recorded columns of ``TRAJECTORY_COLUMNS`` (``t`` excepted), each of shape
        ``(n_runs, n_steps + 1)``; row ``i`` is run ``i``. They are transposed views of
        time-major arrays: ``np.ascontiguousarray`` makes a row contiguous.
    wall_time : float
        Wall-clock time of the whole batch [s].
    failures : dict
        Run index to message, for the runs that became non-finite (only with
        ``on_non_finite='flag'``); their columns are NaN from the failing sample on.

    """

    runs: tuple
    rate_hz: float
    observer_method: str
    t: np.ndarray
    columns: dict
    wall_time: float
    failures: dict = field(default_factory=dict)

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
        columns.update({name: values[index] for name, values in self.columns.items()})
        return SimulationResult(self.runs[index].scenario, 'sampled', self.rate_hz, columns,
                                self.wall_time)


def simulate_batch(runs, rate_hz=None, observer_method=None, duration=None,
                   record=TRAJECTORY_COLUMNS, on_non_finite='raise'):
    """
    Simulate many sampled closed loops together; each run as :func:`simulate_sampled` would.

    Parameters
    ----------
    runs : sequence of Scenario or BatchRun
        The runs; a bare scenario is a run with its own robot as the plant and no noise. They
        must share ``rate_hz``, ``duration`` and ``observer_method`` (unless given here) and
        ``max_substep``.
    rate_hz : float, optional
        Control rate [Hz]; the runs' by default.
    observer_method : str, optional
        Observer discretization; the runs' by default.
    duration : float, optional
        Simulated time [s]; the runs' by default.
    record : sequence of str
        Columns to keep, among ``TRAJECTORY_COLUMNS`` (``t`` is always kept); all of them by
        default. Each costs ``8 n_runs (n_steps + 1)`` bytes; only those asked for are
        computed.
    on_non_finite : str
        ``raise`` (the default): raise ``ValueError`` naming the run, the field and the time as
        soon as a run's plant state, measured pose, estimate or torque is not finite (NaN never
        propagates silently). ``flag``: report the run in ``BatchResult.failures`` instead, set
        its columns to NaN from that sample on, and let it go on with its non-finite state,
        estimate or torque replaced by zeros (so that it costs no more than the others); the
        other runs are not affected.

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

    Every period costs about 1300 numpy operations whatever the number of runs, so the batch
    pays from about ten runs on; 1000 runs of paper-1 at 200 Hz take about 25 s on one core
    (``bench/batch_bench.py``).

    """
    runs = tuple(run if isinstance(run, BatchRun) else BatchRun(run) for run in runs)
    if not runs:
        raise ValueError('runs must hold at least one Scenario or BatchRun')
    if on_non_finite not in NON_FINITE_POLICIES:
        raise ValueError(f'on_non_finite must be one of {NON_FINITE_POLICIES}, '
                         f'got {on_non_finite!r}')
    scenarios = [run.scenario for run in runs]
    rate_hz = _shared(scenarios, 'rate_hz', rate_hz)
    duration = _shared(scenarios, 'duration', duration)
    method = observer_method or _shared(scenarios, 'observer_method', None)
    max_substep = _shared(scenarios, 'max_substep', None, overridable=False)
    if method not in OBSERVER_METHODS:
        raise ValueError(f'observer_method must be one of {OBSERVER_METHODS}, got {method!r}')
    record = tuple(record)
    unknown = sorted(set(record) - set(TRAJECTORY_COLUMNS))
    if unknown:
        raise ValueError(f'record: unknown column(s) {unknown}; allowed: '
                         f'{list(TRAJECTORY_COLUMNS)}')
    step_ns = period_ns(rate_hz)
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be a finite positive number, got {duration!r}')
    steps = int(round(duration * 1e9 / step_ns))
    loop = _BatchLoop(runs, step_ns, steps, method, max_substep,
                      [name for name in TRAJECTORY_COLUMNS if name in record and name != 't'],
                      on_non_finite == 'raise')
    started = time.perf_counter()
    with np.errstate(all='ignore'):
        loop.run()
    wall = time.perf_counter() - started
    times = np.array([ns_to_s(k * step_ns) for k in range(steps + 1)])
    columns = {name: buffer.T for name, buffer in loop.buffers.items()}
    for index, first in loop.first_bad.items():
        for values in columns.values():
            values[index, first:] = math.nan
    return BatchResult(runs, rate_hz, method, times, columns, wall, dict(loop.failures))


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
    """Parameters and derived quantities of :class:`RobotModel`, one entry per run."""

    NAMES = ('r', 'b', 'd11', 'd22', 'n11', 'n12', 'm11', 'm12', 'c', 'delta', 'q_rate')

    def __init__(self, models):
        for name in self.NAMES:
            source = [getattr(m.params if hasattr(m.params, name) else m, name)
                      for m in models]
            setattr(self, name, _per_run(source))
        # The scalar code computes these products inline; computed here they round the same.
        self.half_r = _per_run([0.5 * m.params.r for m in models])
        self.inv_r = _per_run([1.0 / m.params.r for m in models])
        self.neg_n12 = _per_run([-m.n12 for m in models])
        self.inv_det = _per_run([-1.0 / (m.n11 * m.delta) for m in models])
        self.neg_inv_det = _per_run([1.0 / (m.n11 * m.delta) for m in models])
        self.det = _per_run([-m.n11 * m.delta for m in models])
        self.neg_det = _per_run([m.n11 * m.delta for m in models])

    def subset(self, index):
        """Return the parameters of the runs ``index``."""
        other = object.__new__(_ModelArrays)
        for name, value in vars(self).items():
            setattr(other, name, _subset(value, index))
        return other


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
        self.single = len(robots) == 1
        self.values = np.zeros((8, len(robots)))
        tanh = [g for g, robot in enumerate(robots) if type(robot.profile) is TanhStop]
        twist = [g for g, robot in enumerate(robots) if type(robot.profile) is ConstantTwist]
        straight = [g for g in twist if robots[g].profile.w_d == 0.0]
        turning = [g for g in twist if robots[g].profile.w_d != 0.0]
        vectorized = set()
        self.tanh = self.straight = self.turning = None
        if len(tanh) >= VECTORIZE_REFERENCES_FROM:
            self.tanh = self._columns(robots, tanh)
            vectorized.update(tanh)
        if len(twist) >= VECTORIZE_REFERENCES_FROM:
            self.straight = self._columns(robots, straight) if straight else None
            self.turning = self._columns(robots, turning) if turning else None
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
    def _columns(robots, groups):
        """Collect the parameters of some groups as arrays."""
        profiles = [robots[g].profile for g in groups]
        poses = np.array([robots[g].initial_pose for g in groups])
        data = {'groups': np.array(groups), 'x0': poses[:, 0], 'y0': poses[:, 1],
                'phi0': poses[:, 2],
                'cos0': np.array([math.cos(p[2]) for p in poses]),
                'sin0': np.array([math.sin(p[2]) for p in poses])}
        if isinstance(profiles[0], TanhStop):
            data['speed'] = np.array([p.speed for p in profiles])
            data['t_s'] = np.array([p.t_s for p in profiles])
            data['neg_speed'] = -data['speed']
            data['neg_2_speed'] = np.array([-2.0 * p.speed for p in profiles])
            data['log_cosh_t_s'] = np.array([log_cosh(p.t_s) for p in profiles])
        else:
            data['v_d'] = np.array([p.v_d for p in profiles])
            data['w_d'] = np.array([p.w_d for p in profiles])
            data['radius'] = data['v_d'] / data['w_d'] if data['w_d'].all() else None
        return data

    def sample(self, t):
        """Return the reference of every run at ``t``: eight rows of shape (n,) or ()."""
        values = self.values
        if self.tanh is not None:
            self._sample_tanh(t, self.tanh)
        if self.straight is not None:
            d = self.straight
            phi = d['phi0'] + d['w_d'] * t
            travel = d['v_d'] * t
            values[0, d['groups']] = d['x0'] + travel * d['cos0']
            values[1, d['groups']] = d['y0'] + travel * d['sin0']
            values[2, d['groups']] = phi
        if self.turning is not None:
            d = self.turning
            phi = d['phi0'] + d['w_d'] * t
            values[0, d['groups']] = d['x0'] + d['radius'] * (np.sin(phi) - d['sin0'])
            values[1, d['groups']] = d['y0'] - d['radius'] * (np.cos(phi) - d['cos0'])
            values[2, d['groups']] = phi
        for group, robot in self.looped:
            values[:, group] = robot.sample(t)
        rows = self.views if self.single else values[:, self.group_of_run]
        if self.offsets is None:
            return rows
        # NearestBranch adds the offset where it is not zero; x + 0.0 is x.
        return rows[0], rows[1], rows[2] + self.offsets, *rows[3:]

    def _sample_tanh(self, t, d):
        """Fill the groups of :class:`TanhStop` profiles (its evaluate and pose, vectorized)."""
        lag = d['t_s'] - t
        tanh = np.tanh(lag)
        sech_sq = 1.0 - tanh * tanh
        # log_cosh(t_s - t), as reference.log_cosh.
        z = np.abs(lag)
        log_cosh_lag = z + np.log1p(np.exp(-2.0 * z)) - _LOG_2
        distance = d['speed'] * (t + d['log_cosh_t_s'] - log_cosh_lag)
        groups = d['groups']
        values = self.values
        values[0, groups] = d['x0'] + distance * d['cos0']
        values[1, groups] = d['y0'] + distance * d['sin0']
        values[2, groups] = d['phi0']
        values[3, groups] = d['speed'] * (tanh + 1.0)
        values[5, groups] = d['neg_speed'] * sech_sq
        values[6, groups] = d['neg_2_speed'] * tanh * sech_sq


# Order of the pose-dependent terms returned by _BatchLoop._eta_terms.
_ETA_TERMS = ('x', 'y', 'phi', 'cos_p', 'sin_p', 'i11', 'i12', 'i21', 'i22', 'q11', 'q12',
              'q21', 'q22', 'planar_x', 'planar_y', 'u_1', 'u_2', 's_1', 's_2')


class _BatchLoop:
    """The state of a batch and its step; see :func:`simulate_batch`."""

    def __init__(self, runs, step_ns, steps, method, max_substep, record, strict):
        self.runs = runs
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
        self._set_gains(scenarios)
        self.plant = np.array([apply_initial_events(s.initial_pose + s.initial_wheel_speeds,
                                                    s.events) for s in scenarios]).T.copy()
        self.reference = _ReferenceBank(scenarios, [float(yaw) for yaw in self.plant[2]])
        self.x_hat = np.array([s.initial_estimate for s in scenarios]).T.copy()
        self._set_events(scenarios)
        self._set_noise()
        self.record = record
        self.buffers = {name: np.empty((steps + 1, self.n)) for name in record}
        self.plant_stepper = _PlantStepper(self.plant_model, self.n, max_substep)
        self.observer_rates = _observer_rates_function(self.model, self, np.empty((14, self.n)))
        self.observer_k = np.empty((4, 5, self.n))
        self.observer_k_rows = tuple(tuple(k) for k in self.observer_k)
        self.observer_stage = np.empty((5, self.n))
        self.observer_stage_rows = tuple(self.observer_stage)

    def _set_gains(self, scenarios):
        """Collect the observer and controller gains as per-run values."""
        for name, size in (('k01', 3), ('p01', 3), ('p02', 2)):
            for i in range(size):
                values = [getattr(s.observer_gains, name)[i] for s in scenarios]
                setattr(self, f'{name}_{i}', _per_run(values))
        g = [s.controller_gains for s in scenarios]
        for name in ('c1', 'c2', 'c3', 'c4', 'delta_v', 'delta_w', 'lambda1', 'lambda2',
                     'lambda3'):
            setattr(self, name, _per_run([getattr(x, name) for x in g]))
        self.neg_c1 = _per_run([-x.c1 for x in g])
        self.neg_c3 = _per_run([-x.c3 for x in g])
        self.neg_c4 = _per_run([-x.c4 for x in g])
        self.l2_l3 = _per_run([x.lambda2 * x.lambda3 for x in g])
        self.l2_l3_l3 = _per_run([x.lambda2 * x.lambda3 * x.lambda3 for x in g])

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

    def _set_noise(self):
        """Prepare the per-run generators of the measurement noise."""
        self.noisy = [(i, run) for i, run in enumerate(self.runs) if run.noisy]
        self.generators = [np.random.default_rng(run.noise_seed) for _, run in self.noisy]
        self.noise = np.zeros((NOISE_BLOCK, 3, self.n)) if self.noisy else None

    def _draw_noise(self, count):
        """Draw the next ``count`` samples of noise of every noisy run."""
        for (index, run), generator in zip(self.noisy, self.generators):
            draws = generator.normal(0.0, run.pose_noise_std, size=(count, 3))
            self.noise[:count, :, index] = draws

    # -- one step ------------------------------------------------------------------------
    def run(self):
        """Run every step, recording as asked."""
        step_ns = self.step_ns
        dt = ns_to_s(step_ns)
        previous = tau = None
        for k in range(self.steps + 1):
            t = ns_to_s(k * step_ns)
            if self.noise is None:
                eta = self.plant[0:3]
            else:
                block = k % NOISE_BLOCK
                if block == 0:
                    self._draw_noise(min(NOISE_BLOCK, self.steps + 1 - k))
                eta = self.plant[0:3] + self.noise[block]
            terms = self._eta_terms(eta[0], eta[1], eta[2])
            if k > 0:
                self.x_hat = self._observer_step(self.x_hat, previous, terms, tau, dt)
            ref = self.reference.sample(t)
            output = self._control(t, terms, ref)
            tau = output['tau']
            self._check_torque(k, t, tau, eta)
            self._record(k, ref, output)
            previous = terms
            if k < self.steps:
                self.plant = self._advance_plant(self.plant, tau, k)
                self._check_plant(k + 1, ns_to_s((k + 1) * step_ns))

    def _eta_terms(self, x, y, phi):
        """Return the pose-dependent terms of (12) and (16), in the order of _ETA_TERMS."""
        m = self.model
        cos_p = np.cos(phi)
        sin_p = np.sin(phi)
        angle = m.q_rate * phi
        cos_a = np.cos(angle)
        sin_a = np.sin(angle)
        # q_entries, then q_inverse_entries, then _q_from_inverse, as the scalar code.
        q11 = m.n11 * cos_a
        q12 = m.delta * sin_a - m.n12 * cos_a
        q21 = m.n11 * sin_a
        q22 = m.neg_n12 * sin_a - m.delta * cos_a
        # (-a) b = a (-b) exactly: the negations are folded into the constants.
        i11 = q22 * m.inv_det
        i12 = q12 * m.neg_inv_det
        i21 = q21 * m.neg_inv_det
        i22 = q11 * m.inv_det
        half_r, b = m.half_r, m.b
        return (x, y, phi, cos_p, sin_p, i11, i12, i21, i22,
                i22 * m.det, i12 * m.neg_det, i21 * m.neg_det, i11 * m.det,
                cos_p * self.p01_0, sin_p * self.p01_1,
                half_r * (i11 + i21), half_r * (i12 + i22),
                half_r * (i11 - i21) / b, half_r * (i12 - i22) / b)

    def _observer_step(self, s, prev, now, tau, dt):
        """Vectorized observer_step for the batch's method; return a new state array."""
        f = self.observer_rates
        k1, k2, k3, k4 = self.observer_k
        r1, r2, r3, r4 = self.observer_k_rows
        stage, stage_rows = self.observer_stage, self.observer_stage_rows
        tau_1, tau_2 = tau
        mul, add = np.multiply, np.add
        h = np.array(dt)
        if self.method == 'euler':
            f(tuple(s), prev, tau_1, tau_2, r1)
            return add(s, mul(h, k1, out=stage))
        if self.method == 'rk4-zoh':
            mid = end = prev
        else:
            half = _HALF
            mid = self._eta_terms(half * (prev[0] + now[0]), half * (prev[1] + now[1]),
                                  half * (prev[2] + now[2]))
            end = now
        half_h = np.array(0.5 * dt)
        f(tuple(s), prev, tau_1, tau_2, r1)
        add(s, mul(half_h, k1, out=stage), out=stage)
        f(stage_rows, mid, tau_1, tau_2, r2)
        add(s, mul(half_h, k2, out=stage), out=stage)
        f(stage_rows, mid, tau_1, tau_2, r3)
        add(s, mul(h, k3, out=stage), out=stage)
        f(stage_rows, end, tau_1, tau_2, r4)
        return add(s, _rk4_increment(k1, k2, k3, k4, np.array(dt / 6.0), stage))

    def _control(self, t, e, ref):
        """Vectorized velocity_estimate and _control_law; return the signals as a dict."""
        m = self.model
        x, y, phi, cos_p, sin_p, i11, i12, i21, i22 = e[:9]
        big_x_1, big_x_2 = self.x_hat[3], self.x_hat[4]
        omega_1 = i11 * big_x_1 + i12 * big_x_2
        omega_2 = i21 * big_x_1 + i22 * big_x_2
        half_r = m.half_r
        v_hat = half_r * (omega_1 + omega_2)
        w_hat = half_r * (omega_1 - omega_2) / m.b
        x_d, y_d, phi_d, v_d, w_d, v_d_dot, v_d_ddot, w_d_dot = ref
        # tracking_errors
        dx = x - x_d
        dy = y - y_d
        x_e = cos_p * dx + sin_p * dy
        y_e = -sin_p * dx + cos_p * dy
        phi_e = phi - phi_d
        cos_e = np.cos(phi_e)
        sin_e = np.sin(phi_e)
        v_d_cos_e = v_d * cos_e
        v_d_sin_e = v_d * sin_e
        dx_e = v_hat - v_d_cos_e + y_e * w_hat
        dy_e = v_d_sin_e - x_e * w_hat
        dphi_e = w_hat - w_d
        # alpha_v_and_rate
        c1 = self.c1
        x2 = x_e * x_e
        y2 = y_e * y_e
        w1_sq = _ONE + x2 + y2
        w1 = np.sqrt(w1_sq)
        # (x dx + y dy) / w1 here and 0.5 (2 (x dx + y dy)) / w1 in alpha_w round the same.
        radial = x_e * dx_e + y_e * dy_e
        dw1 = radial / w1
        alpha_v = self.neg_c1 * x_e / w1 + v_d_cos_e
        rate_v = (self.neg_c1 * dx_e / w1 + c1 * x_e * dw1 / (w1 * w1) + v_d_dot * cos_e
                  - v_d_sin_e * dphi_e)
        # alpha_w_and_rate with direction (dx_e, dy_e, dphi_e, v_d_dot, v_d_ddot, w_d_dot, 1)
        lam_t = self.lambda3 * t
        cos_l = np.cos(lam_t)
        sin_l = np.sin(lam_t)
        # With shared gains and reference these are numpy scalars: 0-d arrays are faster.
        k = np.asarray(self.lambda1 * v_d + self.lambda2 * cos_l)
        dk = np.asarray(self.lambda1 * v_d_dot - self.l2_l3 * sin_l)
        k_dot = dk
        dk_dot = np.asarray(self.lambda1 * v_d_ddot - self.l2_l3_l3 * cos_l)
        dw1_sq = _TWO * radial
        one_k2 = np.asarray(_ONE - k * k)
        w2 = np.sqrt(_ONE + x2 + one_k2 * y2)
        dw2 = (x_e * dx_e + one_k2 * y_e * dy_e - k * dk * y2) / w2
        s = k * y_e / w1
        ds = (dk * y_e + k * dy_e) / w1 - s * dw1 / w1
        phibar = phi_e + np.arcsin(s)
        dphibar = dphi_e + ds * w1 / w2
        root = np.sqrt(_ONE + phibar * phibar)
        damping = self.c2 * phibar / root
        d_damping = self.c2 * dphibar / (root * root * root)
        w1_cube = w1_sq * w1
        f_1 = k_dot * y_e
        df_1 = dk_dot * y_e + k_dot * dy_e
        f_2 = c1 * k * x2 * y_e / w1_cube
        df_2 = (c1 * (dk * x2 * y_e + _TWO * k * x_e * dx_e * y_e + k * x2 * dy_e) / w1_cube
                - _THREE * f_2 * dw1 / w1)
        one_x2 = _ONE + x2
        k_v_d_one_x2 = k * v_d * one_x2
        f_3 = k_v_d_one_x2 * sin_e / w1_sq
        df_3 = ((dk * v_d * one_x2 * sin_e + k * v_d_dot * one_x2 * sin_e
                 + _TWO * k * v_d * x_e * dx_e * sin_e + k_v_d_one_x2 * cos_e * dphi_e)
                / w1_sq - f_3 * dw1_sq / w1_sq)
        f = f_1 + f_2 + f_3
        df = df_1 + df_2 + df_3
        k_x_e = k * x_e
        w2_sq = w2 * w2
        denominator = _ONE - k_x_e / w2
        d_denominator = -(dk * x_e + k * dx_e) / w2 + k_x_e * dw2 / w2_sq
        numerator = -damping + w_d - f / w2
        d_numerator = -d_damping + w_d_dot - df / w2 + f * dw2 / w2_sq
        alpha_w = numerator / denominator
        rate_w = (d_numerator - alpha_w * d_denominator) / denominator
        # _control_law
        vbar = v_hat - alpha_v
        wbar = w_hat - alpha_w
        speed_sq = v_hat * v_hat + w_hat * w_hat
        tau_vc = (self.neg_c3 * vbar + rate_v - self.delta_v * speed_sq * vbar
                  + k_x_e * y_e * phibar / (w2 * w1 * w1))
        tau_wc = (self.neg_c4 * wbar + rate_w - denominator * phibar
                  - self.delta_w * speed_sq * wbar)
        # torque_from_inputs
        inv_r = m.inv_r
        b = m.b
        b_w_hat = b * w_hat
        b_tau_wc = b * tau_wc
        o_1 = (v_hat + b_w_hat) * inv_r
        o_2 = (v_hat - b_w_hat) * inv_r
        a_1 = (tau_vc + b_tau_wc) * inv_r
        a_2 = (tau_vc - b_tau_wc) * inv_r
        scale = m.c * w_hat
        b_1 = a_1 - scale * (m.n12 * o_1 - m.n11 * o_2)
        b_2 = a_2 - scale * (m.n11 * o_1 - m.n12 * o_2)
        tau = np.empty((2, self.n))
        np.add(m.m11 * b_1 + m.m12 * b_2, m.d11 * o_1, out=tau[0])
        np.add(m.m12 * b_1 + m.m11 * b_2, m.d22 * o_2, out=tau[1])
        return {'tau': tau, 'v_hat': v_hat, 'w_hat': w_hat, 'x_e': x_e, 'y_e': y_e,
                'phi_e': phi_e, 'phibar_e': phibar, 'vbar': vbar, 'wbar': wbar, 'k': k}

    def _advance_plant(self, state, tau, k):
        """Vectorized advance_plant from sample ``k`` to ``k + 1``, with the events."""
        start = k * self.step_ns
        end = start + self.step_ns
        result = self.plant_stepper.step(state, tau, ns_to_s(self.step_ns))
        for times, members in self.events.get(k, {}).items():
            index = np.array([run_index for run_index, _ in members])
            sub = state[:, index]
            sub_tau = tau[:, index]
            stepper = _PlantStepper(self.plant_model.subset(index), len(index),
                                    self.max_substep)
            position = start
            for j, event_ns in enumerate(times):
                # Two events at the same time: no zero-length step between them.
                if event_ns > position:
                    sub = stepper.step(sub, sub_tau, ns_to_s(event_ns - position))
                for row, (_, events) in enumerate(members):
                    event = events[j]
                    column = POSE_FIELDS.index(event.field)
                    if event.mode == 'set':
                        sub[column, row] = event.value
                    else:
                        sub[column, row] = sub[column, row] + event.value
                position = event_ns
            if position < end:
                sub = stepper.step(sub, sub_tau, ns_to_s(end - position))
            result[:, index] = sub
        return result

    # -- checks and logging --------------------------------------------------------------
    def _check_torque(self, k, t, tau, eta):
        """Raise or flag the runs whose torque (so estimate or measurement) is not finite."""
        finite = np.isfinite(tau[0] + tau[1])
        if finite.all():
            return
        bad = np.flatnonzero(~finite)
        named = ([(f'measured {n}', eta[i]) for i, n in enumerate(POSE_FIELDS)]
                 + [(f'observer state {n}', self.x_hat[i])
                    for i, n in enumerate(OBSERVER_STATE_NAMES)]
                 + [('torque tau_1', tau[0]), ('torque tau_2', tau[1])])
        self._fail(bad, k, t, named, 'tau_1 + tau_2 overflows')
        # A flagged run goes on from zero estimate and torque, so that it stays cheap.
        self.x_hat[:, bad] = 0.0
        tau[:, bad] = 0.0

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

    def _record(self, k, ref, output):
        """Store row ``k`` of the recorded columns, computing only what they need."""
        wanted = self.record
        if not wanted:
            return
        x, y, phi, omega_1, omega_2 = plant = self.plant
        values = dict(zip(PLANT_COLUMNS, plant))
        values.update(zip(OBSERVER_STATE_NAMES, self.x_hat))
        values.update(output)
        values.update({'x_d': ref[0], 'y_d': ref[1], 'phi_d': ref[2],
                       'tau_1': output['tau'][0], 'tau_2': output['tau'][1]})
        if self.noise is not None and not {'x_e', 'y_e', 'phi_e', 'err_norm'}.isdisjoint(wanted):
            # trajectory_row's errors are those of the true pose, not of the measured one.
            cos_p, sin_p = np.cos(phi), np.sin(phi)
            dx, dy = x - ref[0], y - ref[1]
            values['x_e'] = cos_p * dx + sin_p * dy
            values['y_e'] = -sin_p * dx + cos_p * dy
            values['phi_e'] = phi - ref[2]
        if 'err_norm' in wanted:
            x_e, y_e, phi_e = values['x_e'], values['y_e'], values['phi_e']
            values['err_norm'] = np.sqrt(x_e * x_e + y_e * y_e + phi_e * phi_e)
        if 'obs_err_norm' in wanted:
            values['obs_err_norm'] = self._observation_error(x, y, phi, omega_1, omega_2)
        if 'v' in wanted or 'w' in wanted:
            pm = self.plant_model
            values['v'] = pm.half_r * (omega_1 + omega_2)
            values['w'] = pm.half_r * (omega_1 - omega_2) / pm.b
        buffers = self.buffers
        for name in wanted:
            buffers[name][k] = values[name]

    def _observation_error(self, x, y, phi, omega_1, omega_2):
        """Norm of ``(eta - eta_hat, Q(phi) omega - X_hat)``, ``Q`` of the observer's model."""
        m = self.model
        angle = m.q_rate * phi
        cos_a, sin_a = np.cos(angle), np.sin(angle)
        q11 = m.n11 * cos_a
        q12 = m.delta * sin_a - m.n12 * cos_a
        q21 = m.n11 * sin_a
        q22 = m.neg_n12 * sin_a - m.delta * cos_a
        big_x_1 = q11 * omega_1 + q12 * omega_2
        big_x_2 = q21 * omega_1 + q22 * omega_2
        h = self.x_hat
        return np.sqrt((x - h[0]) ** 2 + (y - h[1]) ** 2 + (phi - h[2]) ** 2
                       + (big_x_1 - h[3]) ** 2 + (big_x_2 - h[4]) ** 2)


class _PlantStepper:
    """
    Vectorized plant_step for a fixed set of runs, with its own scratch arrays.

    The state is written alternately into two arrays, so that the views of the state of the
    previous sample (the previous measured pose) stay valid for one more step.
    """

    def __init__(self, pm, size, max_substep):
        self.max_substep = max_substep
        self.k = np.empty((4, 5, size))
        self.k_rows = tuple(tuple(k) for k in self.k)
        self.k_tails = tuple(k[2:5] for k in self.k)
        self.stage = np.empty((3, size))
        self.stage_rows = tuple(self.stage)
        self.rest = np.empty((5, size))
        self.states = (np.empty((5, size)), np.empty((5, size)))
        self.state_rows = tuple((tuple(s), s[2:5]) for s in self.states)
        self.flip = 0
        self.constants = {}
        self.rates = _plant_rates_function(pm, np.empty((6, size)))

    def step(self, state, tau, dt):
        """Return the state after ``dt`` under the held torque ``tau`` (RK4 substeps)."""
        if dt not in self.constants:
            count = substep_count(dt, self.max_substep)
            h = dt / count
            self.constants[dt] = (count, np.array(0.5 * h), np.array(h), np.array(h / 6.0))
        count, half_h, full_h, sixth_h = self.constants[dt]
        s = self.states[self.flip]
        (_, _, phi, omega_1, omega_2), tail = self.state_rows[self.flip]
        self.flip = 1 - self.flip
        np.copyto(s, state)
        k1, k2, k3, k4 = self.k
        r1, r2, r3, r4 = self.k_rows
        t1, t2, t3, _ = self.k_tails
        stage, rest, rates = self.stage, self.rest, self.rates
        stage_phi, stage_1, stage_2 = self.stage_rows
        tau_1, tau_2 = tau
        mul, add = np.multiply, np.add
        for _ in range(count):
            rates(phi, omega_1, omega_2, tau_1, tau_2, r1)
            add(tail, mul(half_h, t1, out=stage), out=stage)
            rates(stage_phi, stage_1, stage_2, tau_1, tau_2, r2)
            add(tail, mul(half_h, t2, out=stage), out=stage)
            rates(stage_phi, stage_1, stage_2, tau_1, tau_2, r3)
            add(tail, mul(full_h, t3, out=stage), out=stage)
            rates(stage_phi, stage_1, stage_2, tau_1, tau_2, r4)
            add(s, _rk4_increment(k1, k2, k3, k4, sixth_h, rest), out=s)
        return s


def _rk4_increment(k1, k2, k3, k4, sixth_h, out):
    """Return ``h / 6 (k1 + 2 k2 + 2 k3 + k4)`` in ``out``, summed in the scalar code's order."""
    mul, add = np.multiply, np.add
    add(k1, mul(_TWO, k2, out=out), out=out)
    add(out, mul(_TWO, k3, out=k1), out=out)
    add(out, k4, out=out)
    return mul(sixth_h, out, out=out)


def _plant_rates_function(pm, scratch):
    """
    Return the vectorized plant_derivative of some runs, writing into row views.

    The parameters and the scratch rows are bound once: the function is called 20 times per
    200 Hz sample, and attribute look-ups would cost a tenth of its time.
    """
    half_r, b, c, d11, d22, n11, n12 = pm.half_r, pm.b, pm.c, pm.d11, pm.d22, pm.n11, pm.n12
    v, diff, coriolis, f_1, f_2, w = scratch
    mul, add, sub, div, cos, sin = np.multiply, np.add, np.subtract, np.divide, np.cos, np.sin

    def rates(phi, omega_1, omega_2, tau_1, tau_2, out):
        x_dot, y_dot, phi_dot, omega_1_dot, omega_2_dot = out
        mul(half_r, add(omega_1, omega_2, out=v), out=v)
        div(mul(half_r, sub(omega_1, omega_2, out=diff), out=diff), b, out=phi_dot)
        mul(c, phi_dot, out=coriolis)
        # M omega_dot = tau - C omega - D omega, as plant_derivative.
        sub(sub(tau_1, mul(coriolis, omega_2, out=f_1), out=f_1), mul(d11, omega_1, out=w),
            out=f_1)
        sub(add(tau_2, mul(coriolis, omega_1, out=f_2), out=f_2), mul(d22, omega_2, out=w),
            out=f_2)
        add(mul(n11, f_1, out=w), mul(n12, f_2, out=omega_1_dot), out=omega_1_dot)
        add(mul(n12, f_1, out=w), mul(n11, f_2, out=omega_2_dot), out=omega_2_dot)
        mul(cos(phi, out=w), v, out=x_dot)
        mul(sin(phi, out=w), v, out=y_dot)

    return rates


def _observer_rates_function(m, gains, scratch):
    """Return the vectorized observer_derivative of the batch, writing into row views."""
    half_r, b, d11, d22, n11, n12 = m.half_r, m.b, m.d11, m.d22, m.n11, m.n12
    k01_0, k01_1, k01_2 = gains.k01_0, gains.k01_1, gains.k01_2
    p01_2, p02_0, p02_1 = gains.p01_2, gains.p02_0, gains.p02_1
    o_1, o_2, v_hat, w_hat, e_x, e_y, e_phi, f_1, f_2, g_1, g_2, planar, heading, w = scratch
    mul, add, sub, div = np.multiply, np.add, np.subtract, np.divide

    def rates(s, e, tau_1, tau_2, out):
        x_hat, y_hat, phi_hat, big_x_1, big_x_2 = s
        (x, y, phi, cos_p, sin_p, i11, i12, i21, i22, q11, q12, q21, q22, planar_x, planar_y,
         u_1, u_2, s_1, s_2) = e
        d_x, d_y, d_phi, d_1, d_2 = out
        # omega_hat = Q^-1 X_hat (16) and (18).
        add(mul(i11, big_x_1, out=o_1), mul(i12, big_x_2, out=w), out=o_1)
        add(mul(i21, big_x_1, out=o_2), mul(i22, big_x_2, out=w), out=o_2)
        mul(half_r, add(o_1, o_2, out=v_hat), out=v_hat)
        div(mul(half_r, sub(o_1, o_2, out=w_hat), out=w_hat), b, out=w_hat)
        sub(x, x_hat, out=e_x)
        sub(y, y_hat, out=e_y)
        sub(phi, phi_hat, out=e_phi)
        # Q M^-1 (tau - D omega_hat).
        sub(tau_1, mul(d11, o_1, out=f_1), out=f_1)
        sub(tau_2, mul(d22, o_2, out=f_2), out=f_2)
        add(mul(n11, f_1, out=g_1), mul(n12, f_2, out=w), out=g_1)
        add(mul(n12, f_1, out=g_2), mul(n11, f_2, out=w), out=g_2)
        add(mul(planar_x, e_x, out=planar), mul(planar_y, e_y, out=w), out=planar)
        mul(p01_2, e_phi, out=heading)
        add(mul(cos_p, v_hat, out=d_x), mul(k01_0, e_x, out=w), out=d_x)
        add(mul(sin_p, v_hat, out=d_y), mul(k01_1, e_y, out=w), out=d_y)
        add(w_hat, mul(k01_2, e_phi, out=d_phi), out=d_phi)
        # f_1 and f_2 are free again: q11 g_1 + q12 g_2 + (u_1 planar + s_1 heading) / p02_0.
        add(mul(q11, g_1, out=d_1), mul(q12, g_2, out=w), out=d_1)
        add(mul(u_1, planar, out=w), mul(s_1, heading, out=f_1), out=w)
        add(d_1, div(w, p02_0, out=w), out=d_1)
        add(mul(q21, g_1, out=d_2), mul(q22, g_2, out=w), out=d_2)
        add(mul(u_2, planar, out=w), mul(s_2, heading, out=f_2), out=w)
        add(d_2, div(w, p02_1, out=w), out=d_2)

    return rates

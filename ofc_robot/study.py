"""
Monte Carlo robustness studies: many runs of one scenario under drawn conditions.

A study file (YAML, see docs/robustness.md and ``config/studies/``) names a scenario, a run
count, a seed and distributions over the initial pose, wheel speeds and estimate, the plant's
parameters (model mismatch: the observer and the controller keep the scenario's), the pose
noise and the torque limit. :func:`run_study` draws the runs and simulates them in chunks with
:func:`ofc_robot.batch.simulate_batch`, in the local process or on a Dask cluster, and
:func:`write_study` writes runs.csv, summary.json and the plots.

Reproducibility: run ``i`` has its own seed, derived from the study seed and ``i`` alone
(:func:`run_seed`); everything drawn for the run comes from a generator seeded with it, one
uniform number per parameter slot of ``PARAMETERS`` whatever the distributions, then the seed
of its pose noise. So a run does not depend on the chunking, on the executor, nor on the
distributions of the other parameters, and :func:`replay` simulates one run again from its
seed. The chunks are the same (``chunk_size`` runs in index order) for every executor, so
that the local process and a Dask cluster compute the same batches and give the same bits.
"""

from dataclasses import dataclass, field, fields
import json
import math
import pathlib
import sys
import time

import matplotlib.pyplot as plt
import numpy as np
from ofc_robot.batch import (BATCH_SAMPLING_SCHEME, BatchRun, simulate_batch,
                             unsupported_settings)
from ofc_robot.model import require_finite, RobotParameters
from ofc_robot.observer import OBSERVER_STATE_NAMES
# plotting selects the Agg backend; its _save writes and closes a figure.
from ofc_robot.plotting import _save
from ofc_robot.report import _json_ready
from ofc_robot.resources import config_dir, resolve_config
from ofc_robot.scenario import load_scenario, POSE_FIELDS
from ofc_robot.simulation import period_ns, TRAJECTORY_COLUMNS
from scipy.special import ndtr, ndtri
import yaml

try:
    # The baselines of issue 11 part 3 (ofc_robot/baselines.py, simulate_batch(controller=)).
    from ofc_robot.baselines import CONTROLLERS
except ImportError:
    # Before they land: the paper's law only, which simulate_batch runs without the argument.
    CONTROLLERS = ('paper',)

PLANT_FIELDS = tuple(item.name for item in fields(RobotParameters))
WHEEL_FIELDS = ('omega_1', 'omega_2')
# The parameter slots, in the order of the draws. Append only: a new slot at the end keeps
# every earlier draw of every seed.
PARAMETERS = (tuple(f'initial_pose.{name}' for name in POSE_FIELDS)
              + tuple(f'initial_wheel_speeds.{name}' for name in WHEEL_FIELDS)
              + tuple(f'initial_estimate.{name}' for name in OBSERVER_STATE_NAMES)
              + tuple(f'plant.{name}' for name in PLANT_FIELDS)
              + tuple(f'pose_noise.{name}' for name in POSE_FIELDS)
              + ('torque_limit',))
GROUPS = {'initial_pose': POSE_FIELDS, 'initial_wheel_speeds': WHEEL_FIELDS,
          'initial_estimate': OBSERVER_STATE_NAMES, 'plant': PLANT_FIELDS,
          'pose_noise': POSE_FIELDS, 'torque_limit': None}
# Where a parameter's values must lie: (lowest, whether the lowest itself is allowed).
DOMAINS = {**{f'plant.{name}': (0.0, False) for name in PLANT_FIELDS if name not in ('a', 'I_m')},
           'plant.I_m': (0.0, True), 'torque_limit': (0.0, False),
           **{f'pose_noise.{name}': (0.0, True) for name in POSE_FIELDS}}
DISTRIBUTION_KINDS = ('fixed', 'uniform', 'plus_minus', 'percent', 'normal')
STUDY_KEYS = ('name', 'scenario', 'runs', 'seed', 'rate_hz', 'duration', 'chunk_size',
              'controller', 'times', 'success', 'settling', 'success_map', 'worst',
              'envelope_points', 'distributions')
SUCCESS_KEYS = ('error_below', 'at')
SETTLING_KEYS = ('threshold', 'start', 'end')
RECORDED = ('err_norm', 'tau_1', 'tau_2')
METRICS = ('success_error', 'final_error', 'settling_time', 'peak_torque', 'saturated_fraction',
           'torque_effort')
PLOT_FILES = ('envelope.png', 'success_map.png', 'torque_histogram.png')
PERCENTILES = (5, 50, 95)


@dataclass(frozen=True)
class Distribution:
    """
    How one parameter is drawn, from one uniform number ``u`` in ``[0, 1)``.

    Attributes
    ----------
    kind : str
        ``fixed`` (``value``), ``uniform`` (``[low, high]``), ``plus_minus`` (nominal +- a
        half width), ``percent`` (nominal times ``1 +- p / 100``) or ``normal`` (``sigma``
        around ``mean``, the nominal value by default, truncated to ``bounds`` if given).
    value : float or tuple
        The kind's number(s): the value, ``(low, high)``, the half width, ``p`` or ``sigma``.
    mean : float or None
        Mean of a normal distribution; ``None`` for the nominal value.
    bounds : tuple or None
        Truncation ``(low, high)`` of a normal distribution.

    """

    kind: str
    value: object
    mean: float = None
    bounds: tuple = None

    def support(self, nominal):
        """Return ``(low, high)``, the range of the values that can be drawn."""
        if self.kind == 'fixed':
            return self.value, self.value
        if self.kind == 'uniform':
            return self.value
        if self.kind == 'plus_minus':
            return nominal - self.value, nominal + self.value
        if self.kind == 'percent':
            return tuple(sorted((nominal * (1.0 - self.value / 100.0),
                                 nominal * (1.0 + self.value / 100.0))))
        if self.value == 0.0:
            return (self.centre(nominal),) * 2
        return self.bounds or (-math.inf, math.inf)

    def centre(self, nominal):
        """Return the mean of a normal distribution."""
        return nominal if self.mean is None else self.mean

    def sample(self, u, nominal):
        """Return the value drawn for the uniform number ``u``: the inverse of the CDF."""
        if self.kind == 'fixed':
            return float(self.value)
        if self.kind != 'normal':
            low, high = self.support(nominal)
            return float(low + u * (high - low))
        mean = self.centre(nominal)
        if self.value == 0.0:
            return float(mean)
        low, high = self.bounds or (-math.inf, math.inf)
        p_low = ndtr((low - mean) / self.value)
        p_high = ndtr((high - mean) / self.value)
        # u = 0 would be -inf: the generator's u is a multiple of 2**-53, shift it by half.
        p = p_low + (u + 2.0 ** -54) * (p_high - p_low)
        return float(min(high, max(low, mean + self.value * ndtri(p))))

    def describe(self):
        """Return the distribution as the study file writes it."""
        text = {self.kind: list(self.value) if isinstance(self.value, tuple) else self.value}
        if self.mean is not None:
            text['mean'] = self.mean
        if self.bounds is not None:
            text['bounds'] = list(self.bounds)
        return text


@dataclass(frozen=True)
class Study:
    """
    A validated study file; see :func:`load_study` and docs/robustness.md.

    Attributes
    ----------
    name : str
        Study name.
    scenario : Scenario
        The nominal scenario (what the observer and the controller know).
    scenario_source : str
        The scenario as the file names it.
    runs : int
        Number of runs.
    seed : int
        Study seed [>= 0].
    rate_hz : float
        Control rate [Hz].
    duration : float
        Simulated time [s].
    chunk_size : int
        Runs per batch; the same chunks for every executor.
    controller : str
        One of ``CONTROLLERS``.
    times : tuple of float
        Times at which the error norm is reported [s].
    success_error : float
        A run succeeds when it stays finite and its ``err_norm`` at ``success_time`` is below
        this.
    success_time : float
        When the success is judged [s]; the end by default.
    settling_threshold : float
        The settling time is the first time in the window after which ``err_norm`` stays
        below this until the window's end.
    settling_window : tuple of float
        ``(start, end)`` [s].
    success_map : tuple of str
        The two parameters of the success map; empty for no map.
    worst : int
        How many of the worst runs summary.json lists.
    envelope_points : int
        At most this many times in the error envelope.
    distributions : dict
        Parameter name (of ``PARAMETERS``) to :class:`Distribution`.
    source : str
        Where the study came from, for messages.

    """

    name: str
    scenario: object
    scenario_source: str
    runs: int
    seed: int
    rate_hz: float
    duration: float
    chunk_size: int
    controller: str
    times: tuple
    success_error: float
    success_time: float
    settling_threshold: float
    settling_window: tuple
    success_map: tuple
    worst: int
    envelope_points: int
    distributions: dict = field(default_factory=dict)
    source: str = '<mapping>'

    @property
    def steps(self):
        """Return the number of control periods."""
        return self.sample_index(self.duration)

    def sample_index(self, t):
        """Return the index of the sample nearest ``t`` [s], on simulate_batch's time grid."""
        return int(round(t * 1e9 / period_ns(self.rate_hz)))

    def chunks(self):
        """Return the run indices of every chunk, in order."""
        return [range(start, min(start + self.chunk_size, self.runs))
                for start in range(0, self.runs, self.chunk_size)]

    def drawn(self):
        """Return the names of the drawn parameters, in slot order."""
        return [name for name in PARAMETERS if name in self.distributions]

    def with_changes(self, **changes):
        """Return a copy with some fields changed (the CLI's overrides), checked again."""
        values = {item.name: getattr(self, item.name) for item in fields(self)}
        values.update(changes)
        for name in ('runs', 'chunk_size'):
            _positive_int(f'{self.source}: {name}', values[name])
        _non_negative_int(f'{self.source}: seed', values['seed'])
        success_map = values['success_map']
        if success_map and (len(success_map) != 2 or not set(success_map) <= set(
                values['distributions'])):
            raise ValueError(f'{self.source}: success_map must name two drawn parameters '
                             f'(drawn: {self.drawn()}), got {list(success_map)}')
        return Study(**values)


# -- loading -----------------------------------------------------------------------------
def load_study(name_or_path):
    """
    Load and validate a study file: a path, or a name in ``config/studies``.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        ``paper-1-mismatch`` (``config/studies/paper_1_mismatch.yaml``) or a path.

    Returns
    -------
    Study
        The study.

    """
    path = resolve_config(name_or_path, config_dir() / 'studies')
    try:
        document = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: malformed YAML: {error}') from None
    return study_from_mapping(document, str(path))


def study_from_mapping(document, source='<mapping>'):
    """
    Build a :class:`Study` from a parsed study file, naming what is wrong.

    Parameters
    ----------
    document : dict
        The parsed YAML.
    source : str
        Where it came from, for error messages.

    Returns
    -------
    Study
        The study.

    """
    if not isinstance(document, dict):
        raise ValueError(f'{source}: a study file is a mapping, got {type(document).__name__}')
    _known(source, '', document, STUDY_KEYS)
    if 'scenario' not in document:
        raise ValueError(f'{source}: scenario is required (a name in config/ or a path)')
    scenario_source = str(document['scenario'])
    try:
        scenario = load_scenario(scenario_source)
    except (ValueError, FileNotFoundError) as error:
        raise ValueError(f'{source}: scenario: {error}') from None
    unsupported = unsupported_settings(scenario)
    if unsupported:
        raise ValueError(f'{source}: scenario {scenario_source} sets {", ".join(unsupported)}, '
                         'which a study does not model (simulate_batch runs the zoh scheme '
                         'without latency)')
    rate_hz = _positive(f'{source}: rate_hz', document.get('rate_hz', scenario.rate_hz))
    duration = _positive(f'{source}: duration', document.get('duration', scenario.duration))
    controller = document.get('controller', 'paper')
    if controller not in CONTROLLERS:
        raise ValueError(f'{source}: controller must be one of {CONTROLLERS}, got '
                         f'{controller!r}')
    times = document.get('times', [duration * i / 10.0 for i in range(1, 11)])
    if not isinstance(times, list) or not times:
        raise ValueError(f'{source}: times must be a non-empty list of times [s]')
    times = tuple(_in_range(f'{source}: times', t, 0.0, duration) for t in times)
    success = document.get('success') or {}
    _known(source, 'success.', success, SUCCESS_KEYS)
    success_error = _positive(f'{source}: success.error_below', success.get('error_below', 0.05))
    success_time = _in_range(f'{source}: success.at', success.get('at', duration), 0.0, duration)
    settling = document.get('settling') or {}
    _known(source, 'settling.', settling, SETTLING_KEYS)
    threshold = _positive(f'{source}: settling.threshold', settling.get('threshold', 0.05))
    start = _in_range(f'{source}: settling.start', settling.get('start', 0.0), 0.0, duration)
    end = _in_range(f'{source}: settling.end', settling.get('end', duration), start, duration)
    distributions = _distributions(source, document.get('distributions') or {}, scenario)
    drawn = [name for name in PARAMETERS if name in distributions
             and distributions[name].kind != 'fixed']
    success_map = document.get('success_map', drawn[:2] if len(drawn) >= 2 else [])
    study = Study(
        name=str(document.get('name', pathlib.Path(source).stem)), scenario=scenario,
        scenario_source=scenario_source, runs=document.get('runs', 100),
        seed=document.get('seed', 0), rate_hz=rate_hz, duration=duration,
        chunk_size=document.get('chunk_size', 250), controller=controller, times=times,
        success_error=success_error, success_time=success_time, settling_threshold=threshold,
        settling_window=(start, end),
        success_map=tuple(success_map) if isinstance(success_map, list) else success_map,
        worst=document.get('worst', 10), envelope_points=document.get('envelope_points', 600),
        distributions=distributions, source=source)
    for name in ('worst', 'envelope_points'):
        _positive_int(f'{source}: {name}', getattr(study, name))
    if not isinstance(study.success_map, tuple):
        raise ValueError(f'{source}: success_map must be a list of two parameter names')
    return study.with_changes()


def _distributions(source, document, scenario):
    """Parse the ``distributions`` section: groups of parameters, or torque_limit alone."""
    if not isinstance(document, dict):
        raise ValueError(f'{source}: distributions must be a mapping of groups '
                         f'{list(GROUPS)}')
    _known(source, 'distributions.', document, GROUPS)
    result = {}
    for group, body in document.items():
        members = GROUPS[group]
        if members is None:
            items = {group: body}
        else:
            if not isinstance(body, dict):
                raise ValueError(f'{source}: distributions.{group} must map the names '
                                 f'{list(members)} to distributions')
            _known(source, f'distributions.{group}.', body, members)
            items = {f'{group}.{name}': spec for name, spec in body.items()}
        for name, spec in items.items():
            where = f'{source}: distributions.{name}'
            distribution = parse_distribution(where, spec)
            _check_support(where, name, distribution, nominal_value(scenario, name))
            result[name] = distribution
    return result


def parse_distribution(where, spec):
    """
    Parse one distribution: a number (fixed) or a mapping with one kind.

    Parameters
    ----------
    where : str
        The parameter, for error messages.
    spec : float or dict
        ``0.3``, ``{fixed: 0.3}``, ``{uniform: [low, high]}``, ``{plus_minus: 0.5}``,
        ``{percent: 20}``, ``{normal: sigma}`` with optional ``mean`` and ``bounds``.

    Returns
    -------
    Distribution
        The distribution.

    """
    if not isinstance(spec, dict):
        spec = {'fixed': spec}
    kinds = [kind for kind in DISTRIBUTION_KINDS if kind in spec]
    if len(kinds) != 1:
        raise ValueError(f'{where}: give exactly one of {list(DISTRIBUTION_KINDS)}, got '
                         f'{sorted(spec)}')
    kind = kinds[0]
    allowed = (kind, 'mean', 'bounds') if kind == 'normal' else (kind,)
    _known(where, '', spec, allowed)
    value = spec[kind]
    if kind == 'uniform':
        value = _pair(f'{where}: uniform', value)
    elif kind == 'fixed':
        value = require_finite(f'{where}: fixed', value)
    else:
        value = require_finite(f'{where}: {kind}', value)
        if value < 0.0:
            raise ValueError(f'{where}: {kind} must be >= 0, got {value!r}')
        if kind == 'percent' and value >= 100.0:
            raise ValueError(f'{where}: percent must be below 100, got {value!r}')
    mean = spec.get('mean')
    bounds = spec.get('bounds')
    return Distribution(kind, value,
                        None if mean is None else require_finite(f'{where}: mean', mean),
                        None if bounds is None else _pair(f'{where}: bounds', bounds))


def nominal_value(scenario, name):
    """Return the scenario's value of a parameter (``inf`` for no torque limit)."""
    group, _, member = name.partition('.')
    if group == 'initial_pose':
        return scenario.initial_pose[POSE_FIELDS.index(member)]
    if group == 'initial_wheel_speeds':
        return scenario.initial_wheel_speeds[WHEEL_FIELDS.index(member)]
    if group == 'initial_estimate':
        return scenario.initial_estimate[OBSERVER_STATE_NAMES.index(member)]
    if group == 'plant':
        return getattr(scenario.robot, member)
    if group == 'pose_noise':
        return 0.0
    return math.inf


def _check_support(where, name, distribution, nominal):
    """Refuse a distribution that can draw a value outside the parameter's domain."""
    relative = distribution.kind in ('plus_minus', 'percent') or (
        distribution.kind == 'normal' and distribution.mean is None)
    if relative and not math.isfinite(nominal):
        raise ValueError(f'{where}: the scenario has no nominal value (no limit); use fixed, '
                         'uniform, or normal with a mean')
    if name not in DOMAINS:
        return
    lowest, inclusive = DOMAINS[name]
    low, _ = distribution.support(nominal)
    if low < lowest or (low == lowest and not inclusive):
        sign = '>=' if inclusive else '>'
        hint = ('; a normal distribution needs bounds: [low, high]'
                if distribution.kind == 'normal' and distribution.bounds is None else '')
        raise ValueError(f'{where}: {distribution.describe()} can draw {low!r}, but the '
                         f'values must be {sign} {lowest!r}{hint}')


def _known(source, prefix, mapping, allowed):
    """Raise naming the unknown keys of a mapping."""
    unknown = sorted(str(key) for key in set(mapping) - set(allowed))
    if unknown:
        raise ValueError(f'{source}: unknown key(s) {[prefix.strip() + k for k in unknown]}; '
                         f'allowed: {list(allowed)}')


def _positive(name, value):
    number = require_finite(name, value)
    if number <= 0.0:
        raise ValueError(f'{name} must be > 0, got {number!r}')
    return number


def _in_range(name, value, low, high):
    number = require_finite(name, value)
    if not low <= number <= high:
        raise ValueError(f'{name}: {number!r} is outside [{low!r}, {high!r}]')
    return number


def _pair(name, value):
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f'{name} must be [low, high], got {value!r}')
    low, high = (require_finite(name, v) for v in value)
    if low > high:
        raise ValueError(f'{name}: low {low!r} is above high {high!r}')
    return low, high


def _positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f'{name} must be an integer >= 1, got {value!r}')


def _non_negative_int(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f'{name} must be an integer >= 0, got {value!r}')


# -- drawing -----------------------------------------------------------------------------
def run_seed(study_seed, index):
    """Return the seed of run ``index``: 63 bits from ``SeedSequence([study_seed, index])``."""
    state = np.random.SeedSequence([study_seed, index]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def draw(study, seed):
    """
    Return what run ``seed`` draws: every parameter's value, and the seed of its noise.

    Parameters
    ----------
    study : Study
        The study.
    seed : int
        The run's seed (:func:`run_seed`).

    Returns
    -------
    tuple
        ``(values, noise_seed)``: ``{name: value}`` over ``PARAMETERS`` (the nominal value
        where nothing is drawn, ``inf`` for no torque limit), and an int.

    """
    generator = np.random.default_rng(seed)
    uniforms = generator.random(len(PARAMETERS))
    noise_seed = int(generator.integers(2 ** 63))
    values = {}
    for slot, name in enumerate(PARAMETERS):
        nominal = nominal_value(study.scenario, name)
        distribution = study.distributions.get(name)
        values[name] = nominal if distribution is None else distribution.sample(
            float(uniforms[slot]), nominal)
    return values, noise_seed


def batch_run(study, values, noise_seed):
    """Return the :class:`BatchRun` of drawn values."""
    scenario = study.scenario
    changes = {}
    for group, attribute in (('initial_pose', 'initial_pose'),
                             ('initial_wheel_speeds', 'initial_wheel_speeds'),
                             ('initial_estimate', 'initial_estimate')):
        names = [f'{group}.{member}' for member in GROUPS[group]]
        if any(name in study.distributions for name in names):
            changes[attribute] = tuple(values[name] for name in names)
    if changes:
        scenario = scenario.with_changes(**changes)
    plant = None
    if any(name.startswith('plant.') for name in study.distributions):
        plant = RobotParameters(**{name: values[f'plant.{name}'] for name in PLANT_FIELDS})
    noise = tuple(values[f'pose_noise.{name}'] for name in POSE_FIELDS)
    limit = values['torque_limit']
    return BatchRun(scenario, plant_robot=plant, pose_noise_std=noise,
                    noise_seed=noise_seed if any(noise) else None,
                    torque_limit=limit if math.isfinite(limit) else None)


# -- running -----------------------------------------------------------------------------
def run_chunk(study, indices, seeds=None):
    """
    Simulate some runs of a study together and return their metrics.

    Parameters
    ----------
    study : Study
        The study.
    indices : sequence of int
        Run indices.
    seeds : sequence of int, optional
        Their seeds; :func:`run_seed` of the indices by default (a replay passes its own).

    Returns
    -------
    dict
        Arrays with one entry per run: ``index``, ``seed``, the drawn parameters, ``finite``,
        ``success``, ``error_at`` (runs x times), the ``METRICS``, ``envelope`` (runs x
        envelope times) and ``failure`` (messages, '' for none).

    """
    indices = list(indices)
    seeds = [run_seed(study.seed, i) for i in indices] if seeds is None else list(seeds)
    drawn = study.drawn()
    runs, table = [], {name: [] for name in drawn}
    for index, seed in zip(indices, seeds):
        values, noise_seed = draw(study, seed)
        try:
            runs.append(batch_run(study, values, noise_seed))
        except ValueError as error:
            raise ValueError(f'{study.source}: run {index} (seed {seed}): {error}') from None
        for name in drawn:
            table[name].append(values[name])
    batch = simulate_batch(runs, rate_hz=study.rate_hz, duration=study.duration,
                           record=RECORDED, on_non_finite='flag', **controller_option(study))
    metrics = run_metrics(study, batch, runs)
    metrics.update({'index': np.array(indices), 'seed': np.array(seeds, dtype=np.uint64)})
    metrics.update({name: np.array(column) for name, column in table.items()})
    metrics['failure'] = [batch.failures.get(i, '') for i in range(len(runs))]
    return metrics


def controller_option(study):
    """Return simulate_batch's ``controller`` argument: none for the paper's law."""
    return {} if study.controller == 'paper' else {'controller': study.controller}


def envelope_indices(study):
    """Return the sample indices of the error envelope: evenly spaced, the last included."""
    stride = max(1, math.ceil(study.steps / study.envelope_points))
    indices = list(range(0, study.steps + 1, stride))
    if indices[-1] != study.steps:
        indices.append(study.steps)
    return np.array(indices)


def run_metrics(study, batch, runs):
    """Return the per-run metrics of a batch (see :func:`run_chunk`)."""
    err = batch.columns['err_norm']
    tau_1, tau_2 = batch.columns['tau_1'], batch.columns['tau_2']
    t = batch.t
    finite = np.isfinite(err).all(axis=1) & np.isfinite(tau_1).all(axis=1) & \
        np.isfinite(tau_2).all(axis=1)
    final = err[:, -1]
    judged = err[:, study.sample_index(study.success_time)]
    with np.errstate(invalid='ignore'):
        success = finite & (judged < study.success_error)
        peak = np.maximum(np.abs(tau_1).max(axis=1), np.abs(tau_2).max(axis=1))
        limits = np.array([math.inf if run.torque_limit is None else run.torque_limit
                           for run in runs])[:, None]
        saturated = ((np.abs(tau_1) > limits) | (np.abs(tau_2) > limits)).mean(axis=1)
        # Rectangle rule, as the torque holds over each period (the last sample is not held).
        dt = t[1] - t[0]
        effort = ((tau_1[:, :-1] ** 2 + tau_2[:, :-1] ** 2) * dt).sum(axis=1)
    time_index = np.array([study.sample_index(time) for time in study.times])
    return {'finite': finite, 'success': success, 'error_at': err[:, time_index],
            'success_error': judged, 'final_error': final,
            'settling_time': settling_times(study, t, err),
            'peak_torque': peak, 'saturated_fraction': saturated, 'torque_effort': effort,
            'envelope': err[:, envelope_indices(study)]}


def settling_times(study, t, err):
    """
    Return the settling time of every run.

    It is the first time of the window after which ``err_norm`` stays below the threshold
    until the window's end; NaN when it is above (or not finite) at the end.
    """
    start, end = (study.sample_index(value) for value in study.settling_window)
    window = err[:, start:end + 1]
    with np.errstate(invalid='ignore'):
        above = ~(window < study.settling_threshold)
    # The last sample above the threshold, counted from the window's end.
    last_from_end = np.argmax(above[:, ::-1], axis=1)
    never_above = ~above.any(axis=1)
    first_settled = np.where(never_above, 0, above.shape[1] - last_from_end)
    times = t[start:end + 1]
    settled = first_settled < above.shape[1]
    return np.where(settled, times[np.minimum(first_settled, above.shape[1] - 1)], math.nan)


class Progress:
    """Chunks done of the total, runs per second and the time left, on a stream."""

    def __init__(self, chunks, runs, stream=sys.stderr, clock=time.perf_counter):
        self.chunks = chunks
        self.runs = runs
        self.stream = stream
        self.clock = clock
        self.started = clock()
        self.chunks_done = self.runs_done = 0

    def update(self, runs):
        """Count a finished chunk of ``runs`` runs and print a line."""
        self.chunks_done += 1
        self.runs_done += runs
        elapsed = max(self.clock() - self.started, 1e-9)
        rate = self.runs_done / elapsed
        left = (self.runs - self.runs_done) / rate
        if self.stream is not None:
            print(f'ofc-study: chunk {self.chunks_done}/{self.chunks}, {self.runs_done}/'
                  f'{self.runs} runs, {rate:.1f} runs/s, ETA {left:.0f} s', file=self.stream,
                  flush=True)


def run_study(study, client=None, progress=None):
    """
    Run every chunk of a study, locally or on a Dask cluster.

    Parameters
    ----------
    study : Study
        The study.
    client : distributed.Client, optional
        A Dask client: the chunks are mapped on its workers. ``None`` (the default) runs
        them one after the other in this process.
    progress : Progress, optional
        Told of every finished chunk.

    Returns
    -------
    StudyResult
        The runs in index order.

    """
    chunks = study.chunks()
    started = time.perf_counter()
    results = [None] * len(chunks)
    if client is None:
        for number, indices in enumerate(chunks):
            results[number] = run_chunk(study, indices)
            if progress is not None:
                progress.update(len(indices))
    else:
        from dask.distributed import as_completed

        # The study (a few kB) goes with each task: a scattered copy, whose key is its hash,
        # is released when a run ends and lost by the next run of the same study.
        futures = client.map(run_chunk, [study] * len(chunks), chunks, pure=False)
        number_of = {future.key: number for number, future in enumerate(futures)}
        for future in as_completed(futures):
            number = number_of[future.key]
            results[number] = future.result()
            if progress is not None:
                progress.update(len(chunks[number]))
    return StudyResult(study, _concatenate(results), time.perf_counter() - started)


def _concatenate(results):
    """Join the chunks' dicts in order."""
    joined = {}
    for name in results[0]:
        if name == 'failure':
            joined[name] = [message for result in results for message in result[name]]
        else:
            joined[name] = np.concatenate([result[name] for result in results])
    return joined


def replay(study, which):
    """
    Simulate one run of a study again, recording every column.

    Parameters
    ----------
    study : Study
        The study.
    which : int
        A run index (``0 <= which < study.runs``) or a run seed (anything else).

    Returns
    -------
    tuple
        ``(index, seed, result, metrics)``: the index (``None`` for a bare seed), the seed,
        the :class:`ofc_robot.simulation.SimulationResult` and :func:`run_chunk`'s metrics.

    """
    which = int(which)
    if which < 0:
        raise ValueError(f'--replay takes a run index or a run seed (>= 0), got {which}')
    index, seed = (which, run_seed(study.seed, which)) if which < study.runs else (None, which)
    values, noise_seed = draw(study, seed)
    run = batch_run(study, values, noise_seed)
    batch = simulate_batch([run], rate_hz=study.rate_hz, duration=study.duration,
                           record=TRAJECTORY_COLUMNS, on_non_finite='flag',
                           **controller_option(study))
    metrics = run_chunk(study, [-1 if index is None else index], [seed])
    return index, seed, batch.run(0), metrics


@dataclass
class StudyResult:
    """
    The runs of a study, in index order.

    Attributes
    ----------
    study : Study
        What ran.
    table : dict
        :func:`run_chunk`'s arrays, joined.
    wall_time : float
        Wall-clock time of the runs [s].

    """

    study: Study
    table: dict
    wall_time: float


# -- outputs -----------------------------------------------------------------------------
def csv_columns(study):
    """Return the columns of runs.csv."""
    return (['index', 'seed'] + study.drawn() + ['finite', 'success']
            + [f'err_at_{t:g}' for t in study.times] + list(METRICS) + ['failure'])


def csv_rows(study, table):
    """Yield the rows of runs.csv as lists of strings (floats exactly, with repr)."""
    for row in range(len(table['index'])):
        values = [str(int(table['index'][row])), str(int(table['seed'][row]))]
        values += [repr(float(table[name][row])) for name in study.drawn()]
        values += [str(bool(table['finite'][row])), str(bool(table['success'][row]))]
        values += [repr(float(v)) for v in table['error_at'][row]]
        values += [repr(float(table[name][row])) for name in METRICS]
        values.append(table['failure'][row].replace(',', ';'))
        yield values


def summarize(result, executor='local'):
    """
    Return summary.json of a study: success rate, percentiles, the worst runs.

    Everything but ``execution`` depends on the study file (and the seed) alone.
    """
    study, table = result.study, result.table
    finite = table['finite']
    worst_order = sorted(range(len(finite)), key=lambda i: (
        bool(finite[i]), -float(table['success_error'][i]) if finite[i] else 0.0, i))
    settling = table['settling_time']
    summary = {
        'study': study.name, 'file': study.source, 'scenario': study.scenario_source,
        'controller': study.controller, 'sampling_scheme': BATCH_SAMPLING_SCHEME,
        'runs': study.runs, 'seed': study.seed,
        'rate_hz': study.rate_hz, 'duration': study.duration, 'chunk_size': study.chunk_size,
        'distributions': {name: study.distributions[name].describe() for name in study.drawn()},
        'success': {'definition': f'finite, and err_norm < {study.success_error:g} at '
                                  f't = {study.success_time:g} s',
                    'rate': float(np.mean(table['success'])),
                    'count': int(np.sum(table['success'])),
                    'non_finite': int(np.sum(~finite))},
        'percentiles_over': 'the finite runs',
        'err_norm_at': {f'{t:g}': _stats(table['error_at'][finite, i])
                        for i, t in enumerate(study.times)},
        'success_error': _stats(table['success_error'][finite]),
        'final_error': _stats(table['final_error'][finite]),
        'settling_time': {'threshold': study.settling_threshold,
                          'window': list(study.settling_window),
                          'settled': int(np.sum(np.isfinite(settling))),
                          **_stats(settling[np.isfinite(settling)])},
        'peak_torque': _stats(table['peak_torque'][finite]),
        'saturated_fraction': _stats(table['saturated_fraction'][finite]),
        'torque_effort': _stats(table['torque_effort'][finite]),
        'worst': [_worst_entry(study, table, i) for i in worst_order[:study.worst]],
        'execution': {'executor': executor, 'wall_time_s': result.wall_time,
                      'runs_per_second': study.runs / result.wall_time},
    }
    return _json_ready(summary)


def _stats(values):
    """Return mean, percentiles and max of some values (``None`` entries if there are none)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {'mean': None, **{f'p{p}': None for p in PERCENTILES}, 'max': None}
    return {'mean': float(values.mean()),
            **{f'p{p}': float(np.percentile(values, p)) for p in PERCENTILES},
            'max': float(values.max())}


def _worst_entry(study, table, row):
    """Return one of the worst runs, with how to replay it."""
    entry = {'index': int(table['index'][row]), 'seed': int(table['seed'][row]),
             'success_error': float(table['success_error'][row]),
             'final_error': float(table['final_error'][row]),
             'success': bool(table['success'][row]),
             'peak_torque': float(table['peak_torque'][row])}
    entry.update({name: float(table[name][row]) for name in study.drawn()})
    if table['failure'][row]:
        entry['failure'] = table['failure'][row]
    return entry


def write_study(result, out_dir, executor='local', success_map=None):
    """
    Write runs.csv, summary.json and the plots of a study.

    Parameters
    ----------
    result : StudyResult
        The runs.
    out_dir : str or pathlib.Path
        Output folder, created if needed.
    executor : str
        How it ran, for summary.json's ``execution``.
    success_map : sequence of str, optional
        The two parameters of the success map; the study's by default.

    Returns
    -------
    tuple
        ``(summary, files)``.

    """
    study = result.study
    if success_map is not None:
        study = study.with_changes(success_map=tuple(success_map))
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [','.join(csv_columns(study))]
    lines += [','.join(row) for row in csv_rows(study, result.table)]
    (out / 'runs.csv').write_text('\n'.join(lines) + '\n')
    summary = summarize(result, executor)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    files = [out / 'runs.csv', out / 'summary.json'] + plot_study(study, result.table, out)
    return summary, files


def plot_study(study, table, out):
    """Draw the error envelope, the success map and the torque histogram; return the files."""
    written = []
    finite = table['finite']
    t = envelope_indices(study) * period_ns(study.rate_hz) * 1e-9
    figure, axes = plt.subplots(figsize=(8, 4.5))
    envelope = table['envelope'][finite]
    if envelope.size:
        low, median, high = np.percentile(envelope, PERCENTILES, axis=0)
        axes.fill_between(t, low, high, alpha=0.3, label='5-95 %')
        axes.plot(t, median, label='median')
        axes.set_yscale('log')
    axes.set_xlabel('t [s]')
    axes.set_ylabel('err_norm')
    axes.grid(True, which='both')
    axes.legend()
    axes.set_title(f'{study.name}: tracking error over {int(np.sum(finite))} finite runs')
    written.append(_save(figure, out / PLOT_FILES[0]))

    if study.success_map:
        written.append(_success_map(study, table, out / PLOT_FILES[1]))

    figure, axes = plt.subplots(figsize=(8, 4.5))
    axes.hist(table['peak_torque'][finite], bins=40)
    axes.set_xlabel('peak |tau| of the law over the run [N m]')
    axes.set_ylabel('runs')
    axes.grid(True)
    axes.set_title(f'{study.name}: peak torque')
    written.append(_save(figure, out / PLOT_FILES[2]))
    return written


def _success_map(study, table, path):
    """Draw the success and the failures over two drawn parameters."""
    figure, axes = plt.subplots(figsize=(6, 5))
    first, second = study.success_map
    success = table['success']
    for mask, style, label in ((success, 'o', 'success'), (~success, 'x', 'failure')):
        axes.plot(table[first][mask], table[second][mask], style, markersize=3,
                  label=f'{label} ({int(np.sum(mask))})')
    axes.set_xlabel(first)
    axes.set_ylabel(second)
    axes.grid(True)
    axes.legend()
    axes.set_title(f'{study.name}: success (err_norm < {study.success_error:g} at '
                   f'{study.success_time:g} s)')
    return _save(figure, path)

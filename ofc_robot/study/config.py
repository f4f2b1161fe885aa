"""
The study file: its schema, its validation, and the distributions of the drawn parameters.

A study file (YAML, see docs/robustness.md and ``config/studies/``) names a scenario, a run
count, a seed, the loop that runs (``sampling_scheme``, ``computation_delay``,
``latency_compensation``: the scenario's by default, so ``midpoint`` as the nodes) and
distributions over the initial pose, wheel speeds and estimate, the plant's parameters (model
mismatch: the observer and the controller keep the scenario's), the pose noise, the torque
limit and the pose latency and its jitter. :func:`load_study` reads one into a :class:`Study`.
"""

from dataclasses import dataclass, field, fields
import math
import pathlib

from ofc_robot.adaptation import AdaptationSettings
from ofc_robot.baselines import CONTROLLERS
from ofc_robot.batch import unsupported_settings
from ofc_robot.disturbance import PlantDisturbance
from ofc_robot.model import require_finite, RobotParameters
from ofc_robot.observer import OBSERVER_STATE_NAMES
from ofc_robot.resources import config_dir, resolve_config
from ofc_robot.sampled import check_scheme
from ofc_robot.scenario import load_scenario, POSE_FIELDS
from ofc_robot.simulation import period_ns
from scipy.special import ndtr, ndtri
import yaml

PLANT_FIELDS = tuple(item.name for item in fields(RobotParameters))
WHEEL_FIELDS = ('omega_1', 'omega_2')
# The parameter slots, in the order of the draws. Append only: a new slot at the end keeps
# every earlier draw of every seed.
PARAMETERS = (tuple(f'initial_pose.{name}' for name in POSE_FIELDS)
              + tuple(f'initial_wheel_speeds.{name}' for name in WHEEL_FIELDS)
              + tuple(f'initial_estimate.{name}' for name in OBSERVER_STATE_NAMES)
              + tuple(f'plant.{name}' for name in PLANT_FIELDS)
              + tuple(f'pose_noise.{name}' for name in POSE_FIELDS)
              + ('torque_limit', 'pose_latency', 'pose_latency_jitter'))
# The slots drawn before the run's noise seed (the first ones); the later ones are drawn after
# it, so that adding them kept the noise of every earlier seed.
FIRST_SLOTS = PARAMETERS.index('torque_limit') + 1
GROUPS = {'initial_pose': POSE_FIELDS, 'initial_wheel_speeds': WHEEL_FIELDS,
          'initial_estimate': OBSERVER_STATE_NAMES, 'plant': PLANT_FIELDS,
          'pose_noise': POSE_FIELDS, 'torque_limit': None, 'pose_latency': None,
          'pose_latency_jitter': None}
# Where a parameter's values must lie: (lowest, whether the lowest itself is allowed).
DOMAINS = {**{f'plant.{name}': (0.0, False) for name in PLANT_FIELDS if name not in ('a', 'I_m')},
           'plant.I_m': (0.0, True), 'torque_limit': (0.0, False),
           'pose_latency': (0.0, True), 'pose_latency_jitter': (0.0, True),
           **{f'pose_noise.{name}': (0.0, True) for name in POSE_FIELDS}}
DISTRIBUTION_KINDS = ('fixed', 'uniform', 'plus_minus', 'percent', 'normal')
# The scenario fields of the loop that a study file may set; every run shares them.
LOOP_KEYS = ('sampling_scheme', 'computation_delay', 'latency_compensation')
STUDY_KEYS = ('name', 'scenario', 'runs', 'seed', 'rate_hz', 'duration', 'chunk_size',
              'controller', 'times', 'success', 'settling', 'success_map', 'worst',
              'envelope_points', 'distributions') + LOOP_KEYS
SUCCESS_KEYS = ('error_below', 'at')
# The scenario section as a mapping: the scenario file, and what a study sets over it.
SCENARIO_KEYS = ('file', 'adaptation', 'disturbance')
SETTLING_KEYS = ('threshold', 'start', 'end')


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
        The nominal scenario (what the observer and the controller know), with the study
        file's ``sampling_scheme``, ``computation_delay`` and ``latency_compensation``.
    scenario_source : str
        The scenario file as the study file names it (``scenario`` or ``scenario.file``).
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
    scenario_source, scenario = _scenario(source, document['scenario'])
    unsupported = unsupported_settings(scenario)
    if unsupported:
        raise ValueError(f'{source}: scenario {scenario_source} sets {", ".join(unsupported)}, '
                         'which a study does not model (see ofc_robot.batch.unsupported_settings)')
    loop = {name: document[name] for name in LOOP_KEYS if name in document}
    for name in ('computation_delay', 'latency_compensation'):
        if name in loop and not isinstance(loop[name], bool):
            raise ValueError(f'{source}: {name} must be true or false, got {loop[name]!r}')
    if 'sampling_scheme' in loop:
        try:
            check_scheme(loop['sampling_scheme'])
        except ValueError as error:
            raise ValueError(f'{source}: {error}') from None
    scenario = scenario.with_changes(**loop)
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


def _scenario(source, section):
    """
    Load the ``scenario`` section: a name or path, or a mapping of it and its overrides.

    The mapping ``{file: NAME_OR_PATH, adaptation: {...}, disturbance: {...}}`` sets some of
    the adaptation extension's settings (``adaptation.*`` of the ``/**`` section) and of the
    plant's disturbance (``plant_simulator``'s ``disturbance.*``) over the scenario file's,
    checked as the nodes check them. Returns ``(scenario file as given, Scenario)``.
    """
    changes = {}
    if isinstance(section, dict):
        _known(source, 'scenario.', section, SCENARIO_KEYS)
        if 'file' not in section:
            raise ValueError(f'{source}: scenario.file is required (a name in config/ or a '
                             'path)')
        changes = {name: section[name] for name in ('adaptation', 'disturbance')
                   if name in section}
        section = section['file']
    scenario_source = str(section)
    try:
        scenario = load_scenario(scenario_source)
    except (ValueError, FileNotFoundError) as error:
        raise ValueError(f'{source}: scenario: {error}') from None
    overrides = {}
    for name, kind in (('adaptation', AdaptationSettings), ('disturbance', PlantDisturbance)):
        if name not in changes:
            continue
        if not isinstance(changes[name], dict):
            raise ValueError(f'{source}: scenario.{name} must be a mapping of '
                             f'{list(getattr(scenario, name).as_dict())}')
        try:
            overrides[name] = kind.from_mapping({**getattr(scenario, name).as_dict(),
                                                 **changes[name]})
        except (TypeError, ValueError) as error:
            raise ValueError(f'{source}: scenario.{name}: {error}') from None
    return scenario_source, scenario.with_changes(**overrides)


def _distributions(source, document, scenario):
    """Parse ``distributions``: groups of parameters, or torque_limit or a latency alone."""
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
    if group in ('pose_latency', 'pose_latency_jitter'):
        return getattr(scenario, group)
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

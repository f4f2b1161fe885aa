"""
Scenarios: a robot, gains, a reference, initial conditions and scheduled pose perturbations.

A scenario file is a ROS 2 parameter file, so that one YAML file configures ``ofc-sim`` and the
ROS nodes alike: the ``/**`` section holds what every node shares, and the sections
``/**/plant_simulator``, ``/**/observer``, ``/**/controller`` and ``/**/reference`` (or the bare
node names) hold each node's own parameters, in any namespace. Nested mappings stand for ROS's
dotted names (``robot: {r: 0.15}`` is ``robot.r``). What each parameter sets, and its default,
comes from the parameter schema (:mod:`ofc_robot.parameters`).
"""

from dataclasses import dataclass, field, fields, InitVar, replace

from ofc_robot.adaptation import AdaptationSettings
from ofc_robot.controller import ControllerGains
from ofc_robot.disturbance import PlantDisturbance
from ofc_robot.model import (checked_keys, require_finite, require_finite_vector,
                             require_positive, RobotModel, RobotParameters)
from ofc_robot.observer import OBSERVER_METHODS, ObserverGains, PassiveObserver
from ofc_robot.parameters import (default, EVENT_MODES, NODES, one_value_names, POSE_FIELDS,
                                  scenario_entries, SHARED)
from ofc_robot.planning import (GoalSchedule, PlannedReference, PlanningLimits,
                                RecoverySettings, ScheduledProfile, ScheduledReference)
from ofc_robot.reference import make_profile, PROFILE_FIELDS, VirtualRobot
from ofc_robot.resources import resolve_config
from ofc_robot.sampled import check_scheme
import yaml

EVENT_COLUMNS = ('time', 'field', 'value', 'mode')


@dataclass(frozen=True)
class PoseEvent:
    """
    A scheduled perturbation of the plant's pose, such as the impact at ``t_m`` of Section V.

    Attributes
    ----------
    time : float
        When it happens [s].
    field : str
        ``x``, ``y`` or ``phi``.
    value : float
        New value (``set``) or increment (``add``) [m or rad].
    mode : str
        ``set`` or ``add``.

    """

    time: float
    field: str
    value: float
    mode: str = EVENT_MODES[0]

    def __post_init__(self):
        """Validate the event."""
        object.__setattr__(self, 'time', require_finite('events.time', self.time))
        if self.time < 0.0:
            raise ValueError(f'events.time must be >= 0, got {self.time!r}')
        if self.field not in POSE_FIELDS:
            raise ValueError(f'events.field must be one of {POSE_FIELDS}, got {self.field!r}')
        if self.mode not in EVENT_MODES:
            raise ValueError(f'events.mode must be one of {EVENT_MODES}, got {self.mode!r}')
        object.__setattr__(self, 'value', require_finite('events.value', self.value))

    def apply(self, state):
        """
        Return the plant state with the perturbation applied.

        Parameters
        ----------
        state : sequence of float
            ``(x, y, phi, omega_1, omega_2)``.

        Returns
        -------
        tuple of float
            The perturbed state.

        """
        index = POSE_FIELDS.index(self.field)
        values = list(state)
        values[index] = self.value if self.mode == 'set' else values[index] + self.value
        return tuple(values)


@dataclass(frozen=True)
class Scenario:
    """
    Everything needed to simulate one closed loop.

    Attributes
    ----------
    name : str
        Scenario name.
    robot : RobotParameters
        Physical parameters.
    observer_gains : ObserverGains
        Observer gains.
    controller_gains : ControllerGains
        Controller gains.
    profile : dict
        Reference profile, as accepted by :func:`ofc_robot.reference.make_profile`.
    reference_pose : tuple of float
        Initial pose of the virtual robot [m, m, rad].
    initial_pose : tuple of float
        Initial robot pose ``eta(0)`` [m, m, rad].
    initial_wheel_speeds : tuple of float
        Initial ``omega(0)`` [rad/s].
    initial_estimate : tuple of float
        Initial observer state ``(eta_hat(0), X_hat(0))``.
    duration : float
        Simulated time [s].
    rate_hz : float
        Control rate of the sampled loop [Hz].
    observer_method : str
        Observer discretization in the sampled loop, one of ``OBSERVER_METHODS``.
    max_substep : float
        Largest RK4 substep of the plant in the sampled loop [s].
    events : tuple of PoseEvent
        Scheduled pose perturbations.
    sampling_scheme : str
        Sampled-data scheme of the law, one of ``ofc_robot.sampled.SAMPLING_SCHEMES``
        (parameter ``controller.sampling_scheme``).
    pose_latency : float
        Delay from a pose's stamp to its arrival at the loop [s], >= 0 (parameter
        ``plant_simulator.pose_latency``).
    pose_latency_jitter : float
        Extra delay of each pose, uniform in ``[0, pose_latency_jitter]`` [s], >= 0 (parameter
        ``plant_simulator.pose_latency_jitter``).
    latency_seed : int
        Seed of the jitter, >= 0 (parameter ``plant_simulator.latency_seed``).
    computation_delay : bool
        The torque computed at ``t_k`` acts from ``t_(k+1)`` (parameter
        ``controller.computation_delay``).
    latency_compensation : bool
        The controller predicts the state from the pose's stamp to the time its torque acts
        (parameter ``controller.latency_compensation``).
    plant_robot : RobotParameters or None
        The simulated robot when it differs from ``robot``, which the observer and the
        controller use (the ``plant_simulator`` section's ``robot.*``, over the shared ones).
    disturbance : PlantDisturbance
        Slope and Coulomb friction on the plant (``plant_simulator.disturbance.*``); none
        acts by default (model (1) as it is).
    adaptation : AdaptationSettings
        The adaptation extension of the observer and the controller (``adaptation.*`` of
        the ``/**`` section, which both read); off by default.
    planning : ofc_robot.planning.PlanningLimits
        Limits of the plans of ``profile.type: goals`` and of recoveries (parameters
        ``reference.planning.*``).
    recovery : ofc_robot.planning.RecoverySettings
        Recovery at rest (parameters ``reference.recovery.*``); enabled, the sampled loop
        replans back to the goal (or to the resting reference) when the robot is displaced.

    """

    name: str = default('scenario.name')
    robot: RobotParameters = field(default_factory=RobotParameters)
    observer_gains: ObserverGains = field(default_factory=ObserverGains)
    controller_gains: ControllerGains = field(default_factory=ControllerGains)
    profile: dict = field(default_factory=lambda: {'type': default('profile.type')})
    reference_pose: tuple = tuple(default('initial_pose', 'reference'))
    initial_pose: tuple = tuple(default('initial_pose', 'plant_simulator'))
    initial_wheel_speeds: tuple = tuple(default('initial_wheel_speeds'))
    initial_estimate: tuple = tuple(default('initial_estimate'))
    duration: float = default('scenario.duration')
    rate_hz: float = default('rate_hz')
    observer_method: str = default('method')
    max_substep: float = default('max_substep')
    events: tuple = ()
    sampling_scheme: str = default('sampling_scheme')
    pose_latency: float = default('pose_latency')
    pose_latency_jitter: float = default('pose_latency_jitter')
    latency_seed: int = default('latency_seed')
    computation_delay: bool = default('computation_delay', 'controller')
    latency_compensation: bool = default('latency_compensation')
    plant_robot: RobotParameters = None
    disturbance: PlantDisturbance = field(default_factory=PlantDisturbance)
    adaptation: AdaptationSettings = field(default_factory=AdaptationSettings)
    planning: PlanningLimits = field(default_factory=PlanningLimits)
    recovery: RecoverySettings = field(default_factory=RecoverySettings)
    # False lets gains that break |k(t)| < 1 through, for ofc-check to report them.
    check_k_bound: InitVar[bool] = True

    def __post_init__(self, check_k_bound):
        """Validate every field, naming the one that is wrong."""
        object.__setattr__(self, 'reference_pose',
                           require_finite_vector('reference_pose', self.reference_pose, 3))
        object.__setattr__(self, 'initial_pose',
                           require_finite_vector('initial_pose', self.initial_pose, 3))
        object.__setattr__(self, 'initial_wheel_speeds', require_finite_vector(
            'initial_wheel_speeds', self.initial_wheel_speeds, 2))
        object.__setattr__(self, 'initial_estimate',
                           require_finite_vector('initial_estimate', self.initial_estimate, 5))
        object.__setattr__(self, 'duration', require_positive('duration', self.duration))
        object.__setattr__(self, 'rate_hz', require_positive('rate_hz', self.rate_hz))
        object.__setattr__(self, 'max_substep',
                           require_positive('max_substep', self.max_substep))
        if self.observer_method not in OBSERVER_METHODS:
            raise ValueError(f'observer_method must be one of {OBSERVER_METHODS}, '
                             f'got {self.observer_method!r}')
        check_scheme(self.sampling_scheme)
        for name, kind, empty in (('plant_robot', RobotParameters, True),
                                  ('disturbance', PlantDisturbance, False),
                                  ('adaptation', AdaptationSettings, False)):
            value = getattr(self, name)
            if not isinstance(value, kind) and not (empty and value is None):
                raise ValueError(f'{name} must be {kind.__name__}'
                                 f"{' or None' if empty else ''}, got {value!r}")
        for name in ('pose_latency', 'pose_latency_jitter'):
            value = require_finite(name, getattr(self, name))
            if value < 0.0:
                raise ValueError(f'{name} must be >= 0 [s], got {value!r}')
            object.__setattr__(self, name, value)
        for name in ('computation_delay', 'latency_compensation'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'{name} must be true or false, got {getattr(self, name)!r}')
        seed = self.latency_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f'latency_seed must be an integer >= 0, got {seed!r}')
        for name, kind in (('planning', PlanningLimits), ('recovery', RecoverySettings)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f'{name} must be a {kind.__name__}, got '
                                 f'{getattr(self, name)!r}')
        events = tuple(sorted(self.events, key=lambda event: event.time))
        object.__setattr__(self, 'events', events)
        # Building the parts validates the profile and the gains together (|k(t)| < 1, (13)).
        profile = self.make_profile()
        if check_k_bound:
            self.controller_gains.check_k_bound(profile.v_d_max)

    def make_profile(self):
        """Build the reference profile (of a planned reference for ``type: goals``)."""
        if self.profile.get('type') == 'goals':
            return ScheduledProfile(self.make_reference())
        return make_profile(dict(self.profile))

    def make_reference(self):
        """Build the virtual robot (see :func:`make_reference`)."""
        return make_reference(self.profile, self.reference_pose, self.planning,
                              self.controller_gains, self.make_model(), self.recovery)

    def make_model(self):
        """Build the robot model."""
        return RobotModel(self.robot)

    def make_observer(self):
        """Build the observer, checking (13)."""
        return PassiveObserver(self.make_model(), self.observer_gains)

    def make_plant_model(self):
        """Build the simulated robot's model: ``plant_robot``, else ``robot``."""
        return RobotModel(self.robot if self.plant_robot is None else self.plant_robot)

    def with_changes(self, **changes):
        """Return a copy with some fields changed, validated again."""
        return replace(self, **changes)

    def to_dict(self):
        """Return the scenario as plain data, for summary.json."""
        data = {}
        for item in fields(self):
            value = getattr(self, item.name)
            if hasattr(value, '__dataclass_fields__'):
                value = {f.name: getattr(value, f.name) for f in fields(value)}
            elif item.name == 'events':
                value = [{f.name: getattr(e, f.name) for f in fields(e)} for e in value]
            data[item.name] = value
        return data


def make_reference(profile, initial_pose, planning, gains, model, recovery):
    """
    Build the reference of a profile: what ``ofc-sim`` and the reference node both play.

    Parameters
    ----------
    profile : dict
        The profile's mapping, with its ``type`` (nested, as in YAML).
    initial_pose : sequence of float
        Pose of the virtual robot at ``t = 0`` [m, m, rad].
    planning : ofc_robot.planning.PlanningLimits
        Limits of every plan (goals, paths, recoveries).
    gains : ofc_robot.controller.ControllerGains
        The law's gains (a plan's ``k`` bound).
    model : ofc_robot.model.RobotModel
        The robot (a plan's torque check).
    recovery : ofc_robot.planning.RecoverySettings
        Recovery at rest.

    Returns
    -------
    VirtualRobot or ofc_robot.planning.ScheduledReference
        A :class:`ofc_robot.planning.ScheduledReference` for ``type: goals`` (its goals and
        path each applied at its time), or for another profile with recovery enabled (the
        profile is then played until the first recovery); a :class:`VirtualRobot` otherwise.

    """
    if profile.get('type') == 'goals':
        schedule = GoalSchedule.from_profile(profile)
        return schedule.timeline(initial_pose, planning, gains, model, recovery)
    robot = VirtualRobot(make_profile(dict(profile)), initial_pose)
    if not recovery.enabled:
        return robot
    return ScheduledReference(PlannedReference(initial_pose, planning, gains, model, recovery,
                                               base=robot), [])


_NODE_SECTIONS = (SHARED,) + NODES
# What the simulation reads, by section and first part of the name (the schema's entries with
# a scenario field): every other parameter belongs to the nodes only (the nodes declare and
# check them all), and ofc-sim lists it as not used.
USED_PARAMETERS = {section: tuple(dict.fromkeys(entry.name.split('.')[0]
                                                for entry in scenario_entries(section)))
                   for section in _NODE_SECTIONS}
# The plant simulator's own robot.* (the simulated robot, Scenario.plant_robot), over the
# shared robot that the observer and the controller use.
USED_PARAMETERS['plant_simulator'] += ('robot',)


def scenario_from_parameters(document, source='<mapping>'):
    """
    Build a scenario from a ROS 2 parameter document (see the module docstring).

    Parameters
    ----------
    document : dict
        The parsed YAML.
    source : str
        Where it came from, for error messages.

    Returns
    -------
    Scenario
        The scenario.

    """
    return parse_parameters(document, source)[0]


def parse_parameters(document, source='<mapping>', check_k_bound=True):
    """
    Build a scenario from a ROS 2 parameter document, and list what it does not read.

    Parameters
    ----------
    document : dict
        The parsed YAML.
    source : str
        Where it came from, for error messages.
    check_k_bound : bool
        Whether to reject gains that break ``lambda1 v_d_max + lambda2 < 1``.

    Returns
    -------
    tuple
        ``(scenario, unused)``: the :class:`Scenario`, and the sorted dotted names of the
        parameters that only the nodes read (``plant_simulator.torque_limit``, ...).

    """
    if not isinstance(document, dict):
        raise ValueError(f'{source}: expected a mapping of node names, got '
                         f'{type(document).__name__}')
    by_node = {}
    for key in document:
        node = key if key == '/**' else str(key).rsplit('/', 1)[-1]
        if node not in _NODE_SECTIONS or node in by_node:
            raise ValueError(f'{source}: unknown or repeated section {key!r}; allowed: '
                             f'{list(_NODE_SECTIONS)}, optionally as /**/NAME')
        by_node[node] = document[key]
    sections = {}
    for name in _NODE_SECTIONS:
        body = by_node.get(name) or {}
        if not isinstance(body, dict) or set(body) - {'ros__parameters'}:
            raise ValueError(f'{source}: section {name!r} must hold only ros__parameters')
        parameters = body.get('ros__parameters') or {}
        if not isinstance(parameters, dict):
            raise ValueError(f'{source}: {name}.ros__parameters must be a mapping')
        sections[name] = parameters
    try:
        return _scenario_from_sections(sections, check_k_bound), _unused(sections)
    except (ValueError, TypeError) as error:
        raise ValueError(f'{source}: {error}') from None


def scenario_from_node_values(values_by_node, source='the nodes'):
    """
    Build the scenario that running nodes configure, from their parameters read back.

    Parameters
    ----------
    values_by_node : dict
        ``{node name: {dotted parameter name: value}}`` for some of ``plant_simulator``,
        ``observer``, ``controller`` and ``reference``, as the nodes report them.
    source : str
        Where they came from, for error messages.

    Returns
    -------
    Scenario
        The scenario.

    Raises
    ------
    ValueError
        If two nodes hold different values of a shared parameter (``robot.*``, ``rate_hz``,
        ``scenario.*``), or if the values do not make a valid scenario. The plant
        simulator's ``robot.*`` may differ from the observer's and the controller's: it is
        the simulated robot (``Scenario.plant_robot``).

    """
    shared = {}
    document = {}
    others_have_robot = any(name.startswith('robot.') for node, values in values_by_node.items()
                            if node != 'plant_simulator' for name in values)
    for node, values in values_by_node.items():
        own = {}
        values = {name: value for name, value in values.items() if value is not None}
        if node == 'reference' and 'profile.type' in values:
            # The node declares the fields of every profile type; the profile takes its own.
            wanted = ('type',) + PROFILE_FIELDS.get(values['profile.type'], ())
            values = {name: value for name, value in values.items()
                      if not name.startswith('profile.') or name[len('profile.'):] in wanted}
        for name, value in values.items():
            if node == 'plant_simulator' and name.startswith('robot.') and others_have_robot:
                own[name] = value  # the simulated robot may differ from the model
            elif name.split('.')[0] in USED_PARAMETERS['/**']:
                if name in shared and shared[name][1] != value:
                    raise ValueError(f'{source}: {name} is {shared[name][1]!r} in '
                                     f'{shared[name][0]} but {value!r} in {node}')
                shared.setdefault(name, (node, value))
            else:
                own[name] = value
        document[node] = {'ros__parameters': nested_parameters(own)}
    shared_values = {name: value for name, (_, value) in shared.items()}
    document['/**'] = {'ros__parameters': nested_parameters(shared_values)}
    return scenario_from_parameters(document, source)


def nested_parameters(dotted):
    """Turn ``{'robot.r': 0.15}`` into ``{'robot': {'r': 0.15}}``."""
    nested = {}
    for name, value in dotted.items():
        *parents, leaf = name.split('.')
        target = nested
        for parent in parents:
            target = target.setdefault(parent, {})
        target[leaf] = value
    return nested


def _unused(sections):
    """Return the dotted names of the parameters that the simulation does not read."""
    unused = []
    for name, section in sections.items():
        prefix = '' if name == '/**' else f'{name}.'
        unused += [prefix + key for key in dotted_names(section) if key.split('.')[0] not in
                   USED_PARAMETERS[name]]
    return sorted(unused)


def dotted_names(mapping, prefix=''):
    """Return the dotted names of the leaves of a nested mapping (``robot: {r: 1}``: robot.r)."""
    names = []
    for key, value in mapping.items():
        if isinstance(value, dict) and value:
            names += dotted_names(value, f'{prefix}{key}.')
        else:
            names.append(f'{prefix}{key}')
    return names


def _scenario_from_sections(sections, check_k_bound=True):
    """Map the parameter sections onto a :class:`Scenario`, by the schema's entries."""
    shared, plant, observer = sections['/**'], sections['plant_simulator'], sections['observer']
    controller, reference = sections['controller'], sections['reference']
    if 'gains' in observer:
        raise ValueError('observer.gains.* are now the shared observer_gains.* of the /** '
                         'section, which the observer and the controller both read')
    for node in NODES:
        own = sorted(one_value_names() & set(dotted_names(sections[node])))
        if own:
            raise ValueError(f'{node}: {own} must be set in the /** section only: every node '
                             'that reads them runs on one value')
    meta = shared.get('scenario') or {}
    if not isinstance(meta, dict):
        raise ValueError('scenario must be a mapping of name and duration')
    unknown = sorted(set(meta) - {'name', 'duration'})
    if unknown:
        raise ValueError(f'unknown parameter(s) {[f"scenario.{u}" for u in unknown]}; '
                         "allowed: ['duration', 'name']")
    values = {
        'robot': RobotParameters.from_mapping(shared.get('robot')),
        'observer_gains': ObserverGains(**checked_keys(
            ObserverGains, shared.get('observer_gains'), 'observer_gains')),
        'controller_gains': ControllerGains(**checked_keys(
            ControllerGains, controller.get('gains'), 'controller.gains')),
        'events': _events(plant.get('events')),
        'disturbance': PlantDisturbance.from_mapping(plant.get('disturbance')),
        'adaptation': AdaptationSettings.from_mapping(shared.get('adaptation')),
        'planning': PlanningLimits.from_mapping(reference.get('planning')),
        'recovery': RecoverySettings.from_mapping(reference.get('recovery')),
    }
    if plant.get('robot'):
        shared_robot = dict(shared.get('robot') or {})
        plant_robot = RobotParameters.from_mapping(
            {**shared_robot, **checked_keys(RobotParameters, plant['robot'],
                                            'plant_simulator.robot')})
        if plant_robot != values['robot']:
            values['plant_robot'] = plant_robot
    if 'profile' in reference:
        values['profile'] = dict(reference['profile'])
    # The plain fields: one parameter each.
    for section, parameters in sections.items():
        for entry in scenario_entries(section):
            if '.' in entry.scenario or entry.scenario in ('events', 'profile'):
                continue
            *parents, leaf = entry.name.split('.')
            mapping = parameters
            for parent in parents:
                mapping = mapping.get(parent) or {}
            if leaf in mapping:
                values[entry.scenario] = mapping[leaf]
    return Scenario(**values, check_k_bound=check_k_bound)


def _events(spec):
    """Parse ``events: {time: [...], field: [...], value: [...], mode: [...]}``."""
    if not spec:
        return ()
    if not isinstance(spec, dict):
        raise ValueError('plant_simulator.events must be a mapping of equal-length lists '
                         'time, field, value and mode')
    unknown = sorted(set(spec) - set(EVENT_COLUMNS))
    if unknown:
        raise ValueError(f'unknown parameter(s) {[f"plant_simulator.events.{u}" for u in unknown]}'
                         f'; allowed: {sorted(EVENT_COLUMNS)}')
    return events_from_columns(spec)


def events_from_columns(columns):
    """
    Return the events of the parameters ``events.time``, ``.field``, ``.value`` and ``.mode``.

    Parameters
    ----------
    columns : dict
        ``{column: list}`` for some of ``EVENT_COLUMNS``; a missing or empty column is empty,
        except ``mode``, which is then ``set`` for every event.

    Returns
    -------
    tuple of PoseEvent
        The events, sorted by time.

    """
    times = list(columns.get('time') or [])
    fields_, values = (list(columns.get(key) or []) for key in ('field', 'value'))
    modes = list(columns.get('mode') or [EVENT_MODES[0]] * len(times))
    if not len(times) == len(fields_) == len(values) == len(modes):
        raise ValueError('events.time, events.field, events.value and events.mode must have '
                         'the same length')
    return tuple(sorted((PoseEvent(*event) for event in zip(times, fields_, values, modes)),
                        key=lambda event: event.time))


def load_scenario(name_or_path):
    """
    Load a scenario YAML file: a name in config/ (``paper-1`` is ``paper_1.yaml``) or a path.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        ``paper-1``, ``paper-2``, the stem of a file in config/, or a path to a YAML file.

    Returns
    -------
    Scenario
        The scenario.

    """
    return load_parameters(name_or_path)[0]


def load_parameters(name_or_path, check_k_bound=True):
    """Return :func:`parse_parameters` of a scenario file, as :func:`load_scenario` finds it."""
    path, document = load_document(name_or_path)
    return parse_parameters(document, str(path), check_k_bound)


def load_document(name_or_path):
    """Return the path of a scenario file, as :func:`load_scenario` finds it, and its YAML."""
    path = resolve_config(name_or_path)
    try:
        return path, yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: malformed YAML: {error}') from None

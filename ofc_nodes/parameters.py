"""
Node parameters: specs, declaration, the configuration dataclass, live changes.

Parameters follow one pattern: each node declares the entries of the parameter schema
(:mod:`ofc_robot.parameters`) that name it, as :class:`ParameterSpec` entries; they are
declared with a :class:`~rcl_interfaces.msg.ParameterDescriptor` (description with the choices
and the unit, range where one applies), read once into a frozen configuration dataclass, and
every change at run time builds a new configuration first, so that a rejected change changes
nothing.
"""

from dataclasses import dataclass, fields
import sys

from ofc_nodes.rclpy_compat import parameter_overrides
from ofc_nodes.safety import PoseLimits
from ofc_robot.adaptation import AdaptationSettings
from ofc_robot.disturbance import PlantDisturbance
from ofc_robot.model import RobotParameters
from ofc_robot.observer import ObserverGains
from ofc_robot.parameters import default, entries, is_shared_section, NoDefault, SCHEMA
from ofc_robot.scenario import dotted_names
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
import yaml

# Parameters that rclpy declares on every node, or that a robot's launch passes to every node.
SYSTEM_NAMES = frozenset({'use_sim_time', 'start_type_description_service',
                          'robot_description'})
# rclpy's standard QoS overrides (qos_overrides.<topic>.<publisher|subscription>.<policy>).
SYSTEM_PREFIXES = ('qos_overrides.',)
# Integers up to this size are exact in a double.
EXACT_INTEGER = 2 ** 53
DEFAULT_JOINTS = default('joints')
# rclpy's QoS override parameters (ofc_nodes.qos): declared with each publisher and subscription.
QOS_OVERRIDES_PREFIX = 'qos_overrides.'
# The schema's Python types as rclpy's parameter types: (type, array) -> Parameter.Type.
ROS_TYPES = {(float, False): Parameter.Type.DOUBLE, (int, False): Parameter.Type.INTEGER,
             (bool, False): Parameter.Type.BOOL, (str, False): Parameter.Type.STRING,
             (float, True): Parameter.Type.DOUBLE_ARRAY, (str, True): Parameter.Type.STRING_ARRAY}


class ConfigurationError(Exception):
    """A parameter is missing, unknown, of the wrong type or out of range at start-up."""


@dataclass(frozen=True)
class ParameterSpec:
    """
    One declared parameter.

    Attributes
    ----------
    name : str
        Dotted name, e.g. ``robot.r``.
    default : object
        Default value, or a ``rclpy.parameter.Parameter.Type`` for a parameter without default.
    description : str
        What it is.
    unit : str
        SI unit, or ``''``.
    low, high : float or None
        Inclusive range of a scalar number.
    read_only : bool
        Whether it can change after start-up.
    one_value : bool
        Whether only a section that every node reads may set it (see
        :attr:`ofc_robot.parameters.Entry.one_value`).

    """

    name: str
    default: object
    description: str
    unit: str = ''
    low: object = None
    high: object = None
    read_only: bool = False
    one_value: bool = False

    @classmethod
    def from_entry(cls, entry):
        """Return the spec of an entry of the schema (:class:`ofc_robot.parameters.Entry`)."""
        default = entry.default
        if isinstance(default, NoDefault):
            default = ROS_TYPES[(default.kind, default.array)]
        description = entry.description
        if entry.choices:
            description += f"; one of {', '.join(entry.choices)}"
        return cls(entry.name, default, description, entry.unit, entry.low, entry.high,
                   entry.read_only, entry.one_value)

    @property
    def kind(self):
        """Return the ``rclpy.parameter.Parameter.Type`` of this parameter."""
        if isinstance(self.default, Parameter.Type):
            return self.default
        return Parameter.Type.from_parameter_value(self.default)

    @property
    def text(self):
        """Return the description with the unit."""
        return f'{self.description} [{self.unit}]' if self.unit else self.description

    def descriptor(self):
        """Return the ROS descriptor: an IntegerRange for an integer, else a float range."""
        descriptor = ParameterDescriptor(name=self.name, description=self.text,
                                         read_only=self.read_only)
        if self.low is None and self.high is None:
            return descriptor
        if self.kind == Parameter.Type.INTEGER:
            # rclpy checks an integer only against an IntegerRange, never a float one.
            descriptor.integer_range = [IntegerRange(
                from_value=int(-2 ** 63 if self.low is None else self.low),
                to_value=int(2 ** 63 - 1 if self.high is None else self.high), step=1)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(-1e300 if self.low is None else self.low),
                to_value=float(1e300 if self.high is None else self.high), step=0.0)]
        return descriptor

    def coerce(self, value):
        """
        Return ``value`` as this parameter's type: an integer for a double becomes a double.

        ``-p start_time:=1797287416`` and ``rate_hz: 200`` are integers to rcl; they are
        exact doubles, so they are taken as such. Any other mismatch raises ``ValueError``.
        """
        if isinstance(value, Parameter.Type):
            return value
        got = Parameter.Type.from_parameter_value(value)
        expected = self.kind
        if got == expected:
            return value
        if expected == Parameter.Type.DOUBLE and got == Parameter.Type.INTEGER \
                and abs(value) <= EXACT_INTEGER:
            return float(value)
        if expected == Parameter.Type.DOUBLE_ARRAY and got == Parameter.Type.INTEGER_ARRAY \
                and all(abs(v) <= EXACT_INTEGER for v in value):
            return [float(v) for v in value]
        raise ValueError(f'expected {type_name(expected)}, got {type_name(got)} {value!r}')


def type_name(kind):
    """Return a parameter type's name as a user writes it: ``double``, ``string array``."""
    return kind.name.lower().replace('_', ' ')


def is_system_parameter(name):
    """Return whether rclpy or a robot's system gives every node this parameter."""
    return name in SYSTEM_NAMES or name.startswith(SYSTEM_PREFIXES)


def node_specs(node):
    """Return the specs of the parameters that one node declares, in the schema's order."""
    return [ParameterSpec.from_entry(entry) for entry in entries(node)]


def shared_specs():
    """Return the specs of the ``/**`` section's parameters."""
    return [ParameterSpec.from_entry(entry) for entry in SCHEMA if entry.shared]


# Names that a shared `/**` section may set although one node does not use them.
SHARED_NAMES = frozenset(spec.name for spec in shared_specs())


def params_files(args):
    """Return the ``--params-file`` arguments in ``args`` (for error messages)."""
    args = list(sys.argv if args is None else args)
    return [args[i + 1] for i, a in enumerate(args[:-1]) if a == '--params-file']


def command_line_values(args):
    """Return the ``-p NAME:=VALUE`` texts in ``args`` by name (node-specific ones too)."""
    args = list(sys.argv if args is None else args)
    rules = [args[i + 1] for i, a in enumerate(args[:-1]) if a in ('-p', '--param')]
    return {rule.partition(':=')[0].rsplit(':', 1)[-1]: rule for rule in rules}


def source_of(name, args):
    """Return where a parameter's value can have come from, for an error message."""
    sources = []
    rule = command_line_values(args).get(name)
    if rule is not None:
        sources.append(f'the command line (-p {rule})')
    files = params_files(args)
    if files:
        sources.append(f'parameter file(s) {", ".join(files)}')
    return ' or '.join(sources) or 'the default'


def node_own_settings(names, args):
    """
    Return where one node's own settings set any of ``names``.

    Parameters
    ----------
    names : set of str
        Dotted parameter names.
    args : list of str or None
        The node's command line (``None``: ``sys.argv``).

    Returns
    -------
    list of str
        Each ``-p`` given to this node, and each section of a parameter file that applies to
        it alone (any section but ``/**`` or ``/NAMESPACE/*``), that sets one of ``names``.

    """
    found = [f'-p {rule}' for name, rule in command_line_values(args).items() if name in names]
    for path in params_files(args):
        try:
            with open(path) as stream:
                document = yaml.safe_load(stream)
        except (OSError, yaml.YAMLError):
            continue  # rcl has read the file already, or refused it
        for section, body in (document if isinstance(document, dict) else {}).items():
            parameters = body.get('ros__parameters') if isinstance(body, dict) else None
            if is_shared_section(section) or not isinstance(parameters, dict):
                continue
            found += [f'{name} in section {section!r} of {path}'
                      for name in sorted(names & set(dotted_names(parameters)))]
    return found


def read_values(node, specs):
    """Return the current values of declared parameters; unset, an array is ``[]``, else None."""
    values = {}
    for spec in specs:
        try:
            values[spec.name] = node.get_parameter(spec.name).value
        except ParameterUninitializedException:
            # Declared by type only and not set.
            values[spec.name] = [] if spec.kind.name.endswith('ARRAY') else None
    return values


def declare(node, specs, args=None, check_unknown=True):
    """
    Declare parameters and return their values by name.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    specs : list of ParameterSpec
        What to declare; those that the node has declared already keep their value (a
        lifecycle node configured again).
    args : list of str, optional
        The node's command line, to name the parameter file in errors.
    check_unknown : bool
        Whether a parameter given to the node and not in ``specs`` is an error (false while
        only part of the node's parameters is declared).

    Returns
    -------
    dict
        Values by name; declared by type only and not set, an array is ``[]``, else ``None``.

    Raises
    ------
    ConfigurationError
        If a value has the wrong type or is out of range, if a parameter file sets a
        parameter that this node does not know, or if a ``one_value`` parameter is set for
        this node alone.

    """
    overrides = parameter_overrides(node)
    own = node_own_settings({spec.name for spec in specs if spec.one_value}, args)
    if own:
        raise ConfigurationError(f'node {node.get_name()!r}: {"; ".join(own)}: these parameters '
                                 'can be set only in the /** section of a parameter file, which '
                                 'every node reads, so that every node runs on one value')
    for spec in specs:
        if node.has_parameter(spec.name):
            continue
        value = overrides.get(spec.name, spec.default)
        try:
            # The override is applied here, after the type check, not by rclpy.
            node.declare_parameter(spec.name, spec.coerce(value), spec.descriptor(),
                                   ignore_override=True)
        except Exception as error:  # noqa: B902 rclpy raises several unrelated types here
            raise ConfigurationError(f'parameter {spec.name!r} = {value!r} from '
                                     f'{source_of(spec.name, args)}: {error}') from None
    names = {spec.name for spec in specs}
    unknown = sorted(name for name in overrides if name not in names | SHARED_NAMES
                     and not is_system_parameter(name))
    if unknown and check_unknown:
        where = ', '.join(params_files(args)) or 'the command line'
        raise ConfigurationError(f'unknown parameter(s) {unknown} for node '
                                 f'{node.get_name()!r} in {where}')
    return read_values(node, specs)


def configure(node, specs, build, apply, args=None, watch=True):
    """
    Declare a node's parameters, build its configuration, and validate later changes.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    specs : list of ParameterSpec
        Its parameters.
    build : callable
        ``build(values) -> config``; raises ``ValueError`` naming the bad parameter.
    apply : callable
        ``apply(config)`` for an accepted change at run time.
    args : list of str, optional
        The node's command line, to name the parameter file in errors.
    watch : bool
        Whether to validate later changes (once per node: a lifecycle node configured again
        watches already).

    Returns
    -------
    object
        The configuration.

    Raises
    ------
    ConfigurationError
        If a parameter is bad at start-up.

    """
    try:
        config = build(declare(node, specs, args))
    except ValueError as error:
        raise ConfigurationError(str(error)) from None
    if watch:
        on_parameter_change(node, specs, build, apply)
    return config


def on_parameter_change(node, specs, build, apply):
    """
    Validate every run-time change by building a new configuration first.

    An integer for a double parameter is taken as that double, as at start-up; rclpy then
    checks the type and the range, and this callback the whole configuration.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    specs : list of ParameterSpec
        Its parameters.
    build : callable
        ``build(values) -> config``; raises ``ValueError`` with the reason to reject.
    apply : callable
        ``apply(config)``, called with the new configuration once it is accepted.

    """
    by_name = {spec.name: spec for spec in specs}

    def coerce(parameters):
        coerced = []
        for parameter in parameters:
            spec = by_name.get(parameter.name)
            try:
                value = spec.coerce(parameter.value) if spec else parameter.value
            except (ValueError, TypeError):
                value = parameter.value  # rclpy rejects it, with its reason
            coerced.append(parameter if value is parameter.value else
                           Parameter(parameter.name, value=value))
        return coerced

    def callback(parameters):
        mine = [parameter for parameter in parameters if parameter.name in by_name]
        if not mine:
            # Not a configuration change: rclpy's own (use_sim_time) or a parameter declared
            # later, such as the qos_overrides.* of a subscription being created.
            return SetParametersResult(successful=True)
        values = read_values(node, specs)
        for parameter in mine:
            values[parameter.name] = parameter.value
        try:
            config = build(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        apply(config)
        return SetParametersResult(successful=True)

    node.add_pre_set_parameters_callback(coerce)
    node.add_on_set_parameters_callback(callback)


def robot_parameters(values):
    """Build :class:`RobotParameters` from declared values."""
    return RobotParameters(**{item.name: values[f'robot.{item.name}']
                              for item in fields(RobotParameters)})


def observer_gains(values):
    """Build the :class:`ObserverGains` of ``observer_gains.*`` (observer and controller)."""
    return ObserverGains(**{item.name: values[f'observer_gains.{item.name}']
                            for item in fields(ObserverGains)})


def adaptation_settings(values):
    """Build the :class:`AdaptationSettings` of ``adaptation.*`` (observer and controller)."""
    return AdaptationSettings(**{item.name: values[f'adaptation.{item.name}']
                                 for item in fields(AdaptationSettings)})


def plant_disturbance(values):
    """Build the plant's :class:`PlantDisturbance` of ``disturbance.*`` (None: none acts)."""
    return PlantDisturbance.from_mapping({item.name: values[f'disturbance.{item.name}']
                                          for item in fields(PlantDisturbance)}).acting


def require_choice(name, value, choices):
    """Return ``value`` if it is one of ``choices``, else raise ``ValueError`` naming it."""
    if value not in choices:
        raise ValueError(f'{name} must be one of {list(choices)}, got {value!r}')
    return value


def pose_limits(values):
    """Build the pose guard's limits from the declared values of the pose checks."""
    return PoseLimits(max_jump=values['max_pose_jump'],
                      confirmations=int(values['jump_confirmations']),
                      max_future=values['max_future_stamp'],
                      max_yaw_rate=values['max_yaw_rate'])


def joint_order(values):
    """
    Return the joints in the order of the torque array, and where each wheel's torque is.

    Parameters
    ----------
    values : dict
        Declared values of ``joints``, ``right_wheel_joint`` and ``left_wheel_joint``.

    Returns
    -------
    tuple
        ``(joints, sides, torque_order)``: ``joints`` as declared, ``sides`` the right and left
        joint names, ``torque_order[i]`` the wheel (0 right, 1 left) of ``joints[i]``.

    Raises
    ------
    ValueError
        If ``joints`` does not list the two wheel joints once each.

    """
    joints = tuple(values['joints'])
    sides = (values['right_wheel_joint'], values['left_wheel_joint'])
    if sorted(joints) != sorted(sides) or len(set(joints)) != 2:
        raise ValueError(f'joints {list(joints)} must list right_wheel_joint and '
                         f'left_wheel_joint {list(sides)} once each')
    return joints, sides, tuple(sides.index(joint) for joint in joints)

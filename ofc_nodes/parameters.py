"""
Node parameters: specs, declaration, the configuration dataclass, live changes.

Parameters follow one pattern: each node lists :class:`ParameterSpec` entries; they are
declared with a :class:`~rcl_interfaces.msg.ParameterDescriptor` (description with the unit,
range where one applies), read once into a frozen configuration dataclass, and every change at
run time builds a new configuration first, so that a rejected change changes nothing.
"""

from dataclasses import dataclass
import sys

from ofc_nodes.rclpy_compat import parameter_overrides
from ofc_nodes.safety import PoseLimits
from ofc_robot.adaptation import ADAPTATION_METHODS, AdaptationSettings
from ofc_robot.conditions import DEFAULT_TORQUE_LIMIT
from ofc_robot.disturbance import PlantDisturbance
from ofc_robot.model import RobotParameters
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

CLOCK_MODES = ('lockstep', 'realtime')
# Parameters that rclpy declares on every node, or that a robot's launch passes to every node.
SYSTEM_NAMES = frozenset({'use_sim_time', 'start_type_description_service',
                          'robot_description'})
# rclpy's standard QoS overrides (qos_overrides.<topic>.<publisher|subscription>.<policy>).
SYSTEM_PREFIXES = ('qos_overrides.',)
# Integers up to this size are exact in a double.
EXACT_INTEGER = 2 ** 53
EXECUTORS = ('single', 'events')
DEFAULT_JOINTS = ['right_wheel_joint', 'left_wheel_joint']
# rclpy's QoS override parameters (ofc_nodes.qos): declared with each publisher and subscription.
QOS_OVERRIDES_PREFIX = 'qos_overrides.'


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
        Default value, or a ``rclpy.parameter.Parameter.Type`` for an array without default.
    description : str
        What it is.
    unit : str
        SI unit, or ``''``.
    low, high : float or None
        Inclusive range of a scalar number.
    read_only : bool
        Whether it can change after start-up.

    """

    name: str
    default: object
    description: str
    unit: str = ''
    low: object = None
    high: object = None
    read_only: bool = False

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


def robot_specs():
    """Return the specs of the robot parameters (1), shared by plant, observer and controller."""
    units = {'r': ('wheel radius', 'm'), 'b': ('half the wheel separation', 'm'),
             'a': ('axle midpoint to centre of mass, forward', 'm'),
             'm_c': ('body mass', 'kg'), 'm_w': ('mass of one wheel with its motor', 'kg'),
             'I_c': ('body inertia about the vertical axis', 'kg m^2'),
             'I_w': ('wheel inertia about its axle', 'kg m^2'),
             'I_m': ('wheel inertia about a diameter', 'kg m^2'),
             'd11': ('damping of the right wheel', 'N m s'),
             'd22': ('damping of the left wheel', 'N m s')}
    defaults = RobotParameters()
    return [ParameterSpec(f'robot.{name}', float(getattr(defaults, name)), text, unit,
                          low=None if name == 'a' else 0.0, high=1e6)
            for name, (text, unit) in units.items()]


def shared_specs():
    """Return the specs that every node declares: frames, clock mode, rate, scenario."""
    return [
        ParameterSpec('odom_frame', 'odom', 'fixed frame of poses (REP 105)', read_only=True),
        ParameterSpec('base_frame', 'base_link', 'robot body frame (REP 105)', read_only=True),
        ParameterSpec('clock_mode', 'realtime', f'one of {CLOCK_MODES}', read_only=True),
        ParameterSpec('rate_hz', 100.0, 'control rate', 'Hz', 0.1, 10000.0, read_only=True),
        ParameterSpec('scenario.name', 'custom', 'scenario name, for logs', read_only=True),
        ParameterSpec('scenario.duration', 60.0, 'scenario length (the plant stops there in '
                      'lockstep; 0 runs forever)', 's', 0.0, 1e9, read_only=True),
        ParameterSpec('executor', 'events', f"executor, one of {EXECUTORS}: rclpy's "
                      'experimental EventsExecutor driven by spin_once (about three times '
                      'faster, bench/ring.py), or the SingleThreadedExecutor', read_only=True),
        ParameterSpec('discovery.timeout', 20.0, 'longest wait for the expected subscribers '
                      'before the first message', 's', 0.0, 600.0, read_only=True),
        ParameterSpec('input_timeout', 3.0, 'an input with no message for this long, since '
                      'start or since its last one, is an ERROR on /diagnostics and in the '
                      'log, naming its topic and QoS (0: never)', 's', 0.0, 3600.0),
    ]


# Names that a shared `/**` section may set although one node does not use them.
SHARED_NAMES = frozenset(s.name for s in robot_specs() + shared_specs())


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


def read_values(node, names):
    """Return the current values of declared parameters; an unset array is ``[]``."""
    values = {}
    for name in names:
        try:
            values[name] = node.get_parameter(name).value
        except ParameterUninitializedException:
            values[name] = []  # an array declared by type only and not set
    return values


def declare(node, specs, args=None):
    """
    Declare parameters and return their values by name.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    specs : list of ParameterSpec
        What to declare.
    args : list of str, optional
        The node's command line, to name the parameter file in errors.

    Returns
    -------
    dict
        Values by name; an array declared by type only and not set is ``[]``.

    Raises
    ------
    ConfigurationError
        If a value has the wrong type or is out of range, or if a parameter file sets a
        parameter that this node does not know.

    """
    overrides = parameter_overrides(node)
    for spec in specs:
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
    if unknown:
        where = ', '.join(params_files(args)) or 'the command line'
        raise ConfigurationError(f'unknown parameter(s) {unknown} for node '
                                 f'{node.get_name()!r} in {where}')
    return read_values(node, [spec.name for spec in specs])


def configure(node, specs, build, apply, args=None):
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
        values = read_values(node, list(by_name))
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
    return RobotParameters(**{spec.name.split('.', 1)[1]: values[spec.name]
                              for spec in robot_specs()})


def require_choice(name, value, choices):
    """Return ``value`` if it is one of ``choices``, else raise ``ValueError`` naming it."""
    if value not in choices:
        raise ValueError(f'{name} must be one of {list(choices)}, got {value!r}')
    return value


def guard_specs():
    """Return the parameters of the pose checks (observer and controller)."""
    return [
        ParameterSpec('max_pose_jump', PoseLimits.max_jump, 'largest believable change of '
                      'position between two poses; larger jumps are rejected until '
                      'confirmations poses agree (0: no check)', 'm', 0.0, 1e6),
        ParameterSpec('jump_confirmations', PoseLimits.confirmations, 'poses that must agree '
                      'before a jump, or older poses before a future-stamped outlier is '
                      'replaced, are believed', low=0, high=1000),
        ParameterSpec('max_future_stamp', PoseLimits.max_future, 'largest lead of a stamp '
                      'over the node clock; poses further in the future are rejected (0: no '
                      'check)', 's', 0.0, 1e6),
        # Default: the paper's robot at the default 200 N m limit turns at most at about
        # 4 rad/s (wheel speeds up to torque_limit / d = 20 rad/s, yaw rate r (w1 - w2) / 2b),
        # and the scenarios in config/ at 1.37 rad/s (docs/reliability.md); 10 rad/s leaves a
        # margin for yaw noise and still rejects a glitch of more than 0.05 rad in one 5 ms
        # period.
        ParameterSpec('max_yaw_rate', PoseLimits.max_yaw_rate, 'largest believable yaw rate '
                      'between two poses (wrapped change of yaw over the time between their '
                      'stamps; set it above the fastest turn of the robot); faster changes '
                      'are rejected until jump_confirmations poses agree (0: no check)',
                      'rad/s', 0.0, 1e6),
    ]


def pose_limits(values):
    """Build the pose guard's limits from the declared values of :func:`guard_specs`."""
    return PoseLimits(max_jump=values['max_pose_jump'],
                      confirmations=int(values['jump_confirmations']),
                      max_future=values['max_future_stamp'],
                      max_yaw_rate=values['max_yaw_rate'])


def joint_specs(with_order=True):
    """Return the wheel joint names, and the order of the torque array if ``with_order``."""
    order = [ParameterSpec('joints', list(DEFAULT_JOINTS), 'joint names in the order of the '
                           'torque array', read_only=True)] if with_order else []
    return order + [
        ParameterSpec('right_wheel_joint', DEFAULT_JOINTS[0], 'name of the right wheel joint',
                      read_only=True),
        ParameterSpec('left_wheel_joint', DEFAULT_JOINTS[1], 'name of the left wheel joint',
                      read_only=True)]


def torque_limit_spec():
    """Return the parameter of the per-wheel torque limit (controller, observer, plant)."""
    return ParameterSpec('torque_limit', DEFAULT_TORQUE_LIMIT, 'per-wheel torque limit: every '
                         'torque sent (controller), integrated (observer) or applied (plant) '
                         'is clipped to it', 'N m', 1e-6, 1e6)


def adaptation_specs():
    """Return the parameters of the adaptation extension (observer and controller, equal)."""
    defaults = AdaptationSettings()
    return [
        ParameterSpec('adaptation.method', defaults.method, 'adaptation extension of the '
                      f'observer and the law, one of {list(ADAPTATION_METHODS)}; off: the '
                      "paper's law (docs/derivations.md, section 15); the observer and the "
                      'controller must run the same', read_only=True),
        ParameterSpec('adaptation.damping_rate', defaults.damping_rate, 'adaptation gain of '
                      'd11 and d22', 'N m s^2 kg/rad', 0.0, 1e9, read_only=True),
        ParameterSpec('adaptation.bias_rate', defaults.bias_rate, 'adaptation gain of the '
                      'torque biases', 'N m kg/s', 0.0, 1e9, read_only=True),
        ParameterSpec('adaptation.innovation_scale', defaults.innovation_scale, 'innovation '
                      'above which the estimates adapt no faster', 'm', 1e-9, 1e6,
                      read_only=True),
        ParameterSpec('adaptation.damping_min', defaults.damping_min, 'lower bound of d11_hat '
                      'and d22_hat, > 0', 'N m s', 1e-9, 1e6, read_only=True),
        ParameterSpec('adaptation.damping_max', defaults.damping_max, 'upper bound of d11_hat '
                      'and d22_hat', 'N m s', 1e-9, 1e6, read_only=True),
        ParameterSpec('adaptation.bias_max', defaults.bias_max, 'bound of |bias_hat| per '
                      'wheel', 'N m', 0.0, 1e6, read_only=True),
        ParameterSpec('adaptation.start_delay', defaults.start_delay, 'time from the first '
                      "pose before the estimates move (the observer's own transient)", 's',
                      0.0, 1e6, read_only=True),
    ]


def adaptation_settings(values):
    """Build :class:`AdaptationSettings` from declared values; ``ValueError`` names the key."""
    return AdaptationSettings(**{spec.name.split('.', 1)[1]: values[spec.name]
                                 for spec in adaptation_specs()})


def disturbance_specs():
    """Return the plant simulator's disturbance parameters (none by default)."""
    defaults = PlantDisturbance()
    return [
        ParameterSpec('disturbance.slope_angle', defaults.slope_angle, 'tilt of the ground',
                      'rad', 0.0, 1.5),
        ParameterSpec('disturbance.slope_direction', defaults.slope_direction, 'odom-frame '
                      'direction in which the ground rises', 'rad', -1e3, 1e3),
        ParameterSpec('disturbance.coulomb_torque', list(defaults.coulomb_torque), 'Coulomb '
                      'friction torque of the right and left wheel, >= 0', 'N m'),
        ParameterSpec('disturbance.coulomb_speed', defaults.coulomb_speed, 'wheel speed over '
                      "which the friction's smooth sign goes from -1 to 1", 'rad/s', 1e-6, 1e3),
        ParameterSpec('disturbance.bias_torque', list(defaults.bias_torque), 'constant torque '
                      'on the right and left wheel', 'N m'),
    ]


def plant_disturbance(values):
    """Build the plant's :class:`PlantDisturbance` (None when it does not act)."""
    return PlantDisturbance.from_mapping({spec.name.split('.', 1)[1]: values[spec.name]
                                          for spec in disturbance_specs()})

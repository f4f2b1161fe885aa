"""
What the four nodes share: parameters, message conversions, QoS and the main loop.

Parameters follow one pattern: each node lists :class:`ParameterSpec` entries; they are
declared with a :class:`~rcl_interfaces.msg.ParameterDescriptor` (description with the unit,
range where one applies), read once into a frozen configuration dataclass, and every change at
run time builds a new configuration first, so that a rejected change changes nothing.
"""

from collections import Counter
from dataclasses import dataclass
import gc
import math
import sys
import time
import traceback

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ofc_nodes.wire import WireError
from ofc_robot.model import RobotParameters
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# What rcl raises when a publish fails, for example when a KEEP_ALL writer is full.
RCLError = rclpy_implementation.RCLError

# Reliable and volatile. In lockstep, KEEP_ALL: a writer holds every sample until each reader
# has it, so a slow subscriber (such as the recorder of ofc-loop) slows the loop down instead
# of losing messages (with KEEP_LAST the writer overwrote what the reader had not taken yet).
# When a reader falls a whole resource limit behind, a publish blocks and may fail:
# StreamPublisher then tries again. In real time, shallow, so that a late subscriber gets
# fresh messages instead of a queue of stale ones.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
REALTIME_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)

# The reference is latched so that a controller that starts late still gets it, and several
# previews deep so that a slow reader (the recorder) gets every one instead of the newest.
# In lockstep a preview covers tens of steps, so 1000 previews outlast the streams' own
# backlog (a KEEP_ALL writer blocks at 5000 samples by default): the recorder loses none.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
LOCKSTEP_LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                  reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The emergency stop is latched too: a node that starts while it is pressed sees it.
STOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def stream_qos(clock_mode):
    """Return the QoS of the pose, estimate and torque streams for a clock mode."""
    return STREAM_QOS if clock_mode == 'lockstep' else REALTIME_QOS


def latched_qos(clock_mode):
    """Return the QoS of the reference previews for a clock mode."""
    return LOCKSTEP_LATCHED_QOS if clock_mode == 'lockstep' else LATCHED_QOS


class StreamPublisher:
    """
    A publisher that waits for a reader which is a whole writer history behind.

    A KEEP_ALL writer keeps each sample until every reliable reader has acknowledged it. When
    it holds as many as its resource limits allow, ``publish`` blocks for the reliability's
    ``max_blocking_time`` and then fails. Trying again (for at most `patience` seconds) turns
    that failure into back-pressure: the loop waits for its slowest reader and loses nothing.
    A KEEP_LAST writer never blocks, so in real time this is a plain publisher.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that publishes.
    message_type : type
        The message class.
    topic : str
        Topic name.
    qos : rclpy.qos.QoSProfile
        Its QoS.
    patience : float
        How long a single message may wait for the readers [s].

    """

    def __init__(self, node, message_type, topic, qos, patience=30.0):
        self.node = node
        self.publisher = node.create_publisher(message_type, topic, qos)
        self.get_subscription_count = self.publisher.get_subscription_count
        self.topic_name = self.publisher.topic_name
        self.patience = patience
        self.waits = 0

    def publish(self, message):
        """Publish a message (or its serialized bytes), waiting for slow readers."""
        try:
            self.publisher.publish(message)
        except RCLError:
            self._publish_after_waiting(message)

    def _publish_after_waiting(self, message):
        give_up = time.monotonic() + self.patience
        while time.monotonic() < give_up and self.node.context.ok():
            self.waits += 1
            self.node.get_logger().warn(
                f'{self.topic_name}: a subscriber is a whole history behind; '
                f'waiting for it ({self.waits} waits so far)', throttle_duration_sec=5.0)
            try:
                self.publisher.publish(message)
                return
            except RCLError:
                pass
        raise RuntimeError(f'{self.topic_name}: no subscriber took a message for '
                           f'{self.patience:g} s (or the node shut down); this one is lost')


CLOCK_MODES = ('lockstep', 'realtime')
SPINS_PER_OK_CHECK = 20
EXECUTORS = ('single', 'events')
DEFAULT_JOINTS = ['right_wheel_joint', 'left_wheel_joint']

# Topics, all relative so that a namespace isolates a robot.
POSE_TOPIC = 'pose'
# Where the plant publishes when a fault injector sits between it and the other nodes.
RAW_POSE_TOPIC = 'pose_raw'
GROUND_TRUTH_TOPIC = 'ground_truth/odom'
TORQUE_COMMAND_TOPIC = 'effort_controller/commands'
TORQUE_STAMPED_TOPIC = 'wheel_torque'
ESTIMATE_TOPIC = 'state_estimate'
OBSERVER_STATE_TOPIC = 'observer_state'
REFERENCE_TOPIC = 'reference_trajectory'
EMERGENCY_STOP_TOPIC = 'emergency_stop'

OBSERVER_STATE_LABELS = ('x_hat', 'y_hat', 'phi_hat', 'X_hat_1', 'X_hat_2', 'omega_hat_1',
                         'omega_hat_2', 'stamp_sec', 'stamp_nanosec')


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

    def descriptor(self):
        """Return the ROS descriptor of this parameter."""
        text = f'{self.description} [{self.unit}]' if self.unit else self.description
        descriptor = ParameterDescriptor(name=self.name, description=text,
                                         read_only=self.read_only)
        if self.low is not None or self.high is not None:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(-1e300 if self.low is None else self.low),
                to_value=float(1e300 if self.high is None else self.high), step=0.0)]
        return descriptor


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
        ParameterSpec('clock_mode', 'lockstep', f'one of {CLOCK_MODES}', read_only=True),
        ParameterSpec('rate_hz', 100.0, 'control rate', 'Hz', 0.1, 10000.0, read_only=True),
        ParameterSpec('scenario.name', 'custom', 'scenario name, for logs', read_only=True),
        ParameterSpec('scenario.duration', 60.0, 'scenario length (the plant stops there in '
                      'lockstep; 0 runs forever)', 's', 0.0, 1e9, read_only=True),
        ParameterSpec('executor', 'events', f"executor, one of {EXECUTORS}: rclpy's "
                      'experimental EventsExecutor driven by spin_once (about three times '
                      'faster, bench/ring.py), or the SingleThreadedExecutor', read_only=True),
        ParameterSpec('discovery.timeout', 20.0, 'longest wait for the expected subscribers '
                      'before the first message', 's', 0.0, 600.0, read_only=True),
    ]


# Names that a shared `/**` section may set although one node does not use them.
SHARED_NAMES = frozenset(s.name for s in robot_specs() + shared_specs()) | {'use_sim_time'}


def params_files(args):
    """Return the ``--params-file`` arguments in ``args`` (for error messages)."""
    args = list(sys.argv if args is None else args)
    return [args[i + 1] for i, a in enumerate(args[:-1]) if a == '--params-file']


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
    where = ', '.join(params_files(args)) or 'the command line'
    values = {}
    for spec in specs:
        try:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
            try:
                values[spec.name] = node.get_parameter(spec.name).value
            except ParameterUninitializedException:
                values[spec.name] = []  # an array declared by type only and not set
        except Exception as error:  # noqa: B902 rclpy raises several unrelated types here
            raise ConfigurationError(f'parameter {spec.name!r} from {where}: {error}') from None
    declared = set(values) | SHARED_NAMES
    unknown = sorted(set(node._parameter_overrides) - declared)
    if unknown:
        raise ConfigurationError(f'unknown parameter(s) {unknown} for node '
                                 f'{node.get_name()!r} in {where}')
    return values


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
    on_parameter_change(node, build, apply)
    return config


def on_parameter_change(node, build, apply):
    """
    Validate every run-time change by building a new configuration first.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    build : callable
        ``build(values) -> config``; raises ``ValueError`` with the reason to reject.
    apply : callable
        ``apply(config)``, called with the new configuration once it is accepted.

    """
    def callback(parameters):
        values = {name: p.value for name, p in node._parameters.items()}
        for parameter in parameters:
            values[parameter.name] = parameter.value
        try:
            config = build(values)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        apply(config)
        return SetParametersResult(successful=True)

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


def yaw_to_quaternion(yaw):
    """
    Return the quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` about z.

    Parameters
    ----------
    yaw : float
        Yaw [rad], any branch.

    Returns
    -------
    tuple of float
        The unit quaternion.

    """
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def quaternion_to_yaw(q):
    """
    Return the yaw in ``(-pi, pi]`` of an orientation quaternion.

    Parameters
    ----------
    q : geometry_msgs.msg.Quaternion
        Orientation; need not be normalised.

    Returns
    -------
    float
        Yaw [rad].

    Raises
    ------
    ValueError
        If the quaternion is not finite or has (nearly) zero norm.

    """
    return yaw_of_quaternion(q.x, q.y, q.z, q.w)


def yaw_of_quaternion(x, y, z, w):
    """Return the yaw [rad] in ``(-pi, pi]`` of the quaternion (x, y, z, w), as above."""
    norm_sq = x * x + y * y + z * z + w * w
    if not math.isfinite(norm_sq) or norm_sq < 1e-12:
        raise ValueError(f'orientation quaternion ({x}, {y}, {z}, {w}) is not a rotation')
    return math.atan2(2.0 * (w * z + x * y), norm_sq - 2.0 * (y * y + z * z))


def accept_pose(pose, guard, diagnostics, clock_ns, check=True):
    """
    Check a decoded pose, counting a rejection on ``/diagnostics``.

    Parameters
    ----------
    pose : ofc_nodes.wire.Pose
        The pose, as :func:`ofc_nodes.wire.decode_pose` returns it.
    guard : ofc_nodes.safety.PoseGuard
        The checks for finite values, stamps and jumps.
    diagnostics : NodeDiagnostics
        Where a rejection is counted.
    clock_ns : callable
        Returns the node's clock [ns] (read only when a stamp may be in the future).
    check : bool
        Whether to run the guard (not for a repeat of the newest pose).

    Returns
    -------
    tuple of float or None
        ``(x, y, yaw)`` with the wrapped yaw, or ``None`` if the pose was rejected.

    """
    try:
        yaw = yaw_of_quaternion(pose.qx, pose.qy, pose.qz, pose.qw)
    except ValueError as error:
        diagnostics.reject(str(error))
        return None
    if check:
        reason = guard.check(pose.stamp_ns, pose.x, pose.y, yaw, clock_ns)
        if reason is not None:
            diagnostics.reject(reason)
            return None
    return pose.x, pose.y, yaw


def decode_or_reject(decode, data, diagnostics):
    """
    Decode a raw message with one of :mod:`ofc_nodes.wire`'s decoders.

    Returns
    -------
    tuple or None
        The decoded message, or ``None`` (the reason counted on ``/diagnostics``).

    """
    try:
        return decode(data)
    except WireError as error:
        diagnostics.reject(str(error))
        return None


def stamp_to_ns(stamp):
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(nanoseconds):
    """Return integer nanoseconds as a ``builtin_interfaces/Time``."""
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def all_finite(values):
    """Return whether every value is a finite number."""
    return all(map(math.isfinite, values))


def spin_node(node_class, args=None):
    """
    Create a node and spin it until shutdown, as in the ros2/examples jazzy nodes.

    Parameters
    ----------
    node_class : type
        The node class; called with ``args``.
    args : list of str, optional
        Command line arguments.

    Returns
    -------
    int
        The exit code: 0, or 2 for a configuration error.

    """
    try:
        rclpy.init(args=args)
    except Exception as error:  # noqa: B902 rcl reports a malformed parameter file so
        print(f'[{node_class.__name__}] configuration error: cannot read the arguments or '
              f'parameter file(s) {params_files(args)}: {error}', file=sys.stderr)
        return 2
    try:
        node = node_class(args=args)
    except ConfigurationError as error:
        print(f'[{node_class.__name__}] configuration error: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    kind = node.get_parameter('executor').value if node.has_parameter('executor') else 'single'
    return spin_nodes([node], kind)


def spin_nodes(nodes, kind):
    """
    Spin nodes in one executor until shutdown, then destroy them.

    Parameters
    ----------
    nodes : list of rclpy.node.Node
        The nodes.
    kind : str
        ``single`` (``SingleThreadedExecutor``) or ``events`` (``EventsExecutor``).

    Returns
    -------
    int
        The exit code, 0.

    """
    try:
        if kind == 'events':
            from rclpy.experimental import EventsExecutor

            # EventsExecutor.spin() never returns on shutdown; spin_once() does.
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        # What start-up allocated (rclpy, numpy, sympy, the nodes) lives as long as the
        # process: out of the collector's sight, a full collection no longer walks it.
        gc.freeze()
        while rclpy.ok():
            try:
                # rclpy.ok() costs 3 us, a tenth of a callback; after a shutdown spin_once
                # raises at once, so checking once every SPINS_PER_OK_CHECK delays nothing.
                for _ in range(SPINS_PER_OK_CHECK):
                    executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception:  # noqa: B902 one bad callback must not stop the robot's loop
                if not rclpy.ok():
                    break  # a callback that raced the shutdown
                nodes[0].get_logger().error(f'callback failed, spinning on:\n'
                                            f'{traceback.format_exc()}')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


class PeerGate:
    """
    Hold back a node's first messages until its publishers have their subscribers, bounded.

    DDS drops what is published before a subscriber is discovered; in lockstep a lost message
    stalls the loop, so each node waits (at most ``timeout``) for the peers it expects.

    Parameters
    ----------
    node : rclpy.node.Node
        The node, for its logger.
    expected : list of tuple
        ``(publisher, count)`` pairs.
    timeout : float
        Longest wait [s] (steady clock), after which the gate opens with a warning.

    """

    def __init__(self, node, expected, timeout):
        self.node = node
        self.expected = [(p, n) for p, n in expected if n > 0]
        self.deadline = Clock(clock_type=ClockType.STEADY_TIME).now().nanoseconds + int(
            timeout * 1e9)
        self.open = not self.expected

    def ready(self):
        """Return whether the node may publish; once open, the gate stays open."""
        if self.open:
            return True
        missing = [(p.topic_name, p.get_subscription_count(), n) for p, n in self.expected
                   if p.get_subscription_count() < n]
        if not missing:
            self.open = True
            return True
        if Clock(clock_type=ClockType.STEADY_TIME).now().nanoseconds > self.deadline:
            self.node.get_logger().warn(f'starting without all subscribers: {missing} '
                                        '(topic, matched, expected)')
            self.open = True
        return self.open


class NodeDiagnostics:
    """
    Publish a node's health on ``/diagnostics``: input rates and ages, rejections, state.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    inputs : sequence of str
        Names of the inputs whose rate and age are reported.
    period : float
        Publication period [s] (steady clock).

    """

    def __init__(self, node, inputs, period=1.0):
        self.node = node
        self.publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.counts = dict.fromkeys(inputs, 0)
        self.reported = dict(self.counts)
        self.last_arrival = dict.fromkeys(inputs)
        self.rejected = Counter()
        self.values = {}
        self.state = ('starting', DiagnosticStatus.OK)
        self.period = period
        node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def arrived(self, name):
        """Note that an input arrived."""
        self.counts[name] += 1
        self.last_arrival[name] = time.monotonic()

    def age(self, name):
        """Return the seconds since an input last arrived, or infinity if it never did."""
        last = self.last_arrival[name]
        return math.inf if last is None else time.monotonic() - last

    def reject(self, reason):
        """Count a rejected message, and log it (throttled)."""
        self.rejected[reason] += 1
        self.node.get_logger().warn(f'rejected: {reason} ({self.rejected[reason]} so far)',
                                    throttle_duration_sec=1.0)

    def set_state(self, text, level=DiagnosticStatus.OK):
        """Set the state line (for example the watchdog's) and its level."""
        if (text, level) != self.state:
            # rclpy wants one severity per logging call site, hence two calls.
            if level == DiagnosticStatus.OK:
                self.node.get_logger().info(f'state: {text}')
            else:
                self.node.get_logger().warn(f'state: {text}')
        self.state = (text, level)

    def publish(self):
        """Publish one DiagnosticArray."""
        text, level = self.state
        if level == DiagnosticStatus.OK and self.rejected:
            level = DiagnosticStatus.WARN
        status = DiagnosticStatus(level=level, name=self.node.get_fully_qualified_name(),
                                  message=text, hardware_id='ofc')
        values = []
        for name, count in self.counts.items():
            rate = (count - self.reported[name]) / self.period
            values.append(KeyValue(key=f'{name} rate [Hz]', value=f'{rate:.1f}'))
            values.append(KeyValue(key=f'{name} age [s]', value=f'{self.age(name):.3f}'))
            values.append(KeyValue(key=f'{name} received', value=str(count)))
        self.reported = dict(self.counts)
        for reason, count in sorted(self.rejected.items()):
            values.append(KeyValue(key=f'rejected: {reason}', value=str(count)))
        for key, value in self.values.items():
            values.append(KeyValue(key=key, value=str(value)))
        status.values = values
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(array)


def guard_specs():
    """Return the parameters of the pose checks (observer and controller)."""
    return [
        ParameterSpec('max_pose_jump', 2.0, 'largest believable change of position between '
                      'two poses; larger jumps are rejected until confirmations poses agree '
                      '(0: no check)', 'm', 0.0, 1e6),
        ParameterSpec('jump_confirmations', 3, 'poses that must agree before a jump is '
                      'believed', low=0, high=1000),
        ParameterSpec('max_future_stamp', 0.5, 'largest lead of a stamp over the node clock; '
                      'poses further in the future are rejected (0: no check)', 's', 0.0,
                      1e6),
    ]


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
    """Return the parameter of the per-wheel torque limit (controller and plant)."""
    return ParameterSpec('torque_limit', 200.0, 'per-wheel torque limit: every torque sent '
                         '(controller) or applied (plant) is clipped to it', 'N m', 1e-6, 1e6)

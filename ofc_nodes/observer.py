"""
Observer node: the passive observer (12) fed by the measured pose and the applied torque.

Subscribes to ``pose`` (``geometry_msgs/PoseStamped``) and, by ``torque_source``, to the
torque the robot applied: ``command`` takes ``wheel_torque`` (``sensor_msgs/JointState``:
the controller's torque after its limits, stamped with the pose it was computed from, and its
zero torques, stamped with its clock); ``joint_states`` takes the measured ``effort`` of the
``sensor_msgs/JointState`` that ros2_control's joint_state_broadcaster publishes. Each torque
is clipped to ``torque_limit`` and holds from its stamp until the next one
(:class:`ofc_nodes.torque_input.AppliedTorque`). Publishes, with the stamp of the pose they
belong to:

- ``state_estimate`` (``nav_msgs/Odometry``): ``pose`` = ``eta_hat`` (``x_hat``, ``y_hat``,
  ``phi_hat`` as a quaternion), ``twist.linear.x`` = ``v_hat`` and ``twist.angular.z`` =
  ``w_hat`` of (18), in ``base_frame``;
- ``observer_state`` (``std_msgs/Float64MultiArray``): ``x_hat, y_hat, phi_hat`` (continuous
  yaw), ``X_hat_1, X_hat_2``, ``omega_hat_1, omega_hat_2`` (16) and the pose's stamp as
  ``sec, nanosec`` (both exact in a double), with these labels in ``layout.dim[0].label``;
- with the adaptation extension on (``adaptation.method``, docs/derivations.md section 16),
  ``adaptation`` (``std_msgs/Float64MultiArray``, labelled the same way): the estimates
  ``d11, d22, bias_1, bias_2``, their lower and upper bounds, and the pose's stamp, published
  before the estimate of that pose; the estimates and bounds are also in /diagnostics.

The yaw on the wire wraps at pi; the node unwraps it into a continuous yaw, since ``Q(eta)``
is not 2 pi periodic. Between two poses the observer integrates the torque piece by piece, each
from its stamp: in lockstep it waits for the torques acting before the pose (stamped a period
before it or earlier), in real time it uses the torques received so far. A torque input whose
messages are all refused (joint names that do not match, efforts missing, NaN) gives no
estimates: after ``max_gap`` with none taken, or at once if none was ever taken, the
observer drops each pose (counted) and reports ERROR until a torque is taken again.

The start: the observer estimates from the first pose it gets, and starts again (from
``init_mode``) at the pose that the controller announces latched on ``tracking_start``
(``std_msgs/Header``), the reference's t = 0, as the library starts the observer at t = 0.
The first announcement holds. ``/diagnostics`` warns, with both stamps, when the pose it
started again from is more than a period (or 10 ms) away from that stamp (it came after the
pose).
"""

from dataclasses import dataclass
import sys

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from ofc_nodes.diagnostics import NodeDiagnostics, start_agreement
from ofc_nodes.lifecycle import ManagedNode
from ofc_nodes.messages import accept_pose, all_finite, decode_or_reject, yaw_to_quaternion
from ofc_nodes.node_checks import node_observer_conditions
from ofc_nodes.parameters import (adaptation_settings, node_specs, observer_gains, pose_limits,
                                  require_choice, robot_parameters)
from ofc_nodes.qos import (create_subscription, PeerGate, START_QOS, stream_qos,
                           stream_subscription_qos, StreamPublisher)
from ofc_nodes.safety import PoseGuard, PoseLimits, saturate
from ofc_nodes.spinning import spin_node
from ofc_nodes.topics import (ADAPTATION_TOPIC, ESTIMATE_TOPIC, JOINT_STATES_TOPIC,
                              OBSERVER_STATE_LABELS, OBSERVER_STATE_TOPIC, POSE_TOPIC,
                              TORQUE_STAMPED_TOPIC, TRACKING_START_TOPIC)
from ofc_nodes.torque_input import AppliedTorque
from ofc_nodes.wire import decode_joints, decode_pose, encode_estimate, encode_float64_array
from ofc_robot.adaptation import ESTIMATE_NAMES, make_extension, REPORT_LABELS, report_values
from ofc_robot.model import require_finite_vector, require_positive, RobotModel
from ofc_robot.observer import PassiveObserver, velocity_estimate
from ofc_robot.parameters import (CLOCK_MODES, INIT_MODES, OBSERVER_METHODS,
                                  TORQUE_SOURCES as SOURCES)
from ofc_robot.sampled import advance_observer
from ofc_robot.simulation import period_ns
from ofc_robot.transform import unwrap_angle
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header

# torque_source -> the topic it is read from.
TORQUE_SOURCES = dict(zip(SOURCES, (TORQUE_STAMPED_TOPIC, JOINT_STATES_TOPIC)))
# Counted for each pose that gets no estimate while the torque input is refused.
POSE_WITHOUT_TORQUE = 'pose without a usable torque: no estimate'


def observer_specs():
    """Return the parameters of the observer node."""
    return node_specs('observer')


@dataclass(frozen=True)
class ObserverConfig:
    """Validated configuration of the observer node."""

    observer: PassiveObserver
    method: str
    clock_mode: str
    wait_for_torque: bool
    init_mode: str
    initial_estimate: tuple
    joints: tuple
    odom_frame: str
    base_frame: str
    expected_subscribers: tuple
    discovery_timeout: float
    max_gap: float
    pose_limits: PoseLimits
    torque_limit: float
    torque_source: str
    step_ns: int
    extension: object  # AdaptiveExtension, or None for the paper's observer


def build_config(values):
    """Build the observer configuration; raises ``ValueError`` naming the bad parameter."""
    observer = PassiveObserver(RobotModel(robot_parameters(values)), observer_gains(values))
    if values['clock_mode'] == 'lockstep' and values['torque_source'] == 'joint_states':
        # The lockstep observer waits for each period's torque: it would wait forever.
        raise ValueError('torque_source joint_states needs clock_mode realtime: in lockstep the '
                         'plant publishes no joint_states (take the command, wheel_torque)')
    if values['max_gap'] * values['rate_hz'] <= 1.0:
        raise ValueError(f'max_gap = {values["max_gap"]:g} s must be longer than a period '
                         f'(1 / rate_hz = {1.0 / values["rate_hz"]:g} s): every pose would '
                         'start the estimate again')
    return ObserverConfig(
        observer=observer,
        method=require_choice('method', values['method'], OBSERVER_METHODS),
        clock_mode=require_choice('clock_mode', values['clock_mode'], CLOCK_MODES),
        wait_for_torque=values['clock_mode'] == 'lockstep',
        init_mode=require_choice('init_mode', values['init_mode'], INIT_MODES),
        initial_estimate=require_finite_vector('initial_estimate', values['initial_estimate'],
                                               5),
        joints=(values['right_wheel_joint'], values['left_wheel_joint']),
        odom_frame=values['odom_frame'], base_frame=values['base_frame'],
        expected_subscribers=(int(values['expected_subscribers.state_estimate']),
                              int(values['expected_subscribers.observer_state'])),
        discovery_timeout=values['discovery.timeout'], max_gap=values['max_gap'],
        pose_limits=pose_limits(values),
        torque_limit=require_positive('torque_limit', values['torque_limit']),
        torque_source=require_choice('torque_source', values['torque_source'],
                                     tuple(TORQUE_SOURCES)),
        step_ns=period_ns(values['rate_hz']),
        extension=make_extension(observer, adaptation_settings(values)))


class ObserverNode(ManagedNode):
    """The observer (12) as a ROS node, managed (:mod:`ofc_nodes.lifecycle`)."""

    def __init__(self, args=None, **kwargs):
        self.activations = 0
        super().__init__('observer', args, **kwargs)

    def configure_node(self):
        """Validate the parameters; create the publishers and the diagnostics."""
        self.config = self.configure_parameters(observer_specs(), build_config,
                                                self._apply_config)
        self.qos = stream_qos(self.config.clock_mode)
        self.estimate_publisher = StreamPublisher(self, Odometry, ESTIMATE_TOPIC, self.qos)
        self.state_publisher = StreamPublisher(self, Float64MultiArray, OBSERVER_STATE_TOPIC,
                                               self.qos)
        self.adaptation_publisher = None
        if self.config.extension is not None:
            self.adaptation_publisher = StreamPublisher(self, Float64MultiArray,
                                                        ADAPTATION_TOPIC, self.qos)
        self.torque_topic = TORQUE_SOURCES[self.config.torque_source]
        self.diagnostics = NodeDiagnostics(self, ('pose', self.torque_topic))
        self.diagnostics.values['clipped torques'] = 0
        self._report_conditions()
        self.diagnostics.set_state('inactive: no estimates')

    def activate_node(self):
        """Start from the next pose: a fresh estimate, the subscriptions, the timer."""
        self.activations += 1
        self.estimate = None
        extension = self.config.extension
        # theta_hat of the adaptation extension (None without it), and the first pose's stamp.
        self.theta = extension.initial_estimate() if extension is not None else None
        self.origin_ns = None
        self.last_pose = None  # (stamp_ns, eta with continuous yaw)
        # (last_pose, estimate, theta, origin_ns) before the last pose
        self.before_last = (None, None, self.theta, None)
        self.pending = []  # poses waiting for the torque of the previous period (lockstep)
        self.applied = AppliedTorque()
        self.start_ns = None  # the controller's tracking_start [ns], once announced
        self.restart_at = None  # start again at the first pose stamped at or after this [ns]
        # Why the newest torque message was refused (None: taken), and the stamp of the last
        # one taken (None: never), see _torque_unusable.
        self.torque_refused = None
        self.torque_accepted_ns = None
        # The torque subscription comes first: when both are ready it is taken first.
        inputs = stream_subscription_qos(self.config.clock_mode)
        create_subscription(self, JointState, self.torque_topic, self._on_torque, inputs,
                            raw=True)
        create_subscription(self, PoseStamped, POSE_TOPIC, self._on_pose, inputs, raw=True)
        create_subscription(self, Header, TRACKING_START_TOPIC, self._on_tracking_start,
                            START_QOS)
        self.last_messages = None
        self.guard = PoseGuard(self.config.pose_limits)
        self.gate = PeerGate(self, list(zip((self.estimate_publisher, self.state_publisher),
                                            self.config.expected_subscribers)),
                             self.config.discovery_timeout)
        self.gate.poll(self._process_pending, self.config.clock_mode == 'lockstep')
        if extension is not None:
            self._report_estimates()
        self.get_logger().info(f'observer ready: method {self.config.method}, decay rate '
                               f'{self.config.observer.decay_rate:.3g} 1/s, adaptation '
                               f'{extension.settings.method if extension else "off"}')

    def _clock_ns(self):
        return self.get_clock().now().nanoseconds

    def _apply_config(self, config):
        self.config = config
        # Off the executor's thread: the estimates go on meanwhile.
        self.diagnostics.report_conditions_later(self._conditions(config))
        if self.active:
            self.guard.configure(config.pose_limits)

    def _report_conditions(self):
        self.diagnostics.report_conditions(self._conditions(self.config)())

    def _conditions(self, config):
        """Return the computation of a configuration's conditions (any thread may run it)."""
        duration = self.get_parameter('scenario.duration').value
        return lambda: node_observer_conditions(config.observer.model, config.observer.gains,
                                                duration)

    def _on_tracking_start(self, header):
        """Start again at the controller's start pose (or the first one after it)."""
        if self.start_ns is not None:
            return  # the first announcement holds: a restarted controller's comes later
        self.start_ns = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
        self.diagnostics.values['start: tracking_start [s]'] = f'{self.start_ns / 1e9:.6f}'
        if self.last_pose is not None and self.last_pose[0] >= self.start_ns:
            # Already past it (the announcement came late): start again at the newest pose.
            self._initialize(self.last_pose[1], self.last_pose[0])
        else:
            self.restart_at = self.start_ns
        self._process_pending()

    def _on_torque(self, data):
        self.diagnostics.arrived(self.torque_topic)
        message = decode_or_reject(decode_joints, data, self.diagnostics)
        if message is None:
            self.torque_refused = 'a torque message that does not decode'
            return
        try:
            efforts = dict(zip(message.name, message.effort))
            torque = tuple(float(efforts[j]) for j in self.config.joints)
        except KeyError:
            self.torque_refused = (f'{self.torque_topic} without the effort of joints '
                                   f'{list(self.config.joints)}')
            self.diagnostics.reject(self.torque_refused)
            return
        if not all_finite(torque):
            self.torque_refused = 'non-finite torque'
            self.diagnostics.reject(self.torque_refused)
            return
        self.torque_refused = None
        self.torque_accepted_ns = message.stamp_ns
        clipped = saturate(torque, self.config.torque_limit)
        if clipped != torque:
            # The robot cannot apply more: integrating it would throw the estimate far off.
            self.diagnostics.values['clipped torques'] += 1
            self.get_logger().warn(f'torque {torque} above torque_limit '
                                   f'{self.config.torque_limit:g} N m: clipped',
                                   throttle_duration_sec=1.0)
        self.applied.add(message.stamp_ns, clipped)
        # Keep only torques that a pending or future pose can still need.
        if self.last_pose is not None:
            self.applied.forget_before(self.last_pose[0])
        self._process_pending()

    def _on_pose(self, data):
        self.diagnostics.arrived('pose')
        message = decode_or_reject(decode_pose, data, self.diagnostics)
        if message is None:
            return
        stamp = message.stamp_ns
        self.diagnostics.stamped(stamp)
        if self.config.clock_mode == 'lockstep' and self.guard.is_newest(stamp):
            # A lockstep peer lost the estimate of the newest pose: answer again. In real time
            # the guard rejects a repeat: it must refresh nothing.
            if self.last_pose is not None and stamp == self.last_pose[0] and \
                    self.last_messages is not None:
                self._send(*self.last_messages)
            return
        pose = accept_pose(message, self.guard, self.diagnostics, self._clock_ns,
                           self.config.odom_frame)
        if pose is None:
            return
        if self.guard.replaced is not None:
            self._drop_after(stamp)
        self.pending.append((stamp,) + pose)
        self.pending.sort()
        self._process_pending()

    def _drop_after(self, stamp):
        """Forget a future-stamped pose that the guard replaced by ``stamp``, and its step."""
        self.pending = [p for p in self.pending if p[0] < stamp]
        if self.last_pose is not None and self.last_pose[0] >= stamp:
            # The guard only replaces poses newer than the one accepted before the outlier,
            # so one step back is enough.
            self.last_pose, self.estimate, self.theta, self.origin_ns = self.before_last

    def _process_pending(self):
        while self.pending and self.gate.ready():
            stamp, x, y, yaw = self.pending[0]
            if self.torque_refused is not None and self._torque_unusable(stamp):
                self.pending.pop(0)
                self.diagnostics.reject(POSE_WITHOUT_TORQUE)
                continue
            before = (self.last_pose, self.estimate, self.theta, self.origin_ns)
            restart = self.restart_at is not None and stamp >= self.restart_at
            if self.last_pose is None or restart:
                eta = (x, y, yaw if self.last_pose is None else
                       unwrap_angle(self.last_pose[1][2], yaw))
                self._initialize(eta, stamp)
            else:
                previous_stamp, previous_eta = self.last_pose
                # Lockstep: every torque acting before this stamp starts a period before it or
                # earlier, and one torque stream arrives in order.
                newest = self.applied.newest_stamp
                needed = max(previous_stamp, stamp - self.config.step_ns)
                if self.config.wait_for_torque and (newest is None or newest < needed):
                    return
                eta = (x, y, unwrap_angle(previous_eta[2], yaw))
                dt = (stamp - previous_stamp) / 1e9
                if dt > self.config.max_gap:
                    self.diagnostics.reject(f'gap of {dt:.3f} s between poses: started again')
                    self.estimate = (eta[0], eta[1], eta[2], 0.0, 0.0)
                    # A start from the pose, as init_mode first_pose: the adaptation's
                    # start_delay skips this transient too.
                    self.origin_ns = stamp
                elif self.config.extension is not None:
                    self.estimate, self.theta = self.config.extension.advance(
                        self.estimate, self.theta, self.last_pose, (stamp, eta),
                        self.applied.schedule, self.config.method, self.origin_ns)
                else:
                    # One observer step per torque applied between the two poses.
                    self.estimate = advance_observer(
                        self.estimate, self.last_pose, (stamp, eta), self.applied.schedule,
                        self.config.observer, self.config.method)
                self.diagnostics.set_state('estimating')
            self.pending.pop(0)
            self.before_last = before
            self.last_pose = (stamp, eta)
            self._publish(stamp, eta)

    def _torque_unusable(self, stamp_ns):
        """
        Return whether the torques refused since the last one taken leave no estimate.

        Integrated without the torque, the estimate drifts and the controller drives on it:
        with joint names that do not match, or efforts missing, every message is refused.
        One refused message among good ones is held over (the torque before it goes on); a
        torque input with none taken stamped within ``max_gap`` before the pose (stamped
        ``stamp_ns``: the stamps' time, simulated in lockstep), or none ever while messages
        come, stops the estimates, so the controller's watchdog holds zero torque, until one
        is taken.
        """
        taken = self.torque_accepted_ns
        if taken is not None and stamp_ns - taken <= self.config.max_gap * 1e9:
            return False
        self.diagnostics.set_state(f'no estimates: every {self.torque_topic} message refused '
                                   f'({self.torque_refused})', DiagnosticStatus.ERROR)
        return True

    def _initialize(self, eta, stamp):
        self.origin_ns = stamp
        # Activated again, or started (restarted) long after the tracking did, the robot may be
        # anywhere: initial_estimate was for the start.
        joined = self.start_ns is not None and stamp - self.start_ns > self.config.max_gap * 1e9
        if self.config.init_mode == 'first_pose' or self.activations > 1 or joined:
            self.estimate = (eta[0], eta[1], eta[2], 0.0, 0.0)
        else:
            self.estimate = self.config.initial_estimate
        why = (f' (tracking started {(stamp - self.start_ns) / 1e9:.3f} s before, more than '
               'max_gap: a restart, so from the pose)' if joined and
               self.config.init_mode != 'first_pose' else '')
        self.get_logger().info(f'initialized at the pose stamped {stamp / 1e9:.6f} s, {eta}: '
                               f'estimate {self.estimate}{why}')
        self.diagnostics.values['start: estimate started at [s]'] = f'{stamp / 1e9:.6f}'
        if self.start_ns is not None:
            self.restart_at = None
            self.diagnostics.flag('start', start_agreement(
                "the observer's estimate", stamp, self.start_ns, self.config.step_ns))

    def _publish(self, stamp_ns, eta):
        config = self.config
        omega_1, omega_2, v_hat, w_hat = velocity_estimate(eta[2], self.estimate,
                                                           config.observer.model)
        # Encoded here, not by rclpy: see ofc_nodes.wire. The estimate goes first.
        estimate = encode_estimate(stamp_ns, config.odom_frame, config.base_frame,
                                   (self.estimate[0], self.estimate[1], 0.0,
                                    *yaw_to_quaternion(self.estimate[2])),
                                   (v_hat, 0.0, 0.0, 0.0, 0.0, w_hat))
        state = list(self.estimate) + [omega_1, omega_2] + [
            float(v) for v in divmod(stamp_ns, 1_000_000_000)]
        report = None
        if config.extension is not None:
            report = encode_float64_array(
                report_values(stamp_ns, self.theta, config.extension.settings),
                [(','.join(REPORT_LABELS), len(REPORT_LABELS), len(REPORT_LABELS))])
            self._report_estimates()
        self._send(estimate, state, report)
        self.last_messages = (estimate, state, report)

    def _report_estimates(self):
        """Put the adaptation's estimates and their bounds in /diagnostics."""
        bounds = self.config.extension.settings.bounds()
        for name, value, (low, high) in zip(ESTIMATE_NAMES, self.theta, bounds):
            self.diagnostics.values[f'adaptation {name}'] = f'{value:.6g} in [{low:g}, {high:g}]'

    def _send(self, estimate, state, report=None):
        """Publish the adaptation's report, an encoded estimate, and the state if wanted."""
        if report is not None:
            # First: the controller pairs it with the estimate of the same stamp.
            self.adaptation_publisher.publish(report)
        self.estimate_publisher.publish(estimate)
        if self.state_publisher.get_subscription_count():
            self.state_publisher.publish(encode_float64_array(
                state, [(','.join(OBSERVER_STATE_LABELS), len(OBSERVER_STATE_LABELS),
                         len(OBSERVER_STATE_LABELS))]))


def main(args=None):
    """Run the observer node."""
    return spin_node(ObserverNode, args)


if __name__ == '__main__':
    sys.exit(main())

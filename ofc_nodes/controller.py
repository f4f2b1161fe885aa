"""
Controller node: the output-feedback law (22)-(30) on ROS topics.

Subscribes to the measured ``pose`` (``geometry_msgs/PoseStamped``), the observer's
``state_estimate`` (``nav_msgs/Odometry``; only ``twist.linear.x = v_hat`` and
``twist.angular.z = w_hat`` are used) and ``reference_trajectory``
(``trajectory_msgs/MultiDOFJointTrajectory``, see :mod:`ofc_nodes.reference_message`).
For each pose whose estimate has arrived it publishes the wheel torques twice:

- ``effort_controller/commands`` (``std_msgs/Float64MultiArray``, in the order of ``joints``),
  for ros2_control's effort group controller or the plant simulator in real time;
- ``wheel_torque`` (``sensor_msgs/JointState``, ``effort`` by joint name, stamped with the pose
  it was computed from), for the observer and for the plant simulator in lockstep.

The reference is taken at the pose's stamp: exactly when a point has that stamp, otherwise
interpolated linearly between the two points around it.

The start (real time): the first pose from which the controller can drive (the latched stop
read and released, its torque subscribers matched, the pose and its estimate there, and
``expected_subscribers.tracking_start`` listeners matched, at most ``discovery.timeout``) is
announced once, latched, on ``tracking_start`` (``std_msgs/Header``, stamped with that pose's
stamp), unless a reference has already come. The reference (``start_mode: controller``) starts
t = 0 there and the observer starts its estimate there, so that the first torque of the law is
not late on the reference. Whatever the reference's ``start_mode``, ``/diagnostics`` warns,
with both stamps, when its t = 0 lies more than a period (or 10 ms) before that pose.

With the adaptation extension on (``adaptation.method``, equal to the observer's), it also
subscribes to the observer's ``adaptation`` (``std_msgs/Float64MultiArray``,
``ofc_robot.adaptation.REPORT_LABELS``) and runs the law on the estimates of the pose's
stamp; when they have not come yet, on the newest before it (counted in /diagnostics).
"""

from dataclasses import dataclass
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from ofc_nodes.diagnostics import NodeDiagnostics, start_agreement
from ofc_nodes.estop import LatchedStop
from ofc_nodes.lifecycle import ManagedNode
from ofc_nodes.lockstep import (Compute, ControllerProtocol, Forget, NoReference, Reject,
                                Resend, UsePose)
from ofc_nodes.messages import accept_pose, all_finite, decode_or_reject, yaw_of_quaternion
from ofc_nodes.node_checks import gain_conditions, preview_torque_condition
from ofc_nodes.parameters import (adaptation_settings, joint_order, node_specs, observer_gains,
                                  pose_limits, require_choice, robot_parameters)
from ofc_nodes.qos import (create_publisher, create_subscription, latched_qos, PeerGate,
                           START_QOS, stream_qos, stream_subscription_qos, StreamPublisher)
from ofc_nodes.reference_buffer import ReferenceBuffer
from ofc_nodes.reference_message import from_payload
from ofc_nodes.safety import PoseGuard, PoseLimits, TorqueShaper
from ofc_nodes.spinning import spin_node
from ofc_nodes.topics import (ADAPTATION_TOPIC, ESTIMATE_TOPIC, POSE_TOPIC, REFERENCE_TOPIC,
                              TORQUE_COMMAND_TOPIC, TORQUE_STAMPED_TOPIC, TRACKING_START_TOPIC)
from ofc_nodes.wire import (decode_estimate, decode_float64_array, decode_joints, decode_pose,
                            encode_float64_array, encode_joints)
from ofc_robot.adaptation import EstimateHistory, make_extension, read_report
from ofc_robot.controller import ControllerGains
from ofc_robot.model import require_positive, RobotModel
from ofc_robot.observer import PassiveObserver
from ofc_robot.parameters import CLOCK_MODES, default
from ofc_robot.sampled import check_scheme, observer_state_from_estimate
from ofc_robot.sampled_loop import SampledLaw
from ofc_robot.simulation import period_ns
from ofc_robot.transform import ReferenceYawTracker, unwrap_angle
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from trajectory_msgs.msg import MultiDOFJointTrajectory

# Longest wait for the reliable readers to acknowledge the last zero torque [s].
ZERO_TORQUE_ACK_WAIT = 0.2
# Real time: how often the watchdog checks that the inputs are fresh [s] (steady clock).
WATCHDOG_PERIOD = 0.02


# How often the torque that the reference previews need is checked [s] (steady clock).
PREVIEW_CHECK_PERIOD = 1.0


def controller_specs():
    """Return the parameters of the controller node."""
    return node_specs('controller')


@dataclass(frozen=True)
class ControllerConfig:
    """Validated configuration of the controller node."""

    model: RobotModel
    gains: ControllerGains
    v_d_max: float
    joints: tuple
    torque_order: tuple
    clock_mode: str
    expected_torque_subscribers: int
    expected_start_subscribers: int
    discovery_timeout: float
    torque_limit: float
    pose_timeout: float
    resume_ramp: float
    odom_frame: str
    pose_limits: PoseLimits
    stop_wait: float
    observer: PassiveObserver
    sampling_scheme: str
    latency_compensation: bool
    computation_delay: bool
    step_ns: int
    extension: object  # AdaptiveExtension, or None for the paper's law


def build_config(values):
    """Build the controller configuration; raises ``ValueError`` naming the bad parameter."""
    gains = ControllerGains(**{name: values[f'gains.{name}']
                               for name in ControllerGains.names()})
    v_d_max = require_positive('v_d_max', values['v_d_max'])
    gains.check_k_bound(v_d_max)
    joints, _, torque_order = joint_order(values)
    model = RobotModel(robot_parameters(values))
    observer = PassiveObserver(model, observer_gains(values))
    return ControllerConfig(
        model=model, gains=gains, v_d_max=v_d_max,
        joints=joints, torque_order=torque_order,
        clock_mode=require_choice('clock_mode', values['clock_mode'], CLOCK_MODES),
        expected_torque_subscribers=int(values['expected_subscribers.wheel_torque']),
        expected_start_subscribers=int(values['expected_subscribers.tracking_start']),
        discovery_timeout=values['discovery.timeout'],
        torque_limit=require_positive('torque_limit', values['torque_limit']),
        pose_timeout=values['pose_timeout'], resume_ramp=values['resume_ramp'],
        odom_frame=values['odom_frame'], pose_limits=pose_limits(values),
        stop_wait=values['emergency_stop.wait'],
        observer=observer,
        sampling_scheme=check_scheme(values['sampling_scheme']),
        latency_compensation=values['latency_compensation'],
        computation_delay=values['computation_delay'],
        step_ns=period_ns(values['rate_hz']),
        extension=make_extension(observer, adaptation_settings(values)))


def sampled_law(config):
    """Return an empty :class:`SampledLaw` of a configuration."""
    delay_ns = config.step_ns if config.computation_delay else 0
    # Real time: a pose older than the watchdog's timeout by this clock is predicted no
    # further (lockstep predicts what the plant's latency asks, as the library does).
    limit = None
    if config.clock_mode == 'realtime' and config.pose_timeout > 0.0:
        limit = int(round(config.pose_timeout * 1e9)) + delay_ns
    return SampledLaw(config.observer, config.gains, config.sampling_scheme, config.step_ns,
                      config.latency_compensation, delay_ns, limit, config.extension)


class ControllerNode(ManagedNode):
    """The law (22)-(30) as a ROS node, managed (:mod:`ofc_nodes.lifecycle`)."""

    def __init__(self, args=None, **kwargs):
        self.activations = 0
        super().__init__('controller', args, **kwargs)

    def configure_node(self):
        """Validate the parameters; create the publishers and the diagnostics."""
        self.config = self.configure_parameters(controller_specs(), build_config,
                                                self._apply_config)
        self.prepare_compiled()
        self.qos = stream_qos(self.config.clock_mode)
        self.command_publisher = StreamPublisher(self, Float64MultiArray, TORQUE_COMMAND_TOPIC,
                                                 self.qos)
        self.torque_publisher = StreamPublisher(self, JointState, TORQUE_STAMPED_TOPIC, self.qos)
        self.start_publisher = create_publisher(self, Header, TRACKING_START_TOPIC, START_QOS)
        self.drivable_ns = None  # stamp of the first pose the law could drive from [ns]
        self.diagnostics = NodeDiagnostics(self, ('pose', 'state_estimate',
                                                  'reference_trajectory'))
        self.diagnostics.report_conditions(gain_conditions(self.config.gains, self.config.v_d_max))
        self.diagnostics.set_state('inactive: no torque')

    def activate_node(self):
        """Start a run from the next pose: the law's state, the subscriptions, the timers."""
        self.protocol = ControllerProtocol(self.config.clock_mode == 'lockstep')
        self.reference = ReferenceBuffer()
        self.phi = None
        self.reference_yaw = ReferenceYawTracker()
        self.law = sampled_law(self.config)
        self.warned_estimated = False
        create_subscription(self, MultiDOFJointTrajectory, REFERENCE_TOPIC, self._on_reference,
                            latched_qos(self.config.clock_mode), raw=True)
        inputs = stream_subscription_qos(self.config.clock_mode)
        create_subscription(self, Odometry, ESTIMATE_TOPIC, self._on_estimate, inputs, raw=True)
        create_subscription(self, PoseStamped, POSE_TOPIC, self._on_pose, inputs, raw=True)
        self.estimates = None  # the adaptation's theta_hat by stamp
        if self.config.extension is not None:
            self.estimates = EstimateHistory(self.config.extension.initial_estimate())
            create_subscription(self, Float64MultiArray, ADAPTATION_TOPIC, self._on_adaptation,
                                inputs, raw=True)
        self.guard = PoseGuard(self.config.pose_limits)
        self.shaper = TorqueShaper(self.config.torque_limit, self.config.resume_ramp)
        self.activations += 1
        if self.activations > 1:
            self.shaper.resume_next()  # zero torque since the deactivation: no full first torque
        if self.estimates is not None:
            self.diagnostics.values['adaptation estimates a period old'] = 0
        # When a pose or estimate with a new stamp last arrived (time.monotonic, as the
        # diagnostics' arrivals): what the watchdog calls fresh. A repeat does not count.
        self.fresh_since = {'pose': None, 'state_estimate': None}
        # Until the latched stop's state is read, it counts as pressed: zero torque.
        self.shaper.emergency_stop = True
        # A normal start (the stop's publisher may come up later): a WARN, not a fault.
        self.diagnostics.set_state('emergency stop not known yet: zero torque',
                                   DiagnosticStatus.WARN)
        self.stop = LatchedStop(self, self.config.stop_wait, self.diagnostics, self._on_stop)
        if self.config.clock_mode == 'realtime':
            self.create_timer(WATCHDOG_PERIOD, self._watchdog,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.gate = PeerGate(self, [(self.torque_publisher,
                                     self.config.expected_torque_subscribers)],
                             self.config.discovery_timeout)
        self.start_gate = PeerGate(self, [(self.start_publisher,
                                           self.config.expected_start_subscribers)],
                                   self.config.discovery_timeout)
        self.gate.poll(self._compute_ready, self.protocol.lockstep)
        # The torque each preview needs is checked off the hot path, every preview since the
        # last check in one go (a check costs about a preview's decoding again).
        self.unchecked_previews = []  # (times [s], samples) of each preview
        self.previews_checked = False
        self.create_timer(PREVIEW_CHECK_PERIOD, self._check_previews,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info('controller ready')

    def stop_outputs(self, final=False):
        """Send zero torque once, at once (deactivate, shutdown, a failed callback)."""
        self.shaper.hold()
        self._send(self._clock_ns(), (0.0, 0.0), remember=False)
        self.diagnostics.set_state('inactive: zero torque sent')
        if final:
            # The publishers go next, and with them any resend: the robot's drivers (the
            # reliable readers) must have it first.
            for publisher in (self.torque_publisher, self.command_publisher):
                publisher.wait_for_all_acked(ZERO_TORQUE_ACK_WAIT)

    def _clock_ns(self):
        return self.get_clock().now().nanoseconds

    def _apply_config(self, config):
        self.config = config
        self.diagnostics.report_conditions(gain_conditions(config.gains, config.v_d_max))
        if not self.active:
            return  # activate builds the rest from the configuration
        self.guard.configure(config.pose_limits)
        self.shaper.limit = config.torque_limit
        self.shaper.ramp_ns = int(config.resume_ramp * 1e9)
        law = sampled_law(config)
        law.poses, law.x_hat, law.torques = self.law.poses, self.law.x_hat, self.law.torques
        law.capped, law.theta = self.law.capped, self.law.theta
        self.law = law

    def _on_stop(self, pressed):
        if pressed:
            self.shaper.press()
        else:
            self.shaper.emergency_stop = False
        if self.shaper.emergency_stop:
            self.diagnostics.set_state('emergency stop: zero torque', DiagnosticStatus.ERROR)
            if self.config.clock_mode == 'realtime':
                self._publish_safe()
        else:
            self.diagnostics.set_state('emergency stop released: resuming')

    def _watchdog(self):
        """Real time: command zero torque while the inputs are stale or the stop is on."""
        self.stop.poll()
        if self.shaper.emergency_stop:
            self._publish_safe()
            return
        timeout = self.config.pose_timeout
        if not timeout or self.protocol.last_stamp is None:
            return
        now = time.monotonic()
        stale = [name for name, since in self.fresh_since.items()
                 if since is None or now - since > timeout]
        if stale:
            # A pose source whose clock went back (restarted) sends poses older than the one
            # taken last, until its stamps pass it: say so, with what starts it again. (No
            # count in the text: each new text is logged.)
            behind = (' (the poses arrive stamped before the newest taken: did the pose '
                      "source's clock go back? deactivate and activate the observer and the "
                      'controller to start again)'
                      if 'pose' in stale and self.guard.older_streak else '')
            self.diagnostics.set_state(f'no fresh {" or ".join(stale)} for {timeout:g} s: '
                                       f'zero torque{behind}', DiagnosticStatus.ERROR)
            self._publish_safe()
        elif self.shaper.held:
            self.diagnostics.set_state('inputs fresh again: resuming')

    def _publish_safe(self):
        self.shaper.hold()
        now = self.get_clock().now().nanoseconds
        self.law.sent(self.law.acting_time(now), (0.0, 0.0))
        self._send(now, (0.0, 0.0), remember=False)

    def _on_reference(self, data):
        self.diagnostics.arrived('reference_trajectory')
        try:
            start_ns, times, samples, estimated = from_payload(data, self.config.odom_frame)
            if not all(all_finite(sample) for sample in samples):
                raise ValueError('non-finite value in a reference point')
        except ValueError as error:
            self.diagnostics.reject(f'reference: {error}')
            return
        if estimated and not self.warned_estimated:
            self.get_logger().warn(f'reference lacks {estimated}: estimating them by '
                                   'differences between its points')
            self.warned_estimated = True
        too_fast = [s.v_d for s in samples if abs(s.v_d) > self.config.v_d_max]
        if too_fast:
            self.diagnostics.reject(f'reference: |v_d| = {max(map(abs, too_fast)):g} above '
                                    f'v_d_max = {self.config.v_d_max:g}')
            return
        if samples:
            self.unchecked_previews.append(([t / 1e9 for t in times], samples))
            if not self.previews_checked:
                self._check_previews()  # the first at once: a reference too hard for the robot
        self.reference.add(start_ns, times, samples)
        self._check_start()
        self._compute_ready()

    def _check_previews(self):
        """Check the torque that the previews since the last check need, all at once."""
        if not self.unchecked_previews:
            return
        times = [t for batch, _ in self.unchecked_previews for t in batch]
        samples = [sample for _, batch in self.unchecked_previews for sample in batch]
        self.unchecked_previews = []
        self.previews_checked = True
        self.diagnostics.report_conditions([preview_torque_condition(
            self.config.model, times, samples, self.config.torque_limit)])

    def _on_estimate(self, data):
        self.diagnostics.arrived('state_estimate')
        message = decode_or_reject(decode_estimate, data, self.diagnostics)
        if message is None:
            return
        stamp = message.stamp_ns
        if self.protocol.repeats_estimate(stamp):
            self._answer_again(stamp, pose=False)
            return
        if not all_finite((message.x, message.y, message.vx, message.wz)):
            self.diagnostics.reject('non-finite estimate')
            return
        try:
            yaw = yaw_of_quaternion(message.qx, message.qy, message.qz, message.qw)
        except ValueError:  # a NaN or zero quaternion: rejected as a bad pose is
            # One reason for all: a count per distinct quaternion would grow without bound.
            self.diagnostics.reject('estimate: orientation quaternion is not a rotation')
            return
        estimate = ((message.x, message.y, yaw), message.vx, message.wz)
        if self.protocol.add_estimate(stamp, estimate):
            self.fresh_since['state_estimate'] = self.diagnostics.last_arrival['state_estimate']
        self._compute_ready()

    def _on_adaptation(self, data):
        """Keep the observer's estimates of one pose (ofc_robot.adaptation.read_report)."""
        values = decode_or_reject(decode_float64_array, data, self.diagnostics)
        if values is None:
            return
        try:
            stamp, theta = read_report(values, self.config.extension.settings)
        except ValueError as error:
            self.diagnostics.reject(f'{ADAPTATION_TOPIC}: {error}')
            return
        self.estimates.add(stamp, theta)

    def _on_pose(self, data):
        self.diagnostics.arrived('pose')
        message = decode_or_reject(decode_pose, data, self.diagnostics)
        if message is None:
            return
        stamp = message.stamp_ns
        self.diagnostics.stamped(stamp)
        if self.protocol.lockstep and self.guard.is_newest(stamp):
            self._answer_again(stamp, pose=True)
            return
        pose = accept_pose(message, self.guard, self.diagnostics, self._clock_ns,
                           self.config.odom_frame)
        if pose is None:
            return
        self.fresh_since['pose'] = self.diagnostics.last_arrival['pose']
        if self.guard.replaced is not None:
            # A future-stamped pose was replaced: forget what came from it.
            self.law.drop_after(stamp)
            self.protocol.drop_after(stamp, self.law.newest_stamp)
        self.protocol.add_pose(stamp, pose)
        self._compute_ready()

    def _simulated(self):
        """Return whether the node's clock is the plant's (use_sim_time with /clock)."""
        return self.get_clock().ros_time_is_active

    def _answer_again(self, stamp, pose):
        """Answer a repeat of the newest pose (``pose``) or estimate."""
        self._run(self.protocol.answer_repeat(
            stamp, pose, self._clock_ns(), self._simulated(),
            lambda stamp, now: self.gate.ready() and self._reference_covers(stamp, now)))

    def _reference_covers(self, stamp, now):
        """Return whether the reference has points for every time the law may read."""
        first, last = self.law.needed_times(stamp, now)
        return self.reference.at(first) is not None and self.reference.at(last) is not None

    def _compute_ready(self):
        if not self.gate.ready():
            return
        if self.protocol.lockstep and not (self.stop.known or self.stop.poll()):
            return  # in real time the shaper zeroes the torque until the stop is known
        if not self.protocol.has_pairs():
            return  # nothing to compute: no clock reading (one per input otherwise)
        self._run(self.protocol.ready(self._clock_ns(), self._simulated(),
                                      self._reference_covers))

    def _run(self, actions):
        """Carry out what the protocol asks (ofc_nodes.lockstep), in order."""
        for action in actions:
            if isinstance(action, UsePose):
                self._drivable(action.stamp_ns)
                self._use_pose(action.stamp_ns, action.pose, action.estimate)
            elif isinstance(action, Compute):
                self._compute(action.stamp_ns, action.now_ns)
            elif isinstance(action, Resend):
                if self.shaper.emergency_stop:
                    # The torque remembered went out before the stop was pressed: the stop
                    # answers, with that torque's stamp (a period after its pose's with
                    # computation_delay), which the plant waits for.
                    self._send(decode_joints(action.answer[1]).stamp_ns, (0.0, 0.0))
                else:
                    self._publish_torque(*action.answer)
            elif isinstance(action, Forget):
                self.reference.forget_before(action.stamp_ns)
            elif isinstance(action, Reject):
                # In real time a repeat comes from a frozen sender: counted, answered with
                # nothing.
                self.diagnostics.reject(action.reason)
            elif isinstance(action, NoReference):
                # Real time: no reference for this pose. Before the first torque the
                # reference has not started (docs/interfaces.md, time origin): zero torque,
                # and no ramp after it. Later (a reset, or the reference node late or down)
                # it is a dropout like a stale pose.
                if not action.started:
                    self._drivable(action.stamp_ns)
                    self.diagnostics.set_state('waiting for the reference to start: zero torque')
                    self._send(action.stamp_ns, (0.0, 0.0), remember=False)
                else:
                    self.diagnostics.set_state('no reference for the newest pose: zero torque',
                                               DiagnosticStatus.ERROR)
                    self._publish_safe()

    def _drivable(self, stamp):
        """Note a pose the law could drive from; the first one is the suite's start."""
        if self.drivable_ns is not None or self.shaper.emergency_stop:
            return
        announce = self.config.clock_mode == 'realtime' and self.reference.start_ns is None
        if announce and not self.start_gate.ready():
            return  # a listener not matched yet would learn t = 0 late
        self.drivable_ns = stamp
        if announce:
            header = Header(frame_id=self.config.odom_frame)
            header.stamp.sec, header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            self.start_publisher.publish(header)
            self.get_logger().info(f'tracking_start: ready to drive from the pose stamped '
                                   f'{stamp / 1e9:.6f} s')
        self._check_start()

    def _check_start(self):
        """Warn when the reference's t = 0 lies more than a period (or 10 ms) before that pose."""
        start, drivable = self.reference.start_ns, self.drivable_ns
        if start is None or drivable is None or self.config.clock_mode != 'realtime':
            return  # lockstep: the plant waits for every node, the start cannot split
        self.diagnostics.values['start: reference t = 0 [s]'] = f'{start / 1e9:.6f}'
        self.diagnostics.values['start: first pose it could drive from [s]'] = \
            f'{drivable / 1e9:.6f}'
        # A reference that starts later only makes the controller wait: no problem.
        self.diagnostics.flag('start', start_agreement(
            'the first pose the controller could drive from', max(drivable, start), start,
            self.config.step_ns))
        # pose_timeout 0 turns the watchdog off, not this: then the schema's default.
        lag = self.config.pose_timeout or default('pose_timeout')
        if drivable - start > lag * 1e9 and not self.shaper.driven:
            # The reference ran on, longer than a dropout lasts, before this controller could
            # drive (a restart joining a running reference, or a reference that started
            # without waiting for it): the first torque is a resume, faded in. A start of a
            # few periods' lag (start_mode first_pose) is not.
            self.shaper.resume_next()

    def _use_pose(self, stamp, measured, estimate):
        """Make this pose and estimate, stamped ``stamp``, the newest that the law uses."""
        x, y, yaw = measured
        pose, v_hat, w_hat = estimate
        # The first pose starts the continuous yaw, and the reference's branch.
        self.phi = yaw if self.phi is None else unwrap_angle(self.phi, yaw)
        eta_hat = (pose[0], pose[1], unwrap_angle(self.phi, pose[2]))
        self.law.use_pose(stamp, (x, y, self.phi), observer_state_from_estimate(
            eta_hat, v_hat, w_hat, self.phi, self.config.model))
        if self.estimates is not None:
            self.law.theta, exact = self.estimates.at(stamp)
            if not exact:
                self.diagnostics.values['adaptation estimates a period old'] += 1

    def _reference_at(self, t):
        """Return the reference at the law's time ``t`` [s], on the continuous yaw's branch."""
        found = self.reference.at(self.reference.start_ns + round(t * 1e9))
        if found is None:
            raise ValueError(f'no reference point at t = {t:.9g} s')
        sample = found[1]
        return sample._replace(phi_d=self.reference_yaw.follow(self.phi, sample.phi_d))

    def _compute(self, stamp, now):
        """Compute and send the torque of the period at ``now`` [ns] (pose at ``stamp``)."""
        try:
            held = self.law.compute(now, self.reference.start_ns, self._reference_at)
            torque = (held.output.tau_1, held.output.tau_2)
        except ValueError as error:
            self.diagnostics.reject(f'no valid torque ({error}): zero torque')
            self.shaper.hold()
            torque = (0.0, 0.0)
        lockstep = self.config.clock_mode == 'lockstep'
        shaped = self.shaper.shape(torque, now)
        acting = self.law.acting_time(now)
        self.law.sent(acting, shaped)
        # Lockstep: stamped with the simulated time at which it acts (the pose's stamp without
        # latency nor delay), which the plant waits for; real time: with its pose's stamp.
        self._send(acting if lockstep else stamp, shaped)
        if not self.shaper.emergency_stop:
            self.diagnostics.set_state('tracking')
        self.diagnostics.values['saturated torques'] = self.shaper.saturated
        self.diagnostics.values['predictions capped at pose_timeout'] = self.law.capped

    def _send(self, stamp, torque, remember=True):
        """Publish a torque on both topics; ``remember`` it as the answer to a repeat."""
        ordered = [torque[side] for side in self.config.torque_order]
        # Encoded here, not by rclpy: see ofc_nodes.wire.
        command = encode_float64_array(ordered)
        stamped = encode_joints(stamp, self.config.joints, ordered)
        self._publish_torque(command, stamped)
        if remember:
            self.protocol.remember((command, stamped))

    def _publish_torque(self, command, stamped):
        command_wanted = self.command_publisher.get_subscription_count() > 0
        if self.config.clock_mode == 'realtime' and command_wanted:
            self.command_publisher.publish(command)
        self.torque_publisher.publish(stamped)
        if self.config.clock_mode == 'lockstep' and command_wanted:
            self.command_publisher.publish(command)


def main(args=None):
    """Run the controller node."""
    return spin_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())

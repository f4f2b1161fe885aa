"""
Plant simulator: integrates the robot model (1) under the last wheel torque it received.

Publishes the measured pose (``pose``, ``geometry_msgs/PoseStamped``, optionally noisy) and the
true state (``ground_truth/odom``, ``nav_msgs/Odometry``, for evaluation only). Takes the
controller's stamped wheel torques ``wheel_torque`` (``sensor_msgs/JointState``): the stamp
says which step a torque belongs to (lockstep), and in real time which commands are stale: a
torque not newer than the newest one applied, or computed from a pose older than
``command_timeout`` (held back by a link and released late), is dropped and counted
(:func:`ofc_robot.sampled_loop.stale_command`). With ``command_input: array`` the real-time
plant takes ``effort_controller/commands`` (``std_msgs/Float64MultiArray`` in the order of the
``joints`` parameter) instead, as ros2_control's effort group controller does: unstamped, every
command that arrives is applied. In real time it also publishes, while it has a subscriber,
``joint_states`` (``sensor_msgs/JointState``, ``effort`` only) with the torque it applies:
at each period, stamped with the pose (as ros2_control's joint_state_broadcaster does for a
robot with effort state interfaces), and at each change of the applied torque (a command
applied, a zero of the emergency stop or of the command watchdog), stamped when it is
applied, as a drive that reports the commands it applies. Both are samples of the same
piecewise-constant torque, each holding from its stamp: the period's samples keep the
broadcaster's rate for whoever expects it, the changes say when a torque started to act,
which a tick sample reports up to a period late (``ofc-identify`` needs it, docs/robustness.md).

Clock modes:

- ``lockstep``: the plant owns simulated time and publishes ``/clock``. It advances one
  period only when the torque for the current period has arrived, so the loop reproduces
  ``ofc-sim --mode sampled`` whatever the machine's speed.
- ``realtime``: a timer at ``rate_hz`` on the node's clock; torques apply from the moment they
  arrive, as on a real robot.

Run-time perturbation: a pose on ``~/set_pose`` (``geometry_msgs/PoseStamped``) moves the robot
there at the next step, and the ``~/reset`` service (``std_srvs/Trigger``) restores the initial
state.
"""

from dataclasses import dataclass
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
import numpy as np
from ofc_nodes.diagnostics import NodeDiagnostics
from ofc_nodes.estop import LatchedStop
from ofc_nodes.lifecycle import ManagedNode
from ofc_nodes.messages import all_finite, decode_or_reject, quaternion_to_yaw, yaw_to_quaternion
from ofc_nodes.parameters import (joint_order, node_specs, plant_disturbance, require_choice,
                                  robot_parameters)
from ofc_nodes.qos import (create_subscription, PeerGate, stream_qos, stream_subscription_qos,
                           StreamPublisher)
from ofc_nodes.safety import saturate
from ofc_nodes.spinning import spin_node
from ofc_nodes.topics import (GROUND_TRUTH_TOPIC, JOINT_STATES_TOPIC, POSE_TOPIC,
                              TORQUE_COMMAND_TOPIC, TORQUE_STAMPED_TOPIC)
from ofc_nodes.wire import (decode_float64_array, decode_joints, encode_clock, encode_estimate,
                            encode_joints, encode_pose)
from ofc_robot.model import require_finite_vector, require_positive, RobotModel
from ofc_robot.parameters import CLOCK_MODES, COMMAND_INPUTS
from ofc_robot.sampled import torque_at
from ofc_robot.sampled_loop import PoseDelayLine, stale_command
from ofc_robot.scenario import EVENT_COLUMNS, events_from_columns
from ofc_robot.simulation import advance_plant, apply_initial_events, period_ns
from ofc_robot.transform import unwrap_angle
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

# How often the real-time plant looks for delayed poses that are due [s].
DELIVERY_PERIOD = 0.001


class LoopTiming:
    """
    Pose-to-torque latency and missed periods of a real-time loop, seen from the plant.

    - latency: from the publication of a pose to the arrival of the torque computed from it
      (the stamped copy ``wheel_torque``), on the steady clock;
    - missed period: a period of the plant (from one pose to the next) in which no torque
      computed from a pose not answered before arrived, so that the robot held an older
      torque for the whole period. A loop whose latency is longer than a period but steady
      misses none: it runs that much behind, and ``late`` counts it;
    - late: torques that arrived more than one period after their pose;
    - unanswered: poses whose torque had not arrived 1 s after them (lost, or not computed).

    Counting starts with the first torque: before it the loop is still starting.
    """

    # Latencies go into 10 us bins up to 1 s, so that the memory stays fixed however long
    # the loop runs (a soak shows no growth).
    BIN_NS = 10_000
    BINS = 100_000

    def __init__(self, period_ns, clock_ns=time.monotonic_ns):
        self.period_ns = period_ns
        self.clock_ns = clock_ns
        self.sent = {}
        self.histogram = np.zeros(self.BINS + 1, dtype=np.int64)
        self.poses = 0
        self.answered = 0
        self.missed = 0
        self.late = 0
        self.new_torque = False

    def pose_published(self, stamp_ns):
        """Note a pose going out, and whether a new torque came in the period before it."""
        started = self.histogram.any()
        if started:
            self.missed += 0 if self.new_torque else 1
            self.poses += 1
        self.new_torque = False
        if len(self.sent) > 1000:
            # Forget the oldest poses, which will never get a torque.
            for stamp in sorted(self.sent)[:500]:
                del self.sent[stamp]
        self.sent[stamp_ns] = (self.clock_ns(), started)

    def torque_arrived(self, stamp_ns):
        """Note the torque computed from the pose with that stamp."""
        sent, counted = self.sent.pop(stamp_ns, (None, False))
        if sent is not None:
            latency = self.clock_ns() - sent
            self.histogram[min(latency // self.BIN_NS, self.BINS)] += 1
            self.new_torque = True
            self.late += latency > self.period_ns
            self.answered += counted

    def percentile(self, q):
        """Return the q-th percentile of the latency [us], to the bin."""
        cumulative = np.cumsum(self.histogram)
        index = int(np.searchsorted(cumulative, q / 100.0 * cumulative[-1]))
        return (index + 0.5) * self.BIN_NS / 1e3

    def report(self):
        """Return a one-line summary (parsed by bench/loop_bench.py)."""
        if not self.histogram.any():
            return f'realtime timing: {self.poses} poses, no torque received'
        now = self.clock_ns()
        in_flight = sum(1 for sent, counted in self.sent.values()
                        if counted and now - sent < 1_000_000_000)
        unanswered = self.poses - self.answered - in_flight
        return (f'realtime timing: {self.poses} poses, latency p50 {self.percentile(50):.1f} us '
                f'p99 {self.percentile(99):.1f} us, missed {self.missed} '
                f'({self._percent(self.missed)} %) periods without a new torque, late '
                f'{self.late} ({self._percent(self.late)} %) torques more than one period '
                f'after their pose, unanswered {unanswered} poses')

    def _percent(self, count):
        return f'{100.0 * count / max(self.poses, 1):.2f}'


def plant_specs():
    """Return the parameters of the plant simulator."""
    return node_specs('plant_simulator')


@dataclass(frozen=True)
class PlantConfig:
    """Validated configuration of the plant simulator."""

    model: RobotModel
    clock_mode: str
    step_ns: int
    duration_ns: int
    initial_state: tuple
    max_substep: float
    events: tuple
    torque_order: tuple
    joints: tuple
    joint_names: tuple
    pose_noise_std: tuple
    noise_seed: int
    expected_pose_subscribers: int
    expected_truth_subscribers: int
    expected_clock_subscribers: int
    discovery_timeout: float
    resend_period: float
    clock_period_ns: int
    torque_limit: float
    command_timeout: float
    command_input: str
    odom_frame: str
    base_frame: str
    stop_wait: float
    pose_latency: float
    pose_latency_jitter: float
    latency_seed: int
    computation_delay: bool
    disturbance: object = None  # PlantDisturbance: slope, Coulomb friction; None: model (1)

    @property
    def delays_poses(self):
        """Whether poses are published later than they are sampled."""
        return self.pose_latency > 0.0 or self.pose_latency_jitter > 0.0


def build_config(values):
    """
    Build the plant configuration from parameter values.

    Parameters
    ----------
    values : dict
        Parameter values by name.

    Returns
    -------
    PlantConfig
        The configuration; raises ``ValueError`` naming the bad parameter.

    """
    events = events_from_columns({name: values[f'events.{name}'] for name in EVENT_COLUMNS})
    joints, sides, torque_order = joint_order(values)
    noise = require_finite_vector('pose_noise_std', values['pose_noise_std'], 3)
    if min(noise) < 0.0:
        raise ValueError(f'pose_noise_std must be >= 0, got {list(noise)}')
    pose = require_finite_vector('initial_pose', values['initial_pose'], 3)
    speeds = require_finite_vector('initial_wheel_speeds', values['initial_wheel_speeds'], 2)
    if values['clock_mode'] == 'realtime' and values['command_input'] == 'stamped' and \
            values['command_timeout'] and values['pose_latency'] >= values['command_timeout']:
        # Every stamped torque comes from a pose at least that old: the stale-command rule
        # would drop each one, and the robot would stand under zero torque with only a counter
        # saying so. (The unstamped array input has no such rule.)
        raise ValueError(f'pose_latency = {values["pose_latency"]:g} s must be below '
                         f'command_timeout = {values["command_timeout"]:g} s in real time with '
                         'command_input stamped: every torque would be computed from a pose '
                         'older than that, and dropped')
    return PlantConfig(
        model=RobotModel(robot_parameters(values)),
        disturbance=plant_disturbance(values),
        clock_mode=require_choice('clock_mode', values['clock_mode'], CLOCK_MODES),
        step_ns=period_ns(values['rate_hz']),
        duration_ns=int(round(values['scenario.duration'] * 1e9)),
        initial_state=apply_initial_events(pose + speeds, events),
        max_substep=require_positive('max_substep', values['max_substep']),
        events=events,
        torque_order=torque_order,
        joints=joints,
        joint_names=sides,
        pose_noise_std=noise,
        noise_seed=int(values['noise_seed']),
        expected_pose_subscribers=int(values['expected_subscribers.pose']),
        expected_truth_subscribers=int(values['expected_subscribers.ground_truth']),
        expected_clock_subscribers=int(values['expected_subscribers.clock']),
        discovery_timeout=values['discovery.timeout'],
        resend_period=values['lockstep.resend_period'],
        clock_period_ns=int(round(values['lockstep.clock_period'] * 1e9)),
        torque_limit=require_positive('torque_limit', values['torque_limit']),
        command_timeout=values['command_timeout'],
        command_input=require_choice('command_input', values['command_input'], COMMAND_INPUTS),
        odom_frame=values['odom_frame'],
        base_frame=values['base_frame'],
        stop_wait=values['emergency_stop.wait'],
        pose_latency=values['pose_latency'],
        pose_latency_jitter=values['pose_latency_jitter'],
        latency_seed=int(values['latency_seed']),
        computation_delay=values['computation_delay'])


class PlantSimulator(ManagedNode):
    """
    The robot (1) as a ROS node, managed (:mod:`ofc_nodes.lifecycle`).

    The simulated robot keeps its state from one activation to the next (deactivated, it is
    paused); configure puts it at ``initial_state``.
    """

    def __init__(self, args=None, **kwargs):
        super().__init__('plant_simulator', args, **kwargs)

    def configure_node(self):
        """Validate the parameters; the initial state, the publishers and the diagnostics."""
        self.config = self.configure_parameters(plant_specs(), build_config, self._apply_config)
        self.prepare_compiled()
        self.qos = stream_qos(self.config.clock_mode)
        config = self.config
        self.state = config.initial_state
        self.step = 0
        self.position_ns = 0  # real time: the plant's own time [ns], paused while inactive
        self.finished = False
        self.rng = np.random.default_rng(config.noise_seed)
        self.delay_line = PoseDelayLine(config.latency_seed)
        # With command_input array the effort commands drive the plant, not wheel_torque.
        watched = {'effort_commands': TORQUE_COMMAND_TOPIC} if config.clock_mode == 'realtime' \
            and config.command_input == 'array' else None
        self.diagnostics = NodeDiagnostics(self, ('effort_commands', 'wheel_torque'), 1.0, watched)
        self.pose_publisher = StreamPublisher(self, PoseStamped, POSE_TOPIC, self.qos)
        self.truth_publisher = StreamPublisher(self, Odometry, GROUND_TRUTH_TOPIC, self.qos)
        if config.clock_mode == 'lockstep':
            self.clock_publisher = StreamPublisher(self, ClockMessage, '/clock', self.qos)
        else:
            self.timing = LoopTiming(config.step_ns)
            self.joint_state_publisher = StreamPublisher(self, JointState, JOINT_STATES_TOPIC,
                                                         self.qos)
        self.diagnostics.set_state('inactive: paused')

    def activate_node(self):
        """Run from the state it has: the inputs, the timers, zero torque until commanded."""
        config = self.config
        self.torque = (0.0, 0.0)
        self.started = False
        self.pending_pose = None
        self.current_pose = None  # lockstep: (stamp_ns, measured pose) of this period
        self.torques = []  # lockstep: (start_ns, torque) received, each acting from its stamp
        self.delivery_timer = None  # real time: publishes the delayed poses when due
        self.held_command = None  # real time, computation delay: applied at the next period
        # Until the latched stop's state is read, it counts as pressed: zero torque.
        self.emergency_stop = True
        self.last_command = None
        self.newest_applied_ns = None  # stamp of the newest non-zero stamped torque applied
        # A normal start (the stop's publisher may come up later): a WARN, not a fault.
        self.diagnostics.set_state('emergency stop not known yet: zero torque applied',
                                   DiagnosticStatus.WARN)
        self.stop = LatchedStop(self, config.stop_wait, self.diagnostics, self._on_stop)
        self.clock_sent_ns = None
        inputs = stream_subscription_qos(config.clock_mode)
        if config.clock_mode == 'realtime' and config.command_input == 'array':
            # Otherwise the stamped copy drives the plant; the array is not needed.
            create_subscription(self, Float64MultiArray, TORQUE_COMMAND_TOPIC, self._on_command,
                                inputs, raw=True)
        create_subscription(self, JointState, TORQUE_STAMPED_TOPIC, self._on_stamped_torque,
                            inputs, raw=True)
        create_subscription(self, PoseStamped, '~/set_pose', self._on_set_pose, self.qos)
        self.create_service(Trigger, '~/reset', self._on_reset)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if config.clock_mode == 'lockstep':
            self.last_publish = time.monotonic()
            self.gate = PeerGate(self, [(self.pose_publisher, config.expected_pose_subscribers),
                                        (self.truth_publisher,
                                         config.expected_truth_subscribers),
                                        (self.clock_publisher,
                                         config.expected_clock_subscribers)],
                                 config.discovery_timeout)
            self.create_timer(0.01, self._lockstep_watchdog, clock=steady)
        else:
            # Activated again, the plant goes on from its own time as from its state: a
            # scheduled event (an impact at t_m) does not come again.
            self.start_ns = self.get_clock().now().nanoseconds - self.position_ns
            self.effort_sent = None  # (stamp, torque) of the newest joint_states published
            self.create_timer(config.step_ns / 1e9, self._realtime_tick)
            self.create_timer(0.02, self._command_watchdog,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'plant simulator ready: {config.clock_mode}, {1e9 / config.step_ns:g} Hz, '
            f'initial state {config.initial_state}')

    def _apply_config(self, config):
        self.config = config

    # -- lockstep ------------------------------------------------------------------------
    def _lockstep_watchdog(self):
        if self.finished:
            return
        if not self.started:
            if not self.gate.ready() or not self.stop.poll():
                return
            self.started = True
            self.lockstep_started = time.monotonic()
            self.get_logger().info('subscribers matched: starting at t = 0')
            self.diagnostics.set_state('running (lockstep)')
            self._start_period()
            return
        waited = time.monotonic() - self.last_publish
        if waited > self.config.resend_period:
            self.get_logger().warn(f'no torque for {waited:.2f} s at step {self.step}: '
                                   'publishing the pose again')
            self._publish_measurement(force_clock=True)

    def _on_stop(self, pressed):
        self.emergency_stop = pressed
        if self.emergency_stop:
            if self.config.clock_mode == 'realtime':
                self._apply_realtime((0.0, 0.0))
            self.torque = (0.0, 0.0)
            self.diagnostics.set_state('emergency stop: zero torque applied',
                                       DiagnosticStatus.ERROR)
        else:
            self.diagnostics.set_state('emergency stop released')

    def _applied(self, torque):
        """Return the torque that the motors apply: zero while stopped, saturated."""
        if self.emergency_stop:
            return (0.0, 0.0)
        clipped = saturate(torque, self.config.torque_limit)
        if clipped != tuple(torque):
            self.diagnostics.values['saturated commands'] = \
                self.diagnostics.values.get('saturated commands', 0) + 1
        return clipped

    def _command_watchdog(self):
        self.stop.poll()
        timeout = self.config.command_timeout
        if not timeout or self.last_command is None or self.emergency_stop:
            return
        if time.monotonic() - self.last_command > timeout and self.torque != (0.0, 0.0):
            self._apply_realtime((0.0, 0.0))
            self.diagnostics.set_state(f'no effort command for {timeout:g} s: zero torque',
                                       DiagnosticStatus.ERROR)

    def _torque_of(self, message):
        """Return the (right, left) torque of a JointState, or ``None`` without them."""
        efforts = dict(zip(message.name, message.effort))
        names = self.config.joint_names
        if not all(n in efforts for n in names):
            self.get_logger().error(f'wheel_torque lacks joints {names}: {list(message.name)}')
            return None
        return (float(efforts[names[0]]), float(efforts[names[1]]))

    def _on_stamped_torque(self, data):
        """Advance one period on the torque for the current step (lockstep), or apply it."""
        self.diagnostics.arrived('wheel_torque')
        message = decode_or_reject(decode_joints, data, self.diagnostics)
        if message is None:
            return
        if self.config.clock_mode == 'realtime':
            self.timing.torque_arrived(message.stamp_ns)
            if self.config.command_input == 'stamped':
                self._on_realtime_stamped(message)
            return
        if not self.started or self.finished or self.current_pose is None:
            return
        start_ns = self.step * self.config.step_ns
        newest = self.torques[-1][0] if self.torques else None
        if message.stamp_ns < start_ns or (newest is not None and message.stamp_ns <= newest):
            return  # a repeat of an earlier period's torque
        torque = self._torque_of(message)
        if torque is None:
            return
        if not all_finite(torque):
            self.diagnostics.reject('non-finite torque: zero torque applied')
            torque = (0.0, 0.0)
        # The torque computed in this period acts from its stamp: now, or a period later with
        # a computation delay (then the one computed in the period before acts now).
        self.torques.append((message.stamp_ns, torque))
        self._finish_period()

    def _torque_acting(self, time_ns):
        """Lockstep: the torque received that acts at ``time_ns`` (zero before the first)."""
        # Keep the one acting at time_ns and the later ones: time only moves on.
        while len(self.torques) > 1 and self.torques[1][0] <= time_ns:
            self.torques.pop(0)
        return torque_at(self.torques, time_ns)

    def _start_period(self):
        """
        Lockstep: sample the pose and publish the newest one that has reached the loop.

        Until the first pose reaches it (pose latency), no torque can come: the plant goes on
        under zero torque, period by period.
        """
        config = self.config
        while not self.finished:
            stamp_ns = self.step * config.step_ns
            self.delay_line.add(stamp_ns, self._measured(), config.pose_latency,
                                config.pose_latency_jitter)
            self.delay_line.due(stamp_ns)
            self.current_pose = self.delay_line.newest
            self._publish_measurement()
            if self.current_pose is not None:
                return
            self._finish_period()

    def _finish_period(self):
        """Lockstep: advance one period under the torque acting, then start the next."""
        config = self.config
        start_ns = self.step * config.step_ns
        end_ns = start_ns + config.step_ns
        torque = self._applied(self._torque_acting(start_ns))
        self.torque = torque
        self.state = advance_plant(self.state, torque, start_ns, end_ns, config.model,
                                   config.events, config.max_substep, config.disturbance)
        self.step += 1
        self._apply_pending_pose()
        if config.duration_ns and end_ns > config.duration_ns:
            self.finished = True
            self.diagnostics.set_state(f'finished at t = {start_ns / 1e9:g} s')
            wall = time.monotonic() - self.lockstep_started
            self.get_logger().info(f'finished at t = {start_ns / 1e9:g} s: {self.step} steps in '
                                   f'{wall:.3f} s wall, {self.step / wall:.1f} steps/s')
            return
        if self.current_pose is not None:
            self._start_period()

    def _on_command(self, payload):
        """Real time: apply an effort command from the moment it arrives."""
        self.diagnostics.arrived('effort_commands')
        data = decode_or_reject(decode_float64_array, payload, self.diagnostics)
        if data is None:
            return
        if len(data) != 2:
            self.diagnostics.reject(f'effort command of {len(data)} values, not 2')
            return
        if not all_finite(data):
            self.diagnostics.reject('non-finite effort command')
            return
        ordered = [0.0, 0.0]
        for index, side in enumerate(self.config.torque_order):
            ordered[side] = data[index]
        self._apply_command(ordered)

    def _on_realtime_stamped(self, message):
        """Real time: apply a stamped torque from the moment it arrives, unless stale."""
        torque = self._torque_of(message)
        if torque is None:
            return
        if not all_finite(torque):
            self.diagnostics.reject('non-finite torque')
            return
        stale = stale_command(message.stamp_ns, torque, self.newest_applied_ns,
                              self.get_clock().now().nanoseconds,
                              int(self.config.command_timeout * 1e9))
        if stale is not None:
            self.diagnostics.reject(stale)
            return
        if any(torque):
            self.newest_applied_ns = message.stamp_ns
        self._apply_command(torque)

    def _apply_command(self, torque):
        """Real time: apply a (right, left) torque from now on, or from the next period."""
        self.last_command = time.monotonic()
        if self.config.computation_delay:
            self.held_command = tuple(torque)
        else:
            self._apply_realtime(self._applied(torque))
        if not self.emergency_stop:
            self.diagnostics.set_state('running')

    # -- realtime ------------------------------------------------------------------------
    def _advance_realtime_to_now(self):
        now_ns = self.get_clock().now().nanoseconds - self.start_ns
        if now_ns > self.position_ns:
            self.state = advance_plant(self.state, self.torque, self.position_ns, now_ns,
                                       self.config.model, self.config.events,
                                       self.config.max_substep, self.config.disturbance)
            self.position_ns = now_ns
        return now_ns

    def _apply_realtime(self, torque):
        """Real time: the plant moves on to now under the old torque, then applies ``torque``."""
        self._advance_realtime_to_now()
        self.torque = tuple(torque)
        self._publish_effort()

    def _publish_effort(self):
        """Real time: publish the applied torque on ``joint_states``, stamped now (the plant's)."""
        # Once per stamp and torque: a tick right after a change has both already. A change
        # at the stamp of the sample before it (no time passed) goes out too: the later acts.
        sample = (self.start_ns + self.position_ns, self.torque)
        if sample != self.effort_sent and self.joint_state_publisher.get_subscription_count():
            self.joint_state_publisher.publish(encode_joints(sample[0], self.config.joint_names,
                                                             self.torque))
            self.effort_sent = sample

    def _realtime_tick(self):
        self._advance_realtime_to_now()
        if self.held_command is not None:
            self._apply_realtime(self._applied(self.held_command))
            self.held_command = None
        self._apply_pending_pose()
        stamp_ns = self.start_ns + self.position_ns
        self.timing.pose_published(stamp_ns)
        self._publish_measurement(stamp_ns)
        # The period's sample (once: a torque applied at this tick was published with it).
        self._publish_effort()

    def destroy_node(self):
        """Log the loop timing before the node goes."""
        timing = getattr(self, 'timing', None)
        if timing is not None:
            self.get_logger().info(timing.report())
        return super().destroy_node()

    # -- shared --------------------------------------------------------------------------
    def _publish_clock(self, stamp_ns, force):
        """Publish /clock every ``clock_period`` of simulated time, or now if ``force``."""
        due = self.clock_sent_ns is None or \
            stamp_ns - self.clock_sent_ns >= self.config.clock_period_ns
        if (force or due) and self.clock_publisher.get_subscription_count():
            self.clock_publisher.publish(encode_clock(stamp_ns))
            self.clock_sent_ns = stamp_ns

    def _measured(self):
        """Return the pose that the sensor measures now: the true one, with noise if set."""
        measured = tuple(self.state[0:3])
        if any(self.config.pose_noise_std):
            measured = tuple(np.add(measured, self.rng.normal(0.0, self.config.pose_noise_std)))
        return measured

    def _publish_pose(self, stamp_ns, measured):
        self.pose_publisher.publish(encode_pose(stamp_ns, self.config.odom_frame, measured[0],
                                                measured[1], 0.0,
                                                *yaw_to_quaternion(measured[2])))

    def _deliver_due(self):
        """Real time: publish the delayed poses whose time has come."""
        for stamp_ns, measured in self.delay_line.due(self.get_clock().now().nanoseconds):
            self._publish_pose(stamp_ns, measured)

    def _publish_measurement(self, stamp_ns=None, force_clock=False):
        """
        Publish the pose (and /clock in lockstep, and the true state if anyone listens).

        ``force_clock`` sends /clock even between periods: when the loop stalls, a node that
        waits for the simulated time to move (the reference) must see the newest.
        """
        config = self.config
        lockstep = stamp_ns is None
        if lockstep:
            stamp_ns = self.step * config.step_ns
            self.last_publish = time.monotonic()
            # With pose latency the controller takes the period's time from /clock, not from
            # the pose's stamp: /clock goes first, every period.
            if config.delays_poses:
                self._publish_clock(stamp_ns, True)
            # The pose goes first otherwise: it is the one the loop waits for.
            if self.current_pose is not None:
                self._publish_pose(*self.current_pose)
            if not config.delays_poses:
                self._publish_clock(stamp_ns, force_clock)
        elif config.delays_poses or self.delay_line.in_flight:
            self.delay_line.add(stamp_ns, self._measured(), config.pose_latency,
                                config.pose_latency_jitter)
            self._deliver_due()
            if self.delivery_timer is None:
                self.delivery_timer = self.create_timer(DELIVERY_PERIOD, self._deliver_due)
        else:
            self._publish_pose(stamp_ns, self._measured())
        if self.truth_publisher.get_subscription_count():
            x, y, phi, omega_1, omega_2 = self.state
            v, w = config.model.wheel_to_body(omega_1, omega_2)
            self.truth_publisher.publish(encode_estimate(
                stamp_ns, config.odom_frame, config.base_frame,
                (x, y, 0.0, *yaw_to_quaternion(phi)), (v, 0.0, 0.0, 0.0, 0.0, w)))

    def _on_set_pose(self, message):
        try:
            yaw = quaternion_to_yaw(message.pose.orientation)
            pose = require_finite_vector('set_pose', (message.pose.position.x,
                                                      message.pose.position.y, yaw), 3)
        except ValueError as error:
            self.get_logger().error(f'rejected ~/set_pose: {error}')
            return
        self.pending_pose = pose
        self.get_logger().info(f'pose will be set to {pose} at the next step')

    def _apply_pending_pose(self):
        if self.pending_pose is not None:
            x, y, yaw = self.pending_pose
            self.state = (x, y, unwrap_angle(self.state[2], yaw)) + tuple(self.state[3:5])
            self.pending_pose = None

    def _on_reset(self, request, response):
        self.state = self.config.initial_state
        response.success = True
        response.message = f'state reset to {self.state}'
        self.get_logger().info(response.message)
        return response


def main(args=None):
    """Run the plant simulator node."""
    return spin_node(PlantSimulator, args)


if __name__ == '__main__':
    sys.exit(main())

"""
Recorder of a loop's topics: an mcap bag, and the rows of trajectory.csv.

Used by ``ofc-loop`` in its own process; it subscribes to every topic of one robot, writes
each message into a ROS 2 bag (mcap, through the ``rosbags`` library) as it takes it, and keeps
what trajectory.csv needs, matched by stamp; ``ofc_nodes/tools/trajectory_rows.py`` recomputes
the controller's signals from that. It is polled (:meth:`Recorder.poll`), not spun.

The bag has one time base, that of the loop: in lockstep the simulated time (0 until the
plant's first ``/clock``), in real time the wall clock when the middleware received each
message (so a log time does not depend on how often the recorder is polled; Fast DDS gives
that time, and a message without it is logged when it is written). Each topic's
connection records the QoS that its publishers offer, as ``ros2 bag record`` does.
"""

from collections import namedtuple
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from ofc_nodes.messages import yaw_of_quaternion
from ofc_nodes.qos import LOCKSTEP_LATCHED_QOS, STOP_QOS, STREAM_QOS
from ofc_nodes.rclpy_compat import take_waiting
from ofc_nodes.reference_buffer import ReferenceBuffer
from ofc_nodes.reference_message import from_payload
from ofc_nodes.tools.bag_tools import bag_qos
from ofc_nodes.topics import (ADAPTATION_TOPIC, EMERGENCY_STOP_TOPIC, ESTIMATE_TOPIC,
                              GROUND_TRUTH_TOPIC, JOINT_STATES_TOPIC, OBSERVER_STATE_TOPIC,
                              POSE_TOPIC, RAW_POSE_TOPIC, REFERENCE_TOPIC, topic_prefix,
                              TORQUE_COMMAND_TOPIC, TORQUE_STAMPED_TOPIC)
from ofc_nodes.wire import (decode_estimate, decode_float64_array, decode_joints, decode_pose,
                            Estimate, header_stamp_ns, Joints, Pose)
from ofc_robot.adaptation import ESTIMATE_NAMES
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

# How far a header stamp may run ahead of the newest simulated time and still time its bag
# entry. The recorder drains one topic at a time, so on a loaded machine a pose's stamp can
# run seconds of backlog ahead of the /clock and ground truth already taken (1.01 s was seen);
# a wall-clock stamp in a lockstep run is decades ahead. An hour tells the two apart.
CLOCK_LEAD_LIMIT_NS = 3600 * 1_000_000_000


def recorded_topics(namespace, qos=STREAM_QOS, clock_mode='lockstep'):
    """
    Return ``(topic, type, qos)`` of everything a loop publishes, under ``namespace``.

    In lockstep, all but ``effort_controller/commands``: the controller publishes it only
    while something subscribes, the lockstep plant takes ``wheel_torque``, which carries the
    same torques with their stamp, and the recorder's subscription alone made the controller
    publish a second message per step, ahead of the next pose (BENCHMARKS.md, "The user's
    job, recorded").
    """
    prefix = topic_prefix(namespace)
    topics = _every_topic(prefix, qos)
    if clock_mode == 'lockstep':
        return [item for item in topics if item[0] != prefix + TORQUE_COMMAND_TOPIC]
    return topics


def _every_topic(prefix, qos):
    return [(prefix + POSE_TOPIC, PoseStamped, qos),
            (prefix + RAW_POSE_TOPIC, PoseStamped, qos),
            (prefix + GROUND_TRUTH_TOPIC, Odometry, qos),
            (prefix + ESTIMATE_TOPIC, Odometry, qos),
            (prefix + OBSERVER_STATE_TOPIC, Float64MultiArray, qos),
            (prefix + ADAPTATION_TOPIC, Float64MultiArray, qos),
            (prefix + TORQUE_STAMPED_TOPIC, JointState, qos),
            (prefix + TORQUE_COMMAND_TOPIC, Float64MultiArray, qos),
            # The effort the real-time plant applied, stamped when it acted (ofc-identify).
            (prefix + JOINT_STATES_TOPIC, JointState, qos),
            (prefix + REFERENCE_TOPIC, MultiDOFJointTrajectory, LOCKSTEP_LATCHED_QOS),
            (prefix + EMERGENCY_STOP_TOPIC, Bool, STOP_QOS),
            (prefix + 'clock' if prefix != '/' else '/clock', Clock, qos),
            ('/diagnostics', DiagnosticArray, qos)]


def numbers_of(message):
    """Return the floating-point numbers that a recorded message carries."""
    if isinstance(message, Pose):
        return message[2:]
    if isinstance(message, Estimate):
        return message[3:]
    if isinstance(message, Joints):
        return tuple(message.position) + tuple(message.velocity) + tuple(message.effort)
    if isinstance(message, list):  # a Float64MultiArray's data
        return tuple(message)
    if isinstance(message, DecodedReference):
        return tuple(value for sample in message.samples for value in sample)
    return ()


DecodedReference = namedtuple('DecodedReference', 'start_ns times samples estimated')


# The streams are decoded by ofc_nodes.wire, the rest by rclpy.
WIRE_DECODERS = {PoseStamped: decode_pose, Odometry: decode_estimate, JointState: decode_joints,
                 Float64MultiArray: decode_float64_array,
                 MultiDOFJointTrajectory: lambda raw: DecodedReference(*from_payload(raw))}
HANDLERS = {PoseStamped: '_keep_pose', Odometry: '_keep_odometry', JointState: '_keep_joints',
            Float64MultiArray: '_keep_float64_array',
            MultiDOFJointTrajectory: '_keep_reference', DiagnosticArray: '_keep_diagnostics'}
# Types whose stamp is when the message was made (a reference's is its t = 0).
TIMED_TYPES = (PoseStamped, Odometry, JointState, DiagnosticArray, Clock)


def type_name(message_type):
    """Return the ROS name of a message class, e.g. ``geometry_msgs/msg/PoseStamped``."""
    module = message_type.__module__.split('.')[0]
    return f'{module}/msg/{message_type.__name__}'


class Recorder(Node):
    """
    Subscribe to one robot's topics, write them to a bag and keep them by stamp.

    Parameters
    ----------
    namespace : str
        The robot's namespace ('' for none).
    bag_path : pathlib.Path
        Folder of the bag to create.
    joints : tuple of str
        Names of the right and left wheel joints.
    clock_mode : str
        ``lockstep`` (the bag is in simulated time) or ``realtime`` (wall clock).

    """

    def __init__(self, namespace, bag_path, joints, qos=STREAM_QOS, clock_mode='lockstep',
                 **kwargs):
        super().__init__('ofc_loop_recorder', **kwargs)
        self.joints = joints
        self.simulated_time = clock_mode == 'lockstep'
        self.truth = {}
        self.poses = {}
        self.estimates = {}
        self.observer_states = {}
        self.adaptation = {}  # theta_hat of the adaptation extension by stamp
        self.torques = {}
        self.reference = ReferenceBuffer()
        self.sim_time_ns = 0  # the newest simulated time seen (lockstep)
        self.first_torque_ns = None
        self.first_pose_ns = None  # real time: t = 0 when no preview came
        self.first_truth_ns = None
        self.last_truth_ns = None
        self.last_torque_ns = None
        # When the first and the newest torque arrived (the loop's pace).
        self.torque_arrivals = (None, None)
        self.torque_topic = topic_prefix(namespace) + TORQUE_STAMPED_TOPIC
        self.counts = {}
        self.non_finite = {}
        self.undecodable = {}
        self.diagnostics = {}
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer = Writer(bag_path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.pending = []
        self.subscriptions_by_topic = {}
        # A connection is added at the topic's first message, when its publishers are known.
        self.connections = {}
        for topic, message_type, topic_qos in recorded_topics(namespace, qos, clock_mode):
            self.counts[topic] = 0
            self.subscriptions_by_topic[topic] = self.create_subscription(
                message_type, topic, self._callback(topic, message_type), topic_qos, raw=True)

    def _connection(self, topic, message_type):
        """Return the bag connection of a topic, added with its publishers' offered QoS."""
        connection = self.connections.get(topic)
        if connection is None:
            # After a Ctrl-C rclpy has shut the context down: the graph is gone with it.
            offered = [bag_qos(info.qos_profile)
                       for info in self.get_publishers_info_by_topic(topic)] \
                if self.context.ok() else []
            connection = self.connections[topic] = self.writer.add_connection(
                topic, type_name(message_type), typestore=self.typestore,
                offered_qos_profiles=offered)
        return connection

    def log_time_ns(self, own_stamp_ns, received_ns=None):
        """
        Return the bag time of a message taken now.

        Parameters
        ----------
        own_stamp_ns : int or None
            The message's header stamp, or None if it has none.
        received_ns : int or None
            When the middleware received it (system clock) [ns], None if not known.

        Returns
        -------
        int
            In real time, when it was received (the wall clock now if not known). In
            lockstep, the message's own stamp if it has a plausible one (not beyond the
            newest simulated time by more than ``CLOCK_LEAD_LIMIT_NS``: a node on the wall
            clock or an injected fault must not move the timeline), else the newest
            simulated time (0 before the loop starts). The simulated time is what the plant
            says: its ``/clock`` and its true state's stamps, the newest of a batch, which is
            written once it is taken.

        """
        if not self.simulated_time:
            return received_ns if received_ns is not None else self.get_clock().now().nanoseconds
        base = self.sim_time_ns
        if own_stamp_ns is not None and 0 <= own_stamp_ns <= base + CLOCK_LEAD_LIMIT_NS:
            return own_stamp_ns
        return base

    def _callback(self, topic, message_type):
        def callback(raw, received_ns=None):
            # Writing and decoding are batched in _process_pending: a lockstep loop waits
            # for its slowest reader, so taking must be quick.
            self.counts[topic] += 1
            self.pending.append((topic, message_type, raw, received_ns))
            if topic == self.torque_topic:
                # The middleware's reception time (the system clock), else now.
                at = received_ns if received_ns is not None else time.time_ns()
                self.torque_arrivals = (self.torque_arrivals[0] or at, at)

        return callback

    def poll(self, idle):
        """
        Take every message waiting in the subscriptions, write it and keep it.

        The recorder is polled, not spun. rclpy's EventsExecutor takes exactly as many
        messages as the middleware announced; in one loaded run here, spun by it, the
        recorder missed 3566 of the 10001 messages of one topic although no publish failed.
        Taking until each reader is empty does not depend on those counts, and in batches it
        is also cheaper than one callback per message.

        Parameters
        ----------
        idle : float
            How long to sleep when no message was waiting [s].

        """
        taken = 0
        for subscription in self.subscriptions_by_topic.values():
            for message, received_ns in take_waiting(subscription, received=True):
                subscription.callback(message, received_ns)
                taken += 1
        if not taken and idle > 0.0:
            time.sleep(idle)
        self._process_pending()

    def _process_pending(self):
        """Write, decode and keep every message received since the last call."""
        pending, self.pending = self.pending, []
        if self.simulated_time:
            # /clock alone lags: it comes every lockstep.clock_period, and under load its
            # reader was seen a second behind the poses. The plant's true state is stamped
            # every step.
            plant_times = [header_stamp_ns(raw) for topic, message_type, raw, _ in pending
                           if message_type is Clock or topic.endswith(GROUND_TRUTH_TOPIC)]
            self.sim_time_ns = max([self.sim_time_ns] +
                                   [t for t in plant_times if t is not None])
        for topic, message_type, raw, received_ns in pending:
            own = header_stamp_ns(raw) if message_type in TIMED_TYPES else None
            self.writer.write(self._connection(topic, message_type),
                              self.log_time_ns(own, received_ns), raw)
            self._keep(topic, message_type, raw)

    def _keep(self, topic, message_type, raw):
        short = topic.rsplit('/', 1)[-1]
        decode = WIRE_DECODERS.get(message_type)
        try:
            message = decode(raw) if decode else deserialize_message(raw, message_type)
        except ValueError:
            # Counted as non-finite too: a reference with a NaN yaw does not even decode.
            self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
            self.non_finite[topic] = self.non_finite.get(topic, 0) + 1
            return
        if not all(math.isfinite(v) for v in numbers_of(message)):
            self.non_finite[topic] = self.non_finite.get(topic, 0) + 1
            if short == POSE_TOPIC:
                return  # a broken pose (from the fault injector) is not kept
        handle = HANDLERS.get(message_type)
        if handle is not None:
            try:
                getattr(self, handle)(topic, message)
            except ValueError:
                self.undecodable[topic] = self.undecodable.get(topic, 0) + 1

    def elapsed_s(self, from_zero):
        """Return the time of the newest true state, from 0 or from the first one [s]."""
        if self.last_truth_ns is None:
            return 0.0
        return (self.last_truth_ns - (0 if from_zero else self.first_truth_ns)) / 1e9

    def close(self):
        """Finish the bag; a topic without messages gets its connection now."""
        self._process_pending()  # what a poll interrupted by Ctrl-C had taken
        for topic, subscription in self.subscriptions_by_topic.items():
            self._connection(topic, subscription.msg_type)
        self.writer.close()

    def _keep_diagnostics(self, topic, message):
        for status in message.status:
            self.diagnostics[status.name] = {
                'level': int.from_bytes(status.level, 'little') if isinstance(
                    status.level, bytes) else int(status.level),
                'message': status.message, **{kv.key: kv.value for kv in status.values}}

    def _keep_pose(self, topic, pose):
        if topic.endswith('/' + RAW_POSE_TOPIC):
            return
        self.poses[pose.stamp_ns] = (pose.x, pose.y,
                                     yaw_of_quaternion(pose.qx, pose.qy, pose.qz, pose.qw))
        if self.first_pose_ns is None or pose.stamp_ns < self.first_pose_ns:
            self.first_pose_ns = pose.stamp_ns

    def _keep_odometry(self, topic, odometry):
        stamp = odometry.stamp_ns
        if topic.endswith(GROUND_TRUTH_TOPIC):
            if self.first_truth_ns is None:
                self.first_truth_ns = stamp
            self.last_truth_ns = max(stamp, self.last_truth_ns or stamp)
            self.truth[stamp] = (odometry.x, odometry.y,
                                 yaw_of_quaternion(odometry.qx, odometry.qy, odometry.qz,
                                                   odometry.qw),
                                 odometry.vx, odometry.wz)
        else:
            self.estimates[stamp] = (odometry.vx, odometry.wz)

    def _keep_float64_array(self, topic, data):
        if topic.endswith(OBSERVER_STATE_TOPIC):
            stamp = int(data[-2]) * 1_000_000_000 + int(data[-1])
            self.observer_states[stamp] = tuple(data[0:5])
        elif topic.endswith(ADAPTATION_TOPIC):
            stamp = int(data[-2]) * 1_000_000_000 + int(data[-1])
            self.adaptation[stamp] = tuple(data[0:len(ESTIMATE_NAMES)])

    def _keep_joints(self, topic, joints):
        if topic.endswith('/' + JOINT_STATES_TOPIC):
            return  # the plant's measured effort: in the bag, not the commanded torques
        efforts = dict(zip(joints.name, joints.effort))
        stamp = joints.stamp_ns
        self.torques[stamp] = tuple(efforts[j] for j in self.joints)
        if self.first_torque_ns is None:
            self.first_torque_ns = stamp
        self.last_torque_ns = max(stamp, self.last_torque_ns or stamp)

    def torque_pace(self):
        """
        Return the loop's own pace: torques per second from its first torque to its newest.

        Returns
        -------
        tuple of float or None
            ``(torques per second, seconds)`` between the middleware's reception times of
            the first and the newest ``wheel_torque``; ``None`` before two have arrived. The
            processes' start and the recording's end are not in it, as a bare ring's round
            trips per second leave its start out.

        """
        (first, last), count = self.torque_arrivals, self.counts[self.torque_topic]
        if count < 2 or last <= first:
            return None
        seconds = (last - first) / 1e9
        return (count - 1) / seconds, seconds

    def _keep_reference(self, topic, reference):
        self.reference.add(reference.start_ns, reference.times, reference.samples)

    def has_everything_at(self, stamp, delay_ns=0, pose_stamp=None):
        """
        Return whether every stream of the row of the period at ``stamp`` has arrived.

        ``delay_ns`` is the controller's computation delay: the period's torque is stamped
        that much later. ``pose_stamp`` is the stamp of the newest pose of the period (older
        than the period with pose latency; the period's own by default).
        """
        pose_stamp = stamp if pose_stamp is None else pose_stamp
        return stamp in self.truth and stamp + delay_ns in self.torques and all(
            pose_stamp in stream for stream in (self.poses, self.estimates,
                                                self.observer_states))

    def complete_stamps(self):
        """Return the stamps for which every part of a row has arrived, in order."""
        stamps = set(self.poses) & set(self.truth) & set(self.estimates) & set(
            self.observer_states) & set(self.torques)
        return sorted(s for s in stamps if self.reference.at(s) is not None)

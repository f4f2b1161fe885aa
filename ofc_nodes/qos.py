"""
QoS profiles and the publishing helpers that depend on them.

QoS profiles of the streams, the latched topics and the emergency stop, and the two publishing
helpers that depend on them: :class:`StreamPublisher` (back-pressure) and :class:`PeerGate`
(hold the first message until the subscribers are matched).

Every publisher and subscription of the nodes is made by :func:`create_publisher` or
:func:`create_subscription`, which let the user override its QoS with rclpy's standard
parameters ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` (``<topic>`` fully
qualified, e.g. ``/pose``; policies ``reliability``, ``history``, ``depth``, ``durability``).
"""

import copy
import time

from ofc_nodes.rclpy_compat import rcl_error_type
from ofc_nodes.spinning import STOP
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile,
                       ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions

# What rcl raises when a publish fails, for example when a KEEP_ALL writer is full.
RCLError = rcl_error_type()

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
# What the nodes subscribe with in real time: best effort matches both reliable and
# best-effort publishers (many drivers publish with rclpy's sensor-data QoS, which is best
# effort), and a late sample is worth nothing to a control loop. Depth 5 as sensor data.
REALTIME_SUBSCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                                       reliability=ReliabilityPolicy.BEST_EFFORT,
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
# So is the controller's tracking_start: a node that starts later still learns t = 0.
START_QOS = STOP_QOS


# The policies that a user may override per topic (rclpy's defaults, and the durability).
OVERRIDABLE = QoSOverridingOptions((QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH,
                                    QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY))


def stream_qos(clock_mode):
    """Return the publishers' QoS of the pose, estimate and torque streams for a clock mode."""
    return STREAM_QOS if clock_mode == 'lockstep' else REALTIME_QOS


def stream_subscription_qos(clock_mode):
    """Return the subscriptions' QoS of the streams: lockstep's, or best effort in real time."""
    return STREAM_QOS if clock_mode == 'lockstep' else REALTIME_SUBSCRIPTION_QOS


def create_publisher(node, message_type, topic, qos, managed=True):
    """
    Create a publisher whose QoS the ``qos_overrides`` parameters can change.

    On a lifecycle node it is a lifecycle publisher (publishing only while the node is active)
    if ``managed``; /diagnostics is not, so that an inactive node still reports.
    """
    make = node.create_lifecycle_publisher if managed and hasattr(
        node, 'create_lifecycle_publisher') else node.create_publisher
    # rclpy writes the overrides into the profile it is given: hand it a copy.
    return make(message_type, topic, copy.copy(qos), qos_overriding_options=OVERRIDABLE)


def create_subscription(node, message_type, topic, callback, qos, raw=False):
    """Create a subscription whose QoS the ``qos_overrides`` parameters can change."""
    return node.create_subscription(message_type, topic, callback, copy.copy(qos), raw=raw,
                                    qos_overriding_options=OVERRIDABLE)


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
        self.publisher = create_publisher(node, message_type, topic, qos)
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

    def wait_for_all_acked(self, timeout):
        """Wait at most ``timeout`` [s] until the reliable readers have every message."""
        return self.publisher.wait_for_all_acked(Duration(seconds=timeout))

    def _publish_after_waiting(self, message):
        give_up = time.monotonic() + self.patience
        while time.monotonic() < give_up and self.node.context.ok():
            if STOP.is_set():
                return  # Ctrl-C: the reader is gone or going, and so is this node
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
        # The wait is bounded in steady time, whatever clock the node runs on.
        self.steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.deadline = self.steady_clock.now().nanoseconds + int(timeout * 1e9)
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
        if self.steady_clock.now().nanoseconds > self.deadline:
            self.node.get_logger().warn(f'starting without all subscribers: {missing} '
                                        '(topic, matched, expected)')
            self.open = True
        return self.open

    def poll(self, callback, lockstep, period=0.01):
        """
        Call ``callback`` every ``period`` [s] (steady clock): in lockstep, or while shut.

        The node also calls it on every message. Lockstep needs the timer throughout (a
        period's clock or torque may come after the message that waits for it). In real time
        nothing waits once the gate is open: the timer would only wake the executor a hundred
        times a second for nothing (issue #19), so it goes then.

        Parameters
        ----------
        callback : callable
            What processes the pending messages; it checks :meth:`ready` itself.
        lockstep : bool
            Whether the node runs in lockstep.
        period : float
            Timer period [s].

        """
        timer = None

        def tick():
            callback()
            if not lockstep and self.ready():
                timer.cancel()  # a cancelled timer is not woken for

        timer = self.node.create_timer(period, tick, clock=self.steady_clock)

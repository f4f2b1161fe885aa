"""A node's health on ``/diagnostics``: input rates and ages, rejections, state."""

from collections import Counter
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ofc_nodes.qos import create_publisher
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile

# A node reports itself overloaded from this executor busy fraction, or when its diagnostics
# timer fires this many periods after the previous time.
OVERLOADED = 0.9
LATE = 1.5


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
        self.publisher = create_publisher(node, DiagnosticArray, '/diagnostics',
                                          QoSProfile(depth=10))
        self.counts = dict.fromkeys(inputs, 0)
        self.reported = dict(self.counts)
        self.last_arrival = dict.fromkeys(inputs)
        self.rejected = Counter()
        self.next_reject_log = 0.0
        self.values = {}
        self.state = ('starting', DiagnosticStatus.OK)
        self.period = period
        # Overload, seen from this timer: the CPU time of the thread that spins the node (the
        # timer runs there) per wall time, and how late the timer itself comes. Either way
        # the callbacks cannot keep up, and the middleware drops what waits for them.
        self.busy_since = (time.monotonic(), time.thread_time())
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
        """Count a rejected message, and log it (at most once a second)."""
        self.rejected[reason] += 1
        # Throttled here, not by rclpy: its logger finds its caller's frame on every call,
        # throttled or not (~250 us), which let a flood of junk starve the good input.
        now = time.monotonic()
        if now >= self.next_reject_log:
            self.next_reject_log = now + 1.0
            self.node.get_logger().warn(f'rejected: {reason} ({self.rejected[reason]} so far)')

    def set_state(self, text, level=DiagnosticStatus.OK):
        """Set the state line (for example the watchdog's) and its level."""
        if (text, level) != self.state:
            # rclpy wants one severity per logging call site, hence two calls.
            if level == DiagnosticStatus.OK:
                self.node.get_logger().info(f'state: {text}')
            else:
                self.node.get_logger().warn(f'state: {text}')
        self.state = (text, level)

    def _busy_fraction(self):
        """Return the executor thread's CPU time per wall time, and the wall time [s]."""
        wall, cpu = time.monotonic(), time.thread_time()
        last_wall, last_cpu = self.busy_since
        self.busy_since = (wall, cpu)
        interval = wall - last_wall
        return ((cpu - last_cpu) / interval if interval > 0.0 else 0.0), interval

    def publish(self):
        """Publish one DiagnosticArray."""
        text, level = self.state
        if level == DiagnosticStatus.OK and self.rejected:
            level = DiagnosticStatus.WARN
        busy, interval = self._busy_fraction()
        if busy >= OVERLOADED or interval > LATE * self.period:
            text = f'{text}; overloaded: executor busy {100.0 * busy:.0f} %, diagnostics ' \
                   f'{interval:.2f} s apart'
            level = max(level, DiagnosticStatus.WARN, key=ord)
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
        values.append(KeyValue(key='executor busy [%]', value=f'{100.0 * busy:.0f}'))
        for key, value in self.values.items():
            values.append(KeyValue(key=key, value=str(value)))
        status.values = values
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(array)

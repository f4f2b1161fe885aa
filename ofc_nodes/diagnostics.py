"""A node's health on ``/diagnostics``: input rates and ages, rejections, state."""

from collections import Counter
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ofc_nodes.qos import create_publisher
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile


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

"""
The latched emergency stop as a node sees it: pressed, released, or not known yet.

The stop (``emergency_stop``, ``std_msgs/Bool``, TRANSIENT_LOCAL) is latched so that a node
that starts while it is pressed still reads it. But reading it takes discovery: until the
node has matched the stop's publisher and received its state, it does not know whether the
stop is pressed. In that time it must act as if it were: a controller started (or restarted)
under a pressed stop otherwise sends tracking torque until the latched sample arrives.
"""

from ofc_nodes.qos import create_subscription, STOP_QOS
from ofc_nodes.topics import EMERGENCY_STOP_TOPIC
from rclpy.clock import Clock, ClockType
from std_msgs.msg import Bool

# Key of the stop's state in the node's /diagnostics values.
DIAGNOSTICS_KEY = 'emergency stop'


class LatchedStop:
    """
    The emergency stop's state, taken as pressed until it is known.

    It is known once a message came from the stop's publisher (its latched state), or once
    ``wait`` seconds (steady clock) have passed since start-up without one: the stop is then
    taken as released, with a warning and a line in /diagnostics that says whether any
    publisher was matched at all.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that subscribes.
    wait : float
        Longest wait for the latched state [s].
    diagnostics : ofc_nodes.diagnostics.NodeDiagnostics
        Where the state is reported (``emergency stop`` value).
    on_change : callable
        Called with ``pressed`` (bool) on every message, and with ``False`` when the wait
        ends without one.

    """

    def __init__(self, node, wait, diagnostics, on_change):
        self.node = node
        self.wait = wait
        self.diagnostics = diagnostics
        self.on_change = on_change
        self.pressed = True
        self.known = False
        self.assumed = False
        self.clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.deadline_ns = self.clock.now().nanoseconds + int(wait * 1e9)
        self.subscription = create_subscription(node, Bool, EMERGENCY_STOP_TOPIC,
                                                self._on_message, STOP_QOS)
        diagnostics.values[DIAGNOSTICS_KEY] = f'not known yet: taken as pressed for at ' \
                                              f'most {wait:g} s'
        if wait <= 0.0:
            self.poll()  # no wait: released from the start, and said so

    def _on_message(self, message):
        self.known, self.assumed = True, False
        self.pressed = bool(message.data)
        self.diagnostics.values[DIAGNOSTICS_KEY] = 'pressed' if self.pressed else 'released'
        self.on_change(self.pressed)

    def poll(self):
        """
        Return whether the state is known, ending the wait when it is over.

        Call it periodically (a watchdog timer): after a wait without a state it keeps the
        /diagnostics line saying how many publishers are matched.
        """
        if self.known and not self.assumed:
            return True
        publishers = self.subscription.get_publisher_count()
        reason = f'no state read in {self.wait:g} s from ' + (
            f'{publishers} matched publisher(s)' if publishers else 'any publisher (none '
            'matched)') + ': taken as released'
        if self.known:
            self.diagnostics.values[DIAGNOSTICS_KEY] = reason
            return True
        if self.clock.now().nanoseconds < self.deadline_ns:
            return False
        self.known, self.assumed, self.pressed = True, True, False
        self.diagnostics.values[DIAGNOSTICS_KEY] = reason
        self.node.get_logger().warn(f'emergency stop: {reason}')
        self.on_change(False)
        return True

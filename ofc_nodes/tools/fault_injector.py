"""
Fault injector: passes poses from ``pose_in`` to ``pose_out`` and breaks them on purpose.

For robustness tests of the loop (``ofc-loop --faults FILE``): it drops, duplicates, delays
(and so reorders) poses at random, cuts them off for a while, and at given times sends a NaN,
an infinite value, a zero quaternion, an absurd jump or a stamp far in the future. Times are
seconds since the first pose it receives. It is not part of a robot's control path.
"""

from dataclasses import dataclass
import heapq
import math
import random
import sys
import time

from geometry_msgs.msg import PoseStamped
from ofc_nodes.messages import stamp_to_ns
from ofc_nodes.parameters import ConfigurationError, declare, ParameterSpec
from ofc_nodes.qos import REALTIME_QOS
from ofc_nodes.spinning import spin_node
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter

FAULTS = ('nan', 'inf', 'zero_quaternion', 'jump', 'future')


def injector_specs():
    """
    Return the parameters of the fault injector.

    Each is read once, at start-up (``FaultInjector.__init__``), so each is read-only: a
    change at run time is refused with the reason instead of being taken and not used.
    """
    return [
        ParameterSpec('drop_probability', 0.0, 'probability of dropping each pose', '1', 0.0,
                      1.0, read_only=True),
        ParameterSpec('duplicate_probability', 0.0, 'probability of sending a pose twice',
                      '1', 0.0, 1.0, read_only=True),
        ParameterSpec('jitter_max', 0.0, 'each pose is delayed by a uniform time up to this',
                      's', 0.0, 10.0, read_only=True),
        ParameterSpec('dropout.start', -1.0, 'start of a dropout (negative: none)', 's',
                      -1.0, 1e6, read_only=True),
        ParameterSpec('dropout.duration', 0.0, 'length of the dropout', 's', 0.0, 1e6,
                      read_only=True),
        ParameterSpec('seed', 0, 'seed of the random faults', read_only=True),
    ] + [ParameterSpec(f'{fault}.times', Parameter.Type.DOUBLE_ARRAY, f'times at which the '
                       f'next pose carries the fault {fault}', 's', read_only=True)
         for fault in FAULTS]


@dataclass(frozen=True)
class InjectorConfig:
    """Validated configuration of the fault injector."""

    drop: float
    duplicate: float
    jitter: float
    dropout: tuple
    seed: int
    faults: tuple


def build_config(values):
    """Build the configuration of the fault injector."""
    start = values['dropout.start']
    dropout = (start, start + values['dropout.duration']) if start >= 0.0 else None
    faults = sorted((float(t), fault) for fault in FAULTS for t in values[f'{fault}.times'])
    return InjectorConfig(values['drop_probability'], values['duplicate_probability'],
                          values['jitter_max'], dropout, int(values['seed']), tuple(faults))


def corrupt(message, fault):
    """Return the pose message with one fault applied."""
    if fault == 'nan':
        message.pose.position.x = math.nan
    elif fault == 'inf':
        message.pose.position.y = math.inf
    elif fault == 'zero_quaternion':
        q = message.pose.orientation
        q.x = q.y = q.z = q.w = 0.0
    elif fault == 'jump':
        message.pose.position.x += 50.0
    elif fault == 'future':
        message.header.stamp.sec += 30
    return message


class FaultInjector(Node):
    """Pose relay with faults."""

    def __init__(self, args=None, **kwargs):
        super().__init__('fault_injector', **kwargs)
        try:
            self.config = build_config(declare(self, injector_specs(), args))
        except ValueError as error:
            raise ConfigurationError(str(error)) from None
        self.random = random.Random(self.config.seed)
        self.pending_faults = list(self.config.faults)
        self.first_ns = None
        self.queue = []
        self.sequence = 0
        self.injected = {}
        self.publisher = self.create_publisher(PoseStamped, 'pose_out', REALTIME_QOS)
        self.create_subscription(PoseStamped, 'pose_in', self._on_pose, REALTIME_QOS)
        self.create_timer(0.0005, self._release, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _count(self, what):
        self.injected[what] = self.injected.get(what, 0) + 1

    def _on_pose(self, message):
        stamp = stamp_to_ns(message.header.stamp)
        self.first_ns = stamp if self.first_ns is None else self.first_ns
        t = (stamp - self.first_ns) / 1e9
        config = self.config
        if config.dropout and config.dropout[0] <= t < config.dropout[1]:
            self._count('dropout')
            return
        if self.pending_faults and t >= self.pending_faults[0][0]:
            fault = self.pending_faults.pop(0)[1]
            self._count(fault)
            self.get_logger().info(f'injecting {fault} at t = {t:.3f} s')
            self.publisher.publish(corrupt(message, fault))
            return
        if self.random.random() < config.drop:
            self._count('dropped')
            return
        copies = 2 if self.random.random() < config.duplicate else 1
        for _ in range(copies):
            delay = self.random.uniform(0.0, config.jitter) if config.jitter else 0.0
            self.sequence += 1
            heapq.heappush(self.queue, (time.monotonic() + delay, self.sequence, message))
        self._release()

    def _release(self):
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            self.publisher.publish(heapq.heappop(self.queue)[2])

    def destroy_node(self):
        """Log what was injected."""
        self.get_logger().info(f'injected: {self.injected}')
        return super().destroy_node()


def main(args=None):
    """Run the fault injector node."""
    return spin_node(FaultInjector, args)


if __name__ == '__main__':
    sys.exit(main())

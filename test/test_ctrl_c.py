"""
Ctrl-C during a run (issue #20 C4): zero torque on the wire, no traceback, exit 0.

One real-time loop (plant simulator, observer, reference, as ``ros2 run`` starts them) runs for
the whole test; the controller is started, interrupted with SIGINT at a random moment after its
first tracking torque (seeded draws), and started again, 20 times. A probe in the test process
records what each controller publishes. Each one must exit 0, write no traceback and no FATAL
line, and leave zero torque as the last message on ``wheel_torque`` and on
``effort_controller/commands``. Then the three other nodes get one SIGINT each. Everything is
conditioned on messages and exits, with bounds that only a broken node reaches.
"""

import random
import signal
import sys
import time

from ofc_nodes.qos import STOP_QOS
from ofc_nodes.tools.processes import ProcessGroup
from ofc_robot.resources import resolve_config
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

pytestmark = pytest.mark.timeout(600)

PAPER_1 = str(resolve_config('paper_1'))
INTERRUPTS = 20
SEED = 20
# Longest random wait from the first tracking torque to the SIGINT [s].
LATEST = 0.5
# Bounds on any one wait [s]: generous, only hit when broken.
PATIENCE = 60.0
EXIT_PATIENCE = 20.0
# After an exit, what is still in flight has come once nothing arrived for this long [s].
QUIET = 0.3


def node_command(node):
    return [sys.executable, '-m', f'ofc_nodes.{node}', '--ros-args', '--params-file', PAPER_1,
            '-p', 'clock_mode:=realtime']


class Probe:
    """What the controllers publish, and the latched stop, released."""

    def __init__(self, context):
        self.node = rclpy.create_node('ctrl_c_probe', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.stamped, self.commands = [], []
        self.last_arrival = time.monotonic()
        self.node.create_subscription(JointState, 'wheel_torque',
                                      lambda m: self._add(self.stamped, m.effort), reliable)
        self.node.create_subscription(Float64MultiArray, 'effort_controller/commands',
                                      lambda m: self._add(self.commands, m.data), reliable)
        self.node.create_publisher(Bool, 'emergency_stop', STOP_QOS).publish(Bool(data=False))

    def _add(self, into, values):
        into.append(tuple(values))
        self.last_arrival = time.monotonic()

    def clear(self):
        self.stamped.clear()
        self.commands.clear()

    def spin_until(self, condition, timeout):
        deadline = time.monotonic() + timeout
        while not condition() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def tracking(self):
        return any(any(torque) for torque in self.stamped)

    def drain(self):
        """Take what is still in flight: until nothing came for QUIET seconds."""
        self.last_arrival = time.monotonic()
        self.spin_until(lambda: time.monotonic() - self.last_arrival > QUIET, PATIENCE)


def problems(process):
    """Return the stderr lines that a clean Ctrl-C must not write."""
    return [line for line in process.log_text('stderr').splitlines()
            if 'Traceback' in line or 'FATAL' in line]


def test_ctrl_c_at_random_moments_leaves_zero_torque_no_traceback_and_exit_0(
        ros_domain, tmp_path):
    draws = random.Random(SEED)
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    probe = Probe(context)
    try:
        with ProcessGroup(log_dir=tmp_path, wall_limit=540.0) as group:
            for node in ('plant_simulator', 'observer', 'reference'):
                group.start(node, node_command(node))
            outcomes = []
            for run in range(INTERRUPTS):
                probe.clear()
                controller = group.start(f'controller-{run}', node_command('controller'))
                assert probe.spin_until(probe.tracking, PATIENCE), controller.log_text()
                delay = draws.uniform(0.0, LATEST)
                probe.spin_until(lambda: False, delay)
                controller.send_signal(signal.SIGINT)
                code = controller.wait(EXIT_PATIENCE)
                probe.drain()
                outcomes.append({'run': run, 'delay': round(delay, 3), 'code': code,
                                 'problems': problems(controller),
                                 'last stamped': probe.stamped[-1:],
                                 'last command': probe.commands[-1:]})
            failed = [o for o in outcomes if o['code'] != 0 or o['problems']
                      or o['last stamped'] != [(0.0, 0.0)]
                      or o['last command'] != [(0.0, 0.0)]]
            assert failed == [], '\n'.join(map(str, failed))
            for name in ('reference', 'observer', 'plant_simulator'):
                group[name].send_signal(signal.SIGINT)
                assert group[name].wait(EXIT_PATIENCE) == 0, group[name].log_text()
                assert problems(group[name]) == [], name
    finally:
        probe.node.destroy_node()
        rclpy.try_shutdown(context=context)

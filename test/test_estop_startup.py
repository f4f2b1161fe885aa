"""
A controller or plant that starts while the latched emergency stop is pressed (issue #13.2).

Multi-process: a stop process latches ``emergency_stop = True``; a rig process feeds the node
under test (poses, estimates and a reference for the controller; effort commands for the plant)
and records everything it publishes. The stop process is frozen (SIGSTOP) while the node starts,
so the node cannot read the stop until the rig has seen a given number of its messages: every
one of them, and every one after the node has reported the stop as pressed, must be zero.
Everything is conditioned on counted messages, never on wall time.
"""

import json
import signal
import sys

from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup, ros_environment
from ofc_robot.resources import resolve_config
import pytest

pytestmark = pytest.mark.timeout(300)

PAPER_1 = str(resolve_config('paper_1'))
# Messages of the node under test that the rig takes while the stop cannot be read, and
# after the node has said that it read it.
WHILE_FROZEN = 40
AFTER_READ = 100
# Bound on any single wait for a process's output [s]: generous, only hit when broken.
PATIENCE = 90.0

STOP = """
import rclpy
from ofc_nodes.qos import STOP_QOS
from std_msgs.msg import Bool

rclpy.init()
node = rclpy.create_node('operator')
node.create_publisher(Bool, 'emergency_stop', STOP_QOS).publish(Bool(data=True))
print('pressed', flush=True)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""

RIG = """
import json
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from ofc_nodes.qos import LATCHED_QOS, REALTIME_QOS
from ofc_nodes.reference_message import to_payload
from ofc_nodes.wire import encode_estimate, encode_float64_array, encode_pose
from ofc_robot.reference import make_profile, VirtualRobot
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

target, after_read, limit = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rclpy.init()
node = rclpy.create_node('rig')
start_ns = node.get_clock().now().nanoseconds // 1_000_000 * 1_000_000
seen = []          # the largest |value| of each message of the node under test
read_at = [None]   # how many had come when the node first reported the stop as read
stop_line = ['']


def on_diagnostics(array):
    for status in array.status:
        if status.name == '/' + target:
            values = {kv.key: kv.value for kv in status.values}
            stop_line[0] = values.get('emergency stop', '')
            known = stop_line[0] == 'pressed' or 'released' in stop_line[0]
            if read_at[0] is None and known:
                read_at[0] = len(seen)


node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
if target == 'controller':
    pose = node.create_publisher(PoseStamped, 'pose', REALTIME_QOS)
    estimate = node.create_publisher(Odometry, 'state_estimate', REALTIME_QOS)
    reference = node.create_publisher(MultiDOFJointTrajectory, 'reference_trajectory',
                                      LATCHED_QOS)
    robot = VirtualRobot(make_profile({'type': 'line', 'speed': 0.5}), (0.0, 0.0, 0.0))
    times = [i * 20_000_000 for i in range(3000)]  # a minute of points
    reference.publish(to_payload(start_ns, times, [robot.sample(t / 1e9) for t in times],
                                 'odom'))
    node.create_subscription(JointState, 'wheel_torque',
                             lambda m: seen.append(max(map(abs, m.effort))), REALTIME_QOS)

    def feed():
        # The robot stands at the origin while the reference leaves it: the law wants torque.
        now = node.get_clock().now().nanoseconds
        pose.publish(encode_pose(now, 'odom', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
        estimate.publish(encode_estimate(now, 'odom', 'base_link',
                                         (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                                         (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
else:
    command = node.create_publisher(Float64MultiArray, 'effort_controller/commands',
                                    REALTIME_QOS)
    # At rest with zero torque the plant's true speeds stay exactly zero.
    node.create_subscription(Odometry, 'ground_truth/odom', lambda m: seen.append(max(
        abs(m.twist.twist.linear.x), abs(m.twist.twist.angular.z))), REALTIME_QOS)

    def feed():
        command.publish(encode_float64_array([50.0, 50.0]))
node.create_timer(0.005, feed)
executor = SingleThreadedExecutor()
executor.add_node(node)
print('rig ready', flush=True)
reported = 0
while len(seen) < limit and (read_at[0] is None or len(seen) < read_at[0] + after_read):
    executor.spin_once(timeout_sec=0.01)
    if len(seen) >= reported + 10:
        reported = len(seen) // 10 * 10
        print(f'seen {reported}', flush=True)
print('result ' + json.dumps({'seen': len(seen), 'read_at': read_at[0],
                              'stop_line': stop_line[0], 'largest': max(seen, default=None),
                              'nonzero': sum(1 for v in seen if v != 0.0),
                              'first_nonzero': next((i for i, v in enumerate(seen) if v),
                                                    None)}), flush=True)
"""


def python(code):
    return [sys.executable, '-c', code]


def node_command(target, *parameters):
    return [sys.executable, '-m', f'ofc_nodes.{target}', '--ros-args', '--params-file',
            PAPER_1, '-p', 'clock_mode:=realtime', '-p', 'rate_hz:=200.0',
            *sum((['-p', p] for p in parameters), [])]


def rig_result(rig):
    assert rig.wait_for_output('result ', PATIENCE), rig.log_text()
    line = next(x for x in rig.log_text('stdout').splitlines() if x.startswith('result '))
    return json.loads(line[len('result '):])


@pytest.mark.parametrize('target', ['controller', 'plant_simulator'])
def test_a_node_started_under_a_pressed_stop_sends_only_zero_until_it_reads_it(
        tmp_path, request, target):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    with ProcessGroup(tmp_path, env=env, wall_limit=240.0) as group:
        stop = group.start('stop', python(STOP))
        assert stop.wait_for_output('pressed', PATIENCE), stop.log_text()
        rig = group.start('rig', python(RIG) + [target, str(AFTER_READ), '5000'])
        assert rig.wait_for_output('rig ready', PATIENCE), rig.log_text()
        # Frozen, the stop's publisher can be neither discovered nor read.
        stop.send_signal(signal.SIGSTOP)
        try:
            group.start(target, node_command(target, 'emergency_stop.wait:=600.0'))
            frozen = rig.wait_for_output(f'seen {WHILE_FROZEN}', PATIENCE)
        finally:
            stop.send_signal(signal.SIGCONT)
        assert frozen, group[target].log_text() + rig.log_text()
        result = rig_result(rig)
    # Every message, before the stop was read and after: zero torque (at rest, zero speed).
    assert result['largest'] == 0.0 and result['nonzero'] == 0, result
    assert result['stop_line'] == 'pressed', result
    assert result['read_at'] >= WHILE_FROZEN, result
    assert result['seen'] >= result['read_at'] + AFTER_READ, result


def test_with_no_stop_publisher_the_controller_says_so_and_starts_after_the_wait(
        tmp_path, request):
    env = ros_environment(allocate_domain_id(request.node.nodeid))
    with ProcessGroup(tmp_path, env=env, wall_limit=240.0) as group:
        rig = group.start('rig', python(RIG) + ['controller', str(AFTER_READ), '5000'])
        assert rig.wait_for_output('rig ready', PATIENCE), rig.log_text()
        controller = group.start('controller',
                                 node_command('controller', 'emergency_stop.wait:=0.5'))
        result = rig_result(rig)
    assert 'none matched' in result['stop_line'], result
    assert 'taken as released' in result['stop_line'], result
    # Zero until the wait is over, then the law's torque (faded in).
    assert result['first_nonzero'] is not None and result['first_nonzero'] > 0, result
    assert 'emergency stop: no state read' in controller.log_text(), controller.log_text()

"""
Feed the controller or the plant simulator and record the size of everything it publishes.

Run by ``test_estop_startup.py``. For ``controller`` it publishes, at 200 Hz, a robot at rest at
the origin (pose and estimate) and latches a line reference leaving it, so that the law wants
torque, and records the largest |effort| of each ``wheel_torque``. For ``plant_simulator`` it
commands 50 N m on both wheels and records the largest true speed of each
``ground_truth/odom``. It notes, from ``/diagnostics``, how many messages had come when the
node first reported the stop as read, and stops after AFTER_READ more or LIMIT in all. It
prints ``seen N`` every 10 messages and, last, ``result {JSON}``. Usage:
``python estop_rig.py TARGET AFTER_READ LIMIT``.
"""

import json
import sys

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


def controller_feed(node, seen):
    """Latch a line reference, record the torques; return the feed of a robot at rest."""
    start_ns = node.get_clock().now().nanoseconds // 1_000_000 * 1_000_000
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
    return feed


def plant_feed(node, seen):
    """Record the plant's true speeds; return the feed of a 50 N m command on both wheels."""
    command = node.create_publisher(Float64MultiArray, 'effort_controller/commands',
                                    REALTIME_QOS)
    # At rest with zero torque the plant's true speeds stay exactly zero.
    node.create_subscription(Odometry, 'ground_truth/odom', lambda m: seen.append(max(
        abs(m.twist.twist.linear.x), abs(m.twist.twist.angular.z))), REALTIME_QOS)

    def feed():
        command.publish(encode_float64_array([50.0, 50.0]))
    return feed


def main(target, after_read, limit):
    rclpy.init()
    node = rclpy.create_node('rig')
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
    feed = (controller_feed if target == 'controller' else plant_feed)(node, seen)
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
    print('result ' + json.dumps({
        'seen': len(seen), 'read_at': read_at[0], 'stop_line': stop_line[0],
        'largest': max(seen, default=None), 'nonzero': sum(1 for v in seen if v != 0.0),
        'first_nonzero': next((i for i, v in enumerate(seen) if v), None)}), flush=True)


if __name__ == '__main__':
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))

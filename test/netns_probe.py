"""
Watch a real-time loop from the controller's side and write what it saw as JSON.

Run by ``test_two_hosts.py`` inside the controller's network namespace: it takes the robot's
``pose`` (across the link), the ``reference_trajectory`` and the controller's ``wheel_torque``,
and writes the position error of each pose against the reference at the pose's stamp, and every
torque with its arrival time, once it has the error of POSES poses, or after SECONDS. Usage:
``python netns_probe.py OUT.json SECONDS POSES``.
"""

import json
import math
import sys
import time

from geometry_msgs.msg import PoseStamped
from ofc_nodes.qos import LATCHED_QOS, REALTIME_QOS
from ofc_nodes.reference_buffer import ReferenceBuffer
from ofc_nodes.reference_message import from_payload
from ofc_nodes.wire import decode_joints, decode_pose
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory


def main(out_path, seconds, poses):
    rclpy.init()
    node = rclpy.create_node('netns_probe')
    reference = ReferenceBuffer()
    # Errors count from the first tracking torque: before it the nodes may still wait for the
    # emergency stop's state, for as long as a loaded start-up takes.
    seen = {'errors': [], 'torques': [], 'reference_start_ns': None, 'tracking': False}

    def on_reference(data):
        start_ns, times, samples, _ = from_payload(data)
        reference.add(start_ns, times, samples)
        seen['reference_start_ns'] = start_ns

    def on_pose(data):
        pose = decode_pose(data)
        point = reference.at(pose.stamp_ns)
        if point is not None and seen['tracking']:
            _, sample = point
            seen['errors'].append((pose.stamp_ns, math.hypot(pose.x - sample.x_d,
                                                             pose.y - sample.y_d)))

    def on_torque(data):
        message = decode_joints(data)
        seen['tracking'] = seen['tracking'] or any(message.effort)
        seen['torques'].append((message.stamp_ns, node.get_clock().now().nanoseconds,
                                *message.effort))

    node.create_subscription(MultiDOFJointTrajectory, 'reference_trajectory', on_reference,
                             LATCHED_QOS, raw=True)
    node.create_subscription(PoseStamped, 'pose', on_pose, REALTIME_QOS, raw=True)
    node.create_subscription(JointState, 'wheel_torque', on_torque, REALTIME_QOS, raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print('probe ready', flush=True)
    end = time.monotonic() + seconds
    reported = 0
    while time.monotonic() < end and len(seen['errors']) < poses:
        executor.spin_once(timeout_sec=0.05)
        if len(seen['errors']) // 100 > reported:
            reported = len(seen['errors']) // 100
            print(f'probe poses {reported * 100}', flush=True)
    with open(out_path, 'w') as out:
        json.dump(seen, out)
    print('probe done', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv[1], float(sys.argv[2]), int(sys.argv[3]))

"""
Count the loop's poses and torques (zero and non-zero) and write their stamps as JSON.

Run by ``test_transport_faults.py`` beside the four nodes: it prints
``poses P zeros Z nonzero N`` every 20 poses, and on SIGINT writes ``{'poses': [stamp_ns...],
'torques': [[stamp_ns, non-zero]...]}`` to OUT.json. Usage: ``python loop_watcher.py OUT.json``.
"""

import json
import sys

from geometry_msgs.msg import PoseStamped
from ofc_nodes.wire import decode_joints, decode_pose
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

# Deep: a late watcher loses nothing, so the gaps between stamps are the publishers'.
DEEP = QoSProfile(depth=10000, history=HistoryPolicy.KEEP_LAST,
                  reliability=ReliabilityPolicy.RELIABLE)


def main(out_path):
    rclpy.init()
    node = rclpy.create_node('watcher')
    poses, torques = [], []

    def on_pose(data):
        poses.append(decode_pose(data).stamp_ns)

    def on_torque(data):
        joints = decode_joints(data)
        torques.append((joints.stamp_ns, any(joints.effort)))

    node.create_subscription(PoseStamped, 'pose', on_pose, DEEP, raw=True)
    node.create_subscription(JointState, 'wheel_torque', on_torque, DEEP, raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print('watching', flush=True)
    reported = 0
    try:
        while True:
            executor.spin_once(timeout_sec=0.05)
            if len(poses) >= reported + 20:
                reported = len(poses)
                zeros = sum(1 for _, nonzero in torques if not nonzero)
                print(f'poses {len(poses)} zeros {zeros} nonzero {len(torques) - zeros}',
                      flush=True)
    except KeyboardInterrupt:
        pass
    with open(out_path, 'w') as out:
        json.dump({'poses': poses, 'torques': torques}, out)


if __name__ == '__main__':
    main(sys.argv[1])

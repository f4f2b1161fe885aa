"""
Latch ``emergency_stop = True`` and keep the publisher alive until interrupted.

Run by ``test_estop_startup.py``, which freezes it (SIGSTOP) while the node under test starts.
Usage: ``python estop_operator.py``.
"""

from ofc_nodes.qos import STOP_QOS
import rclpy
from std_msgs.msg import Bool


def main():
    rclpy.init()
    node = rclpy.create_node('operator')
    node.create_publisher(Bool, 'emergency_stop', STOP_QOS).publish(Bool(data=True))
    print('pressed', flush=True)
    try:
        rclpy.spin(node)
    except BaseException:
        # Stopped by the test (SIGINT, SIGTERM or a shut-down context): nothing to report.
        pass


if __name__ == '__main__':
    main()

"""
Subscribe to ``transport_probe`` and say ``heard all`` once every writer named was heard.

Run by ``test_transport_faults.py``, which kills it with SIGKILL once it has heard every writer
20 times, as the observer is killed while it receives. Usage:
``python transport_reader.py WRITER...``.
"""

import sys

from ofc_nodes.qos import REALTIME_SUBSCRIPTION_QOS
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

# Messages from each writer before the reader counts it as heard.
ENOUGH = 20


def main(writers):
    rclpy.init()
    node = rclpy.create_node('reader')
    heard = {}

    def on_message(message):
        heard[message.data] = heard.get(message.data, 0) + 1

    node.create_subscription(String, 'transport_probe', on_message, REALTIME_SUBSCRIPTION_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    waiting_for = set(writers)
    while True:
        executor.spin_once(timeout_sec=0.05)
        if waiting_for and all(heard.get(writer, 0) >= ENOUGH for writer in waiting_for):
            print('heard all', flush=True)
            waiting_for = set()


if __name__ == '__main__':
    main(sys.argv[1:])

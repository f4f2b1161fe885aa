"""
Take ``Float64MultiArray`` stream messages slowly and say whether all came, in order.

Run by ``test_backpressure.py``, in its own process as the recorder of ``ofc-loop`` is: it
sleeps SLEEP seconds in each callback, so the publisher runs a whole DDS history ahead of it,
until it has EXPECTED messages or SECONDS have passed, then prints
``received N in order True|False``. Usage:
``python slow_subscriber.py TOPIC EXPECTED SLEEP SECONDS``.
"""

import sys
import time

from ofc_nodes.qos import STREAM_QOS
from ofc_nodes.wire import decode_float64_array
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64MultiArray


def main(topic, expected, sleep, seconds):
    rclpy.init()
    node = rclpy.create_node('slow_subscriber')
    numbers = []

    def take(raw):
        numbers.append(int(decode_float64_array(raw)[0]))
        time.sleep(sleep)

    node.create_subscription(Float64MultiArray, topic, take, STREAM_QOS, raw=True)
    # A wait set, which sees any waiting message, rather than the EventsExecutor's counts.
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + seconds
    while len(numbers) < expected and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    in_order = numbers == list(range(len(numbers)))
    print(f'received {len(numbers)} in order {in_order}', flush=True)


if __name__ == '__main__':
    main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))

"""One node under test in its own context, with a probe node and a bounded executor."""

import gc

from ofc_nodes.qos import STREAM_QOS
from ofc_robot.resources import resolve_config
import rclpy
from rclpy.executors import SingleThreadedExecutor

PAPER_1 = str(resolve_config('paper_1'))


class Harness:
    """One node under test, a probe node that talks to it, and a bounded executor."""

    def __init__(self, node_class, overrides=None, params_file=PAPER_1):
        args = ['--ros-args']
        if params_file:
            args += ['--params-file', params_file]
        for name, value in (overrides or {}).items():
            args += ['-p', f'{name}:={value}']
        self.args = args
        self.context = rclpy.Context()
        rclpy.init(args=args, context=self.context)
        self.node = node_class(args=args, context=self.context)
        self.probe = rclpy.create_node('probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.received = {}

    def listen(self, message_type, topic, qos=STREAM_QOS):
        self.received[topic] = []
        self.probe.create_subscription(message_type, topic, self.received[topic].append, qos)

    def publisher(self, message_type, topic, qos=STREAM_QOS):
        return self.probe.create_publisher(message_type, topic, qos)

    def spin_until(self, condition, timeout=5.0):
        """Spin until ``condition()`` holds, for at most ``timeout`` seconds of spinning."""
        for _ in range(int(timeout / 0.01)):
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.context)
        # rclpy finalizes a node's rcl handle once nothing uses it, which may be at a later
        # garbage collection; until then its /rosout publisher stays registered under the
        # node's name, and its late removal takes the next same-named node's log lines with
        # it (rcl_logging_rosout keys its publishers by logger name). Finalize it now.
        gc.collect()

"""
A slow subscriber of a lockstep stream gets every message: the publisher waits for it.

Multi-process: the subscriber runs in its own process, as the recorder of ``ofc-loop`` does,
and takes each message slowly, so that the publisher runs a whole DDS history ahead of it.
With the KEEP_LAST history that the streams had before, the writer overwrote what the reader
had not taken yet and this subscriber lost most of the messages.
"""


from ofc_nodes.qos import RCLError, STREAM_QOS, StreamPublisher
from ofc_nodes.tools.discovery import wait_for_peers
from ofc_nodes.tools.processes import ManagedProcess, ros_environment
from ofc_nodes.wire import encode_float64_array
from programs import command
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64MultiArray

TOPIC = 'backpressure'
# More than a default Fast DDS writer history plus a reader history (5000 each) can hold.
MESSAGES = 12000


class FailingPublisher:
    """Stands in for an rclpy publisher whose writer is full for the first `failures` tries."""

    topic_name = '/full'

    def __init__(self, failures):
        self.failures = failures
        self.published = []

    def get_subscription_count(self):
        return 1

    def publish(self, message):
        if self.failures:
            self.failures -= 1
            raise RCLError('Failed to publish: cannot publish data')
        self.published.append(message)


@pytest.fixture
def node(ros_domain):
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    made = rclpy.create_node('publisher_under_test', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(made)  # wait_for_peers spins the node's executor
    yield made
    executor.shutdown()
    made.destroy_node()
    rclpy.try_shutdown(context=context)


def test_a_full_writer_is_tried_again_until_it_takes_the_message(node):
    stream = StreamPublisher(node, Float64MultiArray, TOPIC, STREAM_QOS)
    stream.publisher = FailingPublisher(failures=3)
    stream.publish(b'payload')
    assert stream.publisher.published == [b'payload']
    assert stream.waits == 3


def test_a_reader_that_never_takes_loses_the_message_loudly(node):
    stream = StreamPublisher(node, Float64MultiArray, TOPIC, STREAM_QOS, patience=0.05)
    stream.publisher = FailingPublisher(failures=10 ** 9)
    with pytest.raises(RuntimeError, match='no subscriber took a message for 0.05 s'):
        stream.publish(b'payload')
    assert stream.publisher.published == []


def test_a_slow_subscriber_in_another_process_gets_every_message(node, ros_domain, tmp_path):
    with ManagedProcess('slow_subscriber',
                        command('slow_subscriber', TOPIC, MESSAGES, 0.0003, 90),
                        env=ros_environment(ros_domain), log_dir=tmp_path,
                        wall_limit=120) as subscriber:
        stream = StreamPublisher(node, Float64MultiArray, TOPIC, STREAM_QOS)
        wait_for_peers(node, [stream.publisher], timeout=20.0)
        for number in range(MESSAGES):
            stream.publish(encode_float64_array([float(number), 0.0]))
        assert subscriber.wait(110) == 0, subscriber.log_text()
        output = subscriber.log_text('stdout')
    assert f'received {MESSAGES} in order True' in output, output

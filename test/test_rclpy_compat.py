"""The rclpy internals that ofc wraps (ofc_nodes/rclpy_compat.py) still work as ofc uses them."""

import pathlib
import time

from ofc_nodes.rclpy_compat import parameter_overrides, rcl_error_type, take_waiting
import pytest
import rclpy
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64


@pytest.fixture
def context(ros_domain):
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    yield context
    rclpy.try_shutdown(context=context)


def test_parameter_overrides_are_those_of_the_command_line_and_files(context, tmp_path):
    path = tmp_path / 'some.yaml'
    path.write_text('/**/node:\n  ros__parameters:\n    from_file: [1.5, 2.5]\n'
                    'other:\n  ros__parameters:\n    not_mine: 1\n')
    args = ['--ros-args', '--params-file', str(path), '-p', 'from_command_line:=7',
            '-p', 'text:=abc']
    node = rclpy.create_node('node', context=context, cli_args=args)
    try:
        assert parameter_overrides(node) == {'from_file': [1.5, 2.5], 'from_command_line': 7,
                                             'text': 'abc'}
        assert not node.has_parameter('from_file')  # reading them declares nothing
    finally:
        node.destroy_node()


def test_rcl_errors_are_of_the_wrapped_type(context):
    node = rclpy.create_node('node', context=context)
    try:
        error_type = rcl_error_type()
        assert issubclass(error_type, Exception)
        with pytest.raises(error_type):
            node.resolve_topic_name('not a topic name')
    finally:
        node.destroy_node()


def test_take_waiting_takes_every_waiting_message_in_order_without_spinning(context):
    node = rclpy.create_node('node', context=context)
    try:
        subscription = node.create_subscription(Float64, 'numbers', lambda m: None, 100,
                                                raw=True)
        publisher = node.create_publisher(Float64, 'numbers', 100)
        for _ in range(3000):  # bounded wait for the match (30 s)
            if publisher.get_subscription_count():
                break
            time.sleep(0.01)
        sent = [serialize_message(Float64(data=float(i))) for i in range(5)]
        for message in sent:
            publisher.publish(message)
        taken = []
        for _ in range(3000):
            taken += list(take_waiting(subscription))
            if len(taken) >= len(sent):
                break
            time.sleep(0.01)
        assert taken == sent
        assert list(take_waiting(subscription)) == []
        # With the time the middleware received each one: the system clock, between the
        # publication and the take (the recorder's log time in real time).
        before = time.time_ns()
        publisher.publish(sent[0])
        received = []
        for _ in range(3000):
            received += list(take_waiting(subscription, received=True))
            if received:
                break
            time.sleep(0.01)
        after = time.time_ns()
        assert [message for message, _ in received] == [sent[0]]
        assert before <= received[0][1] <= after, (before, received, after)
    finally:
        node.destroy_node()


@pytest.mark.parametrize('internal', ['rclpy.impl', '_parameter_overrides', '._parameters',
                                      'take_message', '_rclpy'])
def test_only_the_compat_module_touches_rclpy_internals(internal):
    package = pathlib.Path(__file__).resolve().parent.parent / 'ofc_nodes'
    users = [path.name for path in sorted(package.glob('*.py'))
             if path.name != 'rclpy_compat.py' and internal in path.read_text()]
    assert users == [], f'{internal} outside ofc_nodes/rclpy_compat.py'

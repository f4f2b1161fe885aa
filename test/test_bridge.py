"""
In-process tests of what a bridged robot relies on (issue #9).

The default clock mode, the reference's time origin (start modes, ``~/start``, ``~/reset``),
the controller's zero torque until the reference starts, and the QoS of every topic.
"""

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from node_harness import PAPER_1
import numpy as np
from ofc_nodes.controller import ControllerNode
from ofc_nodes.messages import ns_to_stamp
from ofc_nodes.observer import ObserverNode
from ofc_nodes.parameters import ConfigurationError, shared_specs
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.qos import LATCHED_QOS, REALTIME_SUBSCRIPTION_QOS, START_QOS, STREAM_QOS
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.reference_message import from_message, to_message
from ofc_robot.controller import control_law
import pytest
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import Trigger
from test_nodes import pose_message, SCENARIO, torque_message, wire_yaw
from trajectory_msgs.msg import MultiDOFJointTrajectory

# What a sensor driver publishes with: rclpy's sensor-data QoS (best effort, keep last 5).
BEST_EFFORT = qos_profile_sensor_data
# rclcpp::SystemDefaultsQoS, with which ros2_control's JointGroupEffortController subscribes
# to ~/commands: reliable, volatile, keep last.
EFFORT_CONTROLLER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.VOLATILE)


def call(h, service, timeout=5.0):
    """Call a ``std_srvs/Trigger`` service of the node under test; return the response."""
    client = h.probe.create_client(Trigger, service)
    assert h.spin_until(client.service_is_ready, timeout)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done, timeout)
    return future.result()


def now_ns(h):
    return h.probe.get_clock().now().nanoseconds


def starts(received):
    """Return the t = 0 of each received preview, and whether it had points."""
    return [(from_message(m)[0], bool(m.points)) for m in received]


# -- 9.1: the clock mode ----------------------------------------------------------------------
def test_real_time_is_the_default_clock_mode(harness):
    assert {s.name: s.default for s in shared_specs()}['clock_mode'] == 'realtime'
    for node_class in (ObserverNode, ControllerNode, ReferenceNode):
        h = harness(node_class)  # config/paper_1.yaml only, as a user starts it
        assert h.node.config.clock_mode == 'realtime'
        assert not h.node.get_parameter('use_sim_time').value


# -- 9.2: the time origin ---------------------------------------------------------------------
def test_controller_start_is_the_controllers_tracking_start(harness):
    h = harness(ReferenceNode)  # start_mode controller, the default
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    received = h.received['reference_trajectory']
    poses = h.publisher(PoseStamped, 'pose', BEST_EFFORT)
    announce = h.publisher(Header, 'tracking_start', START_QOS)
    assert h.spin_until(lambda: announce.get_subscription_count() == 1)
    stamp = now_ns(h) + 123_456_789
    poses.publish(pose_message(stamp - 10_000_000, -2.0, 2.0, -0.5))
    assert not h.spin_until(lambda: received, timeout=0.5), 'started on a pose'
    header = Header(frame_id='odom')
    header.stamp.sec, header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    announce.publish(header)
    assert h.spin_until(lambda: received)
    start = stamp // 1000 * 1000
    assert starts(received)[0] == (start, True)
    assert from_message(received[0])[1][0] == 0
    header.stamp.sec += 1
    announce.publish(header)
    assert not h.spin_until(lambda: starts(received)[-1][0] != start, timeout=0.5), \
        'a later tracking_start moved t = 0'
    response = call(h, '/reference/reset')
    assert not response.success and 'fixed' in response.message


def test_first_pose_start_is_the_stamp_of_the_first_valid_pose(harness):
    h = harness(ReferenceNode, {'start_mode': 'first_pose'})
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    received = h.received['reference_trajectory']
    poses = h.publisher(PoseStamped, 'pose', BEST_EFFORT)
    assert h.spin_until(lambda: poses.get_subscription_count() == 1)
    assert not h.spin_until(lambda: received, timeout=0.5), 'published before it started'
    stamp = now_ns(h) + 123_456_789
    wrong_frame = pose_message(stamp - 10_000_000, 0.0, 0.0, 0.0)
    wrong_frame.header.frame_id = 'map'
    poses.publish(wrong_frame)
    not_a_rotation = pose_message(stamp - 5_000_000, 0.0, 0.0, 0.0)
    not_a_rotation.pose.orientation.w = 0.0
    poses.publish(not_a_rotation)
    assert not h.spin_until(lambda: received, timeout=0.3), 'started on an invalid pose'
    poses.publish(pose_message(stamp, -2.0, 2.0, -0.5))
    assert h.spin_until(lambda: received)
    start = stamp // 1000 * 1000
    assert starts(received)[0] == (start, True)
    _, times, samples, _ = from_message(received[0])
    assert times[0] == 0
    expected = SCENARIO.make_reference().sample(0.0)
    np.testing.assert_allclose(samples[0], expected._replace(phi_d=wire_yaw(expected.phi_d)),
                               rtol=1e-15, atol=1e-15)
    poses.publish(pose_message(stamp + 10_000_000, -2.0, 2.0, -0.5))
    assert h.spin_until(lambda: len(received) >= 3, timeout=1.0)
    assert {s for s, _ in starts(received)} == {start}, 'a later pose moved t = 0'
    # ~/reset: an empty preview that clears the controllers, then the next pose starts it.
    response = call(h, '/reference/reset')
    assert response.success, response.message
    assert h.spin_until(lambda: starts(received)[-1] == (start + 1, False))
    count = len(received)
    assert not h.spin_until(lambda: len(received) > count, timeout=0.5)
    later = now_ns(h) + 100_000_000  # within max_future_stamp of the clock, after stamp
    poses.publish(pose_message(later, -1.0, 2.0, -0.5))
    assert h.spin_until(lambda: len(received) > count)
    assert starts(received)[count] == (later // 1000 * 1000, True)
    assert not call(h, '/reference/start').success  # not the service mode


def test_start_time_start_is_the_given_time(harness):
    h = harness(ReferenceNode, {'start_mode': 'start_time', 'start_time': 1797000000.123456})
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    received = h.received['reference_trajectory']
    assert h.spin_until(lambda: received)
    assert starts(received)[0] == (1797000000_123456000, True)
    response = call(h, '/reference/reset')
    assert not response.success and 'fixed' in response.message
    assert not call(h, '/reference/start').success


@pytest.mark.parametrize('overrides, reason', [
    ({'start_time': 1797000000.0}, 'start_time'),
    ({'start_mode': 'start_time'}, 'start_time'),
    ({'start_mode': 'when_ready'}, 'start_mode'),
])
def test_an_inconsistent_start_stops_the_reference(harness, overrides, reason):
    with pytest.raises(ConfigurationError, match=reason):
        harness(ReferenceNode, overrides)


def test_service_start_is_the_call_and_reset_waits_for_the_next(harness):
    h = harness(ReferenceNode, {'start_mode': 'service'})
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    received = h.received['reference_trajectory']
    poses = h.publisher(PoseStamped, 'pose', BEST_EFFORT)
    poses.publish(pose_message(now_ns(h), -2.0, 2.0, -0.5))  # no start on a pose here
    assert not h.spin_until(lambda: received, timeout=0.5)
    before = now_ns(h)
    response = call(h, '/reference/start')
    after = now_ns(h)
    assert response.success, response.message
    assert h.spin_until(lambda: received)
    start = starts(received)[0][0]
    assert before // 1000 * 1000 <= start <= after and start % 1000 == 0
    assert not call(h, '/reference/start').success  # started already
    assert call(h, '/reference/reset').success
    assert h.spin_until(lambda: starts(received)[-1] == (start + 1, False))
    count = len(received)
    assert not h.spin_until(lambda: len(received) > count, timeout=0.5)
    assert call(h, '/reference/start').success
    assert h.spin_until(lambda: len(received) > count)
    assert starts(received)[count][0] > start


def test_lockstep_first_pose_start_is_the_plants_zero(harness):
    h = harness(ReferenceNode, {'clock_mode': 'lockstep', 'use_sim_time': 'true'})
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    received = h.received['reference_trajectory']
    assert h.spin_until(lambda: received)
    assert starts(received)[0] == (0, True)
    assert h.probe.get_publishers_info_by_topic('/pose') == []
    assert not call(h, '/reference/reset').success


def test_controller_sends_zero_torque_until_the_reference_starts(harness):
    # The law as printed, at the pose's stamp: what is checked is the start, not the scheme
    # (test_sampled_nodes checks the midpoint scheme against the library).
    h = harness(ControllerNode, {'emergency_stop.wait': 0.0, 'sampling_scheme': 'zoh',
                                 'latency_compensation': False})
    h.listen(JointState, 'wheel_torque', BEST_EFFORT)
    commands = []
    h.probe.create_subscription(Float64MultiArray, 'effort_controller/commands',
                                commands.append, EFFORT_CONTROLLER_QOS)
    torques = h.received['wheel_torque']
    poses = h.publisher(PoseStamped, 'pose', BEST_EFFORT)
    estimates = h.publisher(Odometry, 'state_estimate', BEST_EFFORT)
    reference = h.publisher(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    assert h.spin_until(lambda: poses.get_subscription_count() and
                        estimates.get_subscription_count() and
                        h.node.command_publisher.get_subscription_count())
    eta = (-2.0, 2.0, -0.5)

    def measure(stamp):
        poses.publish(pose_message(stamp, *eta))
        estimate = Odometry()
        estimate.header.stamp = ns_to_stamp(stamp)
        estimates.publish(estimate)

    stamp = now_ns(h)
    measure(stamp)
    assert h.spin_until(lambda: torques and commands)
    assert list(torques[0].effort) == [0.0, 0.0] and list(commands[0].data) == [0.0, 0.0]
    assert torques[0].header.stamp == ns_to_stamp(stamp)
    # The reference starts at the next pose: its torque is the law's, without a ramp.
    robot = SCENARIO.make_reference()
    start = stamp + 10_000_000
    times = [i * 10_000_000 for i in range(50)]
    reference.publish(to_message(start, times, [robot.sample(t / 1e9) for t in times], 'odom'))
    assert h.spin_until(lambda: h.node.reference.stamps)
    measure(start)
    assert h.spin_until(lambda: len(commands) >= 2 and len(torques) >= 2)
    sample = robot.sample(0.0)
    expected = control_law(0.0, eta[:2] + (wire_yaw(eta[2]),), 0.0, 0.0,
                           sample._replace(phi_d=wire_yaw(sample.phi_d)),
                           SCENARIO.controller_gains, SCENARIO.make_model())
    np.testing.assert_allclose(commands[-1].data, (expected.tau_1, expected.tau_2), rtol=1e-12)


# -- 9.3: QoS -----------------------------------------------------------------------------
@pytest.mark.parametrize('qos', [BEST_EFFORT, STREAM_QOS], ids=['best_effort', 'reliable'])
def test_real_time_inputs_take_best_effort_and_reliable_publishers(harness, qos):
    h = harness(ObserverNode)
    h.listen(Odometry, 'state_estimate', BEST_EFFORT)
    poses = h.publisher(PoseStamped, 'pose', qos)
    torques = h.publisher(JointState, 'wheel_torque', qos)
    assert h.spin_until(lambda: poses.get_subscription_count() == 1 and
                        torques.get_subscription_count() == 1)
    estimates = h.received['state_estimate']
    stamp = now_ns(h)
    poses.publish(pose_message(stamp, -2.0, 2.0, -0.5))
    assert h.spin_until(lambda: estimates)
    torques.publish(torque_message(stamp, (1.0, 2.0)))
    assert h.spin_until(lambda: h.node.diagnostics.counts['wheel_torque'] == 1)


INPUTS = [(ObserverNode, '/pose'), (ObserverNode, '/wheel_torque'), (ControllerNode, '/pose'),
          (ControllerNode, '/state_estimate'), (PlantSimulator, '/effort_controller/commands'),
          (PlantSimulator, '/wheel_torque'), (ReferenceNode, '/pose')]


@pytest.mark.parametrize('node_class, topic', INPUTS)
def test_real_time_inputs_are_best_effort(harness, node_class, topic):
    # The plant takes the array (as ros2_control does) only when told to; the reference reads
    # the poses with start_mode first_pose only.
    h = harness(node_class, {'command_input': 'array'} if topic.endswith('commands') else
                {'start_mode': 'first_pose'} if node_class is ReferenceNode else {})
    assert endpoint_qos(h, topic, 'subscription').reliability == ReliabilityPolicy.BEST_EFFORT
    own = own_qos(h, topic, 'subscription')  # history and depth are not in the graph
    assert own.history == HistoryPolicy.KEEP_LAST and own.depth == 5


# Lockstep's reference reads no pose, and its plant takes the stamped torque only.
@pytest.mark.parametrize('node_class, topic', INPUTS[:4] + INPUTS[5:6])
def test_lockstep_inputs_stay_reliable_and_keep_all(harness, node_class, topic):
    h = harness(node_class, {'clock_mode': 'lockstep', 'use_sim_time': 'true'})
    assert endpoint_qos(h, topic, 'subscription').reliability == ReliabilityPolicy.RELIABLE
    assert own_qos(h, topic, 'subscription').history == HistoryPolicy.KEEP_ALL


def own_qos(h, topic, kind):
    """Return the QoS with which the node under test made its endpoint on ``topic``."""
    entities = h.node.subscriptions if kind == 'subscription' else h.node.publishers
    found = [e.qos_profile for e in entities if e.topic_name == topic]
    assert len(found) == 1, (topic, kind, found)
    return found[0]


def endpoints(h, topic, kind):
    getter = h.probe.get_subscriptions_info_by_topic if kind == 'subscription' else \
        h.probe.get_publishers_info_by_topic
    h.spin_until(lambda: [i for i in getter(topic) if i.node_name == h.node.get_name()], 2.0)
    return [i for i in getter(topic) if i.node_name == h.node.get_name()]


def endpoint_qos(h, topic, kind):
    """Return the QoS of the node's endpoint on ``topic`` as its peers see it."""
    infos = endpoints(h, topic, kind)
    assert len(infos) == 1, (topic, kind, infos)
    return infos[0].qos_profile


def test_every_topic_qos_can_be_overridden_with_rclpy_parameters(harness):
    h = harness(ControllerNode, {
        'qos_overrides./pose.subscription.reliability': 'reliable',
        'qos_overrides./pose.subscription.depth': 7,
        'qos_overrides./effort_controller/commands.publisher.reliability': 'best_effort',
        'qos_overrides./reference_trajectory.subscription.durability': 'volatile'})
    assert endpoint_qos(h, '/pose', 'subscription').reliability == \
        ReliabilityPolicy.RELIABLE
    assert own_qos(h, '/pose', 'subscription').depth == 7
    command = endpoint_qos(h, '/effort_controller/commands', 'publisher')
    assert command.reliability == ReliabilityPolicy.BEST_EFFORT
    reference = endpoint_qos(h, '/reference_trajectory', 'subscription')
    assert reference.durability == DurabilityPolicy.VOLATILE
    # The override changed this node's copy, not the shared profile.
    assert REALTIME_SUBSCRIPTION_QOS.reliability == ReliabilityPolicy.BEST_EFFORT
    assert REALTIME_SUBSCRIPTION_QOS.depth == 5
    # A best-effort pose source no longer connects, as the user asked.
    poses = h.publisher(PoseStamped, 'pose', BEST_EFFORT)
    assert not h.spin_until(lambda: poses.get_subscription_count(), timeout=0.5)
    # Each stream's parameters are declared, read-only, as rclpy documents them (public API:
    # has_parameter and describe_parameter, not the node's private table).
    names = [f'qos_overrides.{topic}.subscription.reliability' for topic in
             ('/pose', '/state_estimate', '/reference_trajectory', '/emergency_stop')]
    names += [f'qos_overrides.{topic}.publisher.history' for topic in
              ('/effort_controller/commands', '/wheel_torque')]
    for name in names:
        assert h.node.has_parameter(name), name
        assert h.node.describe_parameter(name).read_only, name


def test_the_torque_command_connects_to_an_effort_controller(harness):
    h = harness(ControllerNode)
    commands = []
    subscription = h.probe.create_subscription(
        Float64MultiArray, 'effort_controller/commands', commands.append,
        EFFORT_CONTROLLER_QOS)
    assert h.spin_until(lambda: h.node.command_publisher.get_subscription_count() == 1)
    assert subscription.get_publisher_count() == 1
    command = endpoint_qos(h, '/effort_controller/commands', 'publisher')
    assert command.reliability == ReliabilityPolicy.RELIABLE
    assert command.durability == DurabilityPolicy.VOLATILE


def test_qos_overrides_in_a_parameter_file_as_docs_interfaces_shows(harness, tmp_path):
    path = tmp_path / 'qos.yaml'
    path.write_text(open(PAPER_1).read() + '/**/controller:\n  ros__parameters:\n'
                    '    qos_overrides:\n      /pose:\n        subscription:\n'
                    '          reliability: reliable\n')
    h = harness(ControllerNode, params_file=str(path))
    assert endpoint_qos(h, '/pose', 'subscription').reliability == ReliabilityPolicy.RELIABLE
    assert h.node.config.gains.c1 == 2.0  # the scenario's own parameters still apply

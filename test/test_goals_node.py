"""In-process tests of the reference node's goals: goal_pose, path, ~/cancel and refusals."""

import json
import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from ofc_nodes.messages import ns_to_stamp, yaw_to_quaternion
from ofc_nodes.qos import LATCHED_QOS, STOP_QOS
from ofc_nodes.reference import GOAL_QOS, ReferenceNode
from ofc_nodes.reference_message import from_message
from ofc_robot.scenario import scenario_from_parameters
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
import yaml

# Every status, not only the newest that the latched topic keeps.
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
LOCKSTEP = {'clock_mode': 'lockstep', 'use_sim_time': 'true', 'horizon': 0.2}
GOALS = {'/**/reference': {'ros__parameters': {'profile': {'type': 'goals'}}}}


@pytest.fixture
def goals_node(harness, tmp_path):
    """Return a harness of a reference with profile.type goals, in lockstep at sim time 0."""
    path = tmp_path / 'goals.yaml'
    path.write_text(yaml.safe_dump(GOALS))
    h = harness(ReferenceNode, LOCKSTEP, params_file=str(path))
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    h.listen(String, 'goal_status', STATUS_QOS)
    h.listen(Path, 'planned_path', STOP_QOS)
    h.goal = h.publisher(PoseStamped, 'goal_pose', GOAL_QOS)
    h.path = h.publisher(Path, 'path', GOAL_QOS)
    h.clock = h.publisher(Clock, '/clock', GOAL_QOS)
    assert h.spin_until(lambda: h.received['reference_trajectory'])
    return h


def library_timeline():
    """Return the library's timeline of the same file, as ofc-sim builds it."""
    return scenario_from_parameters(GOALS).make_reference().timeline


def pose(x, y, yaw, frame='odom'):
    message = PoseStamped()
    message.header.frame_id = frame
    # RViz stamps a goal with system time, even under sim time: any stamp is taken.
    message.header.stamp = ns_to_stamp(1_798_000_000_123_456_789)
    message.pose.position.x, message.pose.position.y = float(x), float(y)
    q = message.pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(yaw)
    return message


def path_message(points, frame='odom'):
    message = Path()
    message.header.frame_id = frame
    message.poses = [pose(*point, frame='') for point in points]
    return message


def statuses(h):
    return [json.loads(m.data) for m in h.received['goal_status']]


def send(h, publisher, message):
    """Publish once the node matched, and return the status that answers it."""
    before = len(h.received['goal_status'])
    assert h.spin_until(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(message)
    kind = 'path' if isinstance(message, Path) else 'goal'
    assert h.spin_until(lambda: len(h.received['goal_status']) > before
                        and statuses(h)[-1]['request'] == kind
                        and statuses(h)[-1]['state'] != 'planning')
    return statuses(h)[-1]


def set_time(h, seconds):
    nanoseconds = int(round(seconds * 1e9))
    h.clock.publish(Clock(clock=Time(sec=nanoseconds // 10 ** 9, nanosec=nanoseconds % 10 ** 9)))
    assert h.spin_until(lambda: h.node.get_clock().now().nanoseconds == nanoseconds)


def newest_points(h):
    """Return ``{time_ns: sample}`` of every preview, newer ones over older ones."""
    points = {}
    for message in h.received['reference_trajectory']:
        _, times, samples, _ = from_message(message)
        points.update(zip(times, samples))
    return points


def test_a_goal_from_rviz_is_planned_as_in_the_library(goals_node):
    h = goals_node
    status = send(h, h.goal, pose(1.5, -0.5, 1.0))
    assert status['state'] == 'tracking' and status['request'] == 'goal'
    assert status['goal'] == pytest.approx([1.5, -0.5, 1.0], abs=1e-9)
    assert status['time_to_arrival'] > 1.0
    timeline = library_timeline()
    assert timeline.goal(0.005, (1.5, -0.5, 1.0)).accepted  # the first point after now
    points = newest_points(h)
    assert len(points) > 10
    for time_ns, sample in points.items():
        expected = timeline.sample(time_ns / 1e9)
        assert sample.x_d == pytest.approx(expected.x_d, abs=1e-12)
        assert sample.v_d == pytest.approx(expected.v_d, abs=1e-12)
        assert sample.w_d == pytest.approx(expected.w_d, abs=1e-12)
    assert h.spin_until(lambda: h.received['planned_path'])
    last = h.received['planned_path'][-1].poses[-1].pose.position
    assert (last.x, last.y) == pytest.approx((1.5, -0.5), abs=1e-9)


def test_a_path_is_followed_to_its_last_pose(goals_node):
    h = goals_node
    status = send(h, h.path, path_message([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0),
                                           (2.0, 1.0, 0.0)]))
    assert status['state'] == 'tracking' and status['request'] == 'path'
    assert status['goal'][:2] == pytest.approx([2.0, 1.0], abs=1e-9)


def test_a_new_goal_while_moving_replans_continuously(goals_node):
    h = goals_node
    send(h, h.goal, pose(3.0, 0.0, 0.0))
    set_time(h, 2.0)
    status = send(h, h.goal, pose(1.0, 1.5, math.pi / 2))
    assert status['state'] == 'tracking'
    assert status['goal'][:2] == pytest.approx((1.0, 1.5), abs=1e-9)
    old = library_timeline()
    assert old.goal(0.005, (3.0, 0.0, 0.0)).accepted
    assert old.sample(2.0).v_d > 0.1
    # The switch lies on the first preview point after now (2 s): up to it the plan is the
    # old one, and from it position, heading, v_d, v_d_dot and w_d go on continuously.
    timeline = h.node.config.robot.timeline
    assert timeline.sample(2.0) == old.sample(2.0)
    switch = newest_points(h)[2_005_000_000]
    for name in ('x_d', 'y_d', 'v_d', 'v_d_dot', 'w_d'):
        assert abs(getattr(switch, name) - getattr(old.sample(2.005), name)) <= 1e-6, name
    assert timeline.pose(5.0) != pytest.approx(old.pose(5.0), abs=0.1)


def test_cancel_stops_smoothly_where_the_reference_is(goals_node):
    h = goals_node
    send(h, h.goal, pose(3.0, 0.0, 0.0))
    set_time(h, 2.0)
    v_before = h.node.config.robot.sample(2.005).v_d  # at the switch, on the old plan
    client = h.probe.create_client(Trigger, 'reference/cancel')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done)
    assert future.result().success, future.result().message
    assert h.spin_until(lambda: statuses(h)[-1]['state'] == 'cancelled')
    robot = h.node.config.robot
    assert robot.sample(2.005).v_d == pytest.approx(v_before, abs=1e-9)
    end = 2.005 + robot.status(2.005).time_to_arrival
    assert robot.sample(end + 1.0).v_d == 0.0
    # Stopped short of the goal, along the plan, not a jump.
    assert robot.sample(2.0).x_d < robot.sample(end + 1.0).x_d < 3.0


@pytest.mark.parametrize('message, reason', [
    (lambda: pose(math.nan, 0.0, 0.0), 'finite'),
    (lambda: pose(1.0, 0.0, 0.0, frame='map'), "frame 'map', not odom_frame 'odom'"),
    (lambda: pose(80.0, 0.0, 0.0), 'max_goal_distance'),
    (lambda: path_message([(1.0, 0.0, 0.0)]), 'at least two points'),
    (lambda: path_message([(0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)]),
     'repeats a point'),
])
def test_a_bad_goal_is_refused_with_its_reason_and_the_plan_goes_on(
        goals_node, message, reason):
    h = goals_node
    send(h, h.goal, pose(2.0, 1.0, 0.5))
    set_time(h, 1.0)
    timeline = h.node.config.robot.timeline
    before = timeline.status(1.0)
    sent = message()
    status = send(h, h.path if isinstance(sent, Path) else h.goal, sent)
    assert status['state'] == 'failed' and reason in status['reason']
    after = timeline.status(1.0)
    assert (after.state, after.goal, after.time_to_arrival) == \
        (before.state, before.goal, before.time_to_arrival) == \
        ('tracking', before.goal, before.time_to_arrival)
    assert h.node.diagnostics.values['last refusal'] == status['reason']


def test_recovery_replans_from_a_displaced_robot_at_rest(harness, tmp_path):
    document = {'/**/reference': {'ros__parameters': {
        'profile': {'type': 'goals'}, 'recovery': {'enabled': True}}}}
    path = tmp_path / 'recovery.yaml'
    path.write_text(yaml.safe_dump(document))
    h = harness(ReferenceNode, LOCKSTEP, params_file=str(path))
    h.listen(String, 'goal_status', STATUS_QOS)
    clock = h.publisher(Clock, '/clock', GOAL_QOS)
    h.clock = clock
    poses = h.publisher(PoseStamped, 'pose')
    assert h.spin_until(lambda: poses.get_subscription_count() > 0)
    assert h.node._request('goal', (0.5, 0.0, 0.0)).accepted
    robot = h.node.config.robot
    # At rest on the goal for longer than settle_time, then pushed 0.3 m sideways.
    now = math.ceil(0.005 + robot.status(0.005).time_to_arrival + 1.5)
    set_time(h, now)
    pushed = pose(0.5, 0.3, 0.0)
    pushed.header.stamp = ns_to_stamp(now * 10 ** 9)
    poses.publish(pushed)
    assert h.spin_until(lambda: statuses(h) and statuses(h)[-1]['request'] == 'recovery')
    status = statuses(h)[-1]
    assert status['state'] == 'tracking' and status['goal'][:2] == pytest.approx([0.5, 0.0])
    # The new plan starts on the robot, at rest, and ends on the goal.
    switch = now + 0.005
    assert robot.sample(switch).y_d == pytest.approx(0.3, abs=1e-9)
    assert robot.sample(switch).v_d == 0.0
    end = switch + robot.status(switch).time_to_arrival
    assert robot.pose(end) == pytest.approx((0.5, 0.0, 0.0), abs=1e-9)


def test_a_goal_to_a_profile_that_is_not_goals_is_refused(harness):
    h = harness(ReferenceNode, LOCKSTEP)
    assert not h.node.config.planned
    assert h.node._request('goal', (1.0, 0.0, 0.0)) is None
    assert 'profile.type is tanh_stop, not goals' in h.node.diagnostics.values['last refusal']


def crashed_record(harness, tmp_path):
    """Run a reference that takes a goal, and return its record as a kill -9 leaves it."""
    record = tmp_path / 'record.json'
    path = tmp_path / 'goals.yaml'
    path.write_text(yaml.safe_dump(GOALS))
    overrides = {**LOCKSTEP, 'resume.file': str(record)}
    first = harness(ReferenceNode, overrides, params_file=str(path))
    assert first.node._request('goal', (3.0, 1.0, 0.0)).accepted
    text = record.read_text()
    first.close()
    # A clean exit deletes the record; a kill -9 leaves it as it was.
    assert not record.exists()
    record.write_text(text)
    return str(path), overrides, first.node.config.robot


@pytest.mark.parametrize('where, resumed', [('on the plan', True), ('at the start', False)])
def test_a_restarted_reference_resumes_only_a_plan_the_robot_is_on(
        harness, tmp_path, where, resumed):
    params_file, overrides, before = crashed_record(harness, tmp_path)
    h = harness(ReferenceNode, overrides, params_file=params_file)
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    assert h.node.start_ns is None  # it waits for a pose to decide
    poses = h.publisher(PoseStamped, 'pose')
    assert h.spin_until(lambda: poses.get_subscription_count() > 0)
    robot = before.sample(4.0) if resumed else before.sample(0.0)
    message = pose(robot.x_d + 0.01, robot.y_d, robot.phi_d)
    message.header.stamp = ns_to_stamp(4_000_000_000)
    poses.publish(message)
    assert h.spin_until(lambda: h.node.start_ns is not None)
    assert h.node.start_ns == 0
    timeline = h.node.config.robot
    if resumed:
        # The same plan, not its start again: the goal accepted before the crash goes on.
        for t in (0.0, 2.0, 4.0, 6.0):
            assert timeline.sample(t) == before.sample(t)
        assert timeline.status(4.0).goal == before.status(4.0).goal
    else:
        assert timeline.status(4.0).state == 'idle'

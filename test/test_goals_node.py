"""In-process tests of the reference node's goals: goal_pose, path, ~/cancel and refusals."""

import json
import math
import pathlib
import threading
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from ofc_nodes import reference as reference_module
from ofc_nodes.messages import ns_to_stamp, yaw_to_quaternion
from ofc_nodes.parameters import ConfigurationError
from ofc_nodes.qos import LATCHED_QOS, STOP_QOS
from ofc_nodes.reference import GOAL_QOS, ReferenceNode
from ofc_nodes.reference_message import from_message
from ofc_robot.resources import source_config_dir
from ofc_robot.scenario import scenario_from_parameters
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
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
CONFIG = source_config_dir()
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
    # Not the all-zero orientation of a planner that leaves them out: a NaN is refused.
    (lambda: path_message([(0.5, 0.0, 0.0), (1.0, 0.0, math.nan)]), 'is not finite'),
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
    stamps = [now * 10 ** 9]

    def measured(x, y):
        message = pose(x, y, 0.0)
        stamps.append(stamps[-1] + 10 ** 6)
        message.header.stamp = ns_to_stamp(stamps[-1])
        poses.publish(message)

    # One pose far off (beyond max_pose_jump) is rejected by the pose checks, and single
    # poses off by 0.3 m between poses on the goal are not a push: no recovery.
    measured(0.5, 0.0)
    measured(0.5, 2.8)
    for _ in range(3):
        measured(0.5, 0.3)
        measured(0.5, 0.0)
    assert h.spin_until(lambda: h.node.diagnostics.rejected['pose jump'] == 1)
    assert h.spin_until(lambda: h.node.guard.last[0] == stamps[-1])
    assert [kind for _, kind, _ in h.node.requests] == ['goal']
    # A displacement on recovery.confirmations poses in a row is.
    for _ in range(h.node.config.recovery_confirmations):
        measured(0.5, 0.3)
    assert h.spin_until(lambda: statuses(h) and statuses(h)[-1]['request'] == 'recovery'
                        and statuses(h)[-1]['state'] != 'planning')
    status = statuses(h)[-1]
    assert status['state'] == 'tracking' and status['goal'][:2] == pytest.approx([0.5, 0.0])
    # The new plan starts on the robot, at rest, and ends on the goal.
    switch = now + 0.005
    assert robot.sample(switch).y_d == pytest.approx(0.3, abs=1e-9)
    assert robot.sample(switch).v_d == 0.0
    end = switch + robot.status(switch).time_to_arrival
    assert robot.pose(end) == pytest.approx((0.5, 0.0, 0.0), abs=1e-9)


def test_a_goal_to_a_profile_that_is_not_goals_is_refused(harness):
    # Refused with the reason, not lost on a topic that nobody reads.
    h = harness(ReferenceNode, LOCKSTEP)
    assert not h.node.config.planned
    goal = h.publisher(PoseStamped, 'goal_pose', GOAL_QOS)
    assert h.spin_until(lambda: goal.get_subscription_count() > 0)
    goal.publish(pose(1.0, 0.0, 0.0))
    assert h.spin_until(lambda: 'last refusal' in h.node.diagnostics.values)
    reason = h.node.diagnostics.values['last refusal']
    assert reason == 'goal refused: profile.type is tanh_stop, not goals'
    response = call(h, 'cancel')
    assert not response.success
    assert response.message == 'cancel refused: profile.type is tanh_stop, not goals'


def test_a_refusal_stays_on_the_latched_status_until_the_plan_changes_state(goals_node):
    # It stayed one preview: the next one put the plan's state back, with no request, and a
    # late subscriber (the topic keeps one message) never saw the refusal.
    h = goals_node
    send(h, h.goal, pose(2.0, 1.0, 0.5))
    set_time(h, 1.0)
    assert send(h, h.goal, pose(80.0, 0.0, 0.0))['state'] == 'failed'
    for seconds in (1.5, 2.0, 2.5):
        previews = len(h.received['reference_trajectory'])
        set_time(h, seconds)
        # The status follows the plan in the callback that publishes a preview.
        assert h.spin_until(lambda: len(h.received['reference_trajectory']) > previews)
        assert h.node.config.robot.status(seconds).state == 'tracking'
        assert h.node.status_sent['state'] == 'failed'
        assert 'max_goal_distance' in h.node.status_sent['reason']


def held_real_time_goals(harness, tmp_path, monkeypatch, held_kinds=None, patience=10.0):
    """
    Return a started real-time goals reference whose planner waits for an event, and it.

    The event is set: plans go through until a test clears it. Only the requests of
    ``held_kinds`` (all by default) wait, each for at most ``patience`` seconds; the
    harness's ``held_plans`` lists their targets as they begin to wait.
    """
    path = tmp_path / 'goals.yaml'
    path.write_text(yaml.safe_dump(GOALS))
    release = threading.Event()
    release.set()
    held_plans = []  # the targets of the plans that waited, in order
    original = reference_module.apply_request

    def held(reference, t, kind, target):
        if (held_kinds is None or kind in held_kinds) and not release.is_set():
            held_plans.append(target)
            release.wait(patience)
        return original(reference, t, kind, target)

    monkeypatch.setattr('ofc_nodes.reference.apply_request', held)
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'service',
                                'replan_lead': 0.2}, params_file=str(path))
    h.listen(String, 'goal_status', STATUS_QOS)
    h.goal = h.publisher(PoseStamped, 'goal_pose', GOAL_QOS)
    h.held_plans = held_plans
    assert call(h, 'start').success
    return h, release


def test_a_cancel_while_a_goal_is_planned_drops_it_and_stops(harness, tmp_path, monkeypatch):
    # Real time: the goal is planned in the worker thread (held here). A cancel then is not
    # refused: the goal never takes effect, the stop does.
    h, release = held_real_time_goals(harness, tmp_path, monkeypatch)
    send(h, h.goal, pose(3.0, 1.0, 0.0))
    release.clear()
    h.goal.publish(pose(-1.0, -1.0, 0.0))
    assert h.spin_until(lambda: h.node.pending is not None)
    response = call(h, 'cancel')
    assert response.success, response.message
    release.set()
    assert h.spin_until(lambda: h.node.pending is None and len(h.node.requests) == 2)
    assert [kind for _, kind, _ in h.node.requests] == ['goal', 'cancel']
    # The dropped goal is no plan's, at any time: the first goal's plan, then its stop.
    assert all(s['goal'] is None or s['goal'][:2] != pytest.approx([-1.0, -1.0])
               for s in statuses(h))
    robot = h.node.config.robot
    assert all(robot.status(t).goal is None or robot.status(t).goal[:2] !=
               pytest.approx((-1.0, -1.0)) for t in (0.5, 2.0, 5.0, 20.0))
    assert not any(s['request'] == 'goal' and s['state'] == 'failed' for s in statuses(h))


def test_planning_stays_on_the_status_while_the_request_is_computed(
        harness, tmp_path, monkeypatch):
    # The next preview put the running plan's "tracking" back while the goal was computed.
    h, release = held_real_time_goals(harness, tmp_path, monkeypatch, patience=120.0)
    try:
        send(h, h.goal, pose(3.0, 1.0, 0.0))
        release.clear()
        h.goal.publish(pose(-1.0, -1.0, 0.0))
        assert h.spin_until(lambda: h.node.pending is not None)
        sent = h.node.diagnostics.values['previews sent']
        # Three previews (publish_period 0.1 s) while the plan is held.
        assert h.spin_until(lambda: h.node.diagnostics.values['previews sent'] >= sent + 3)
        assert h.node.pending is not None
        assert h.node.status_sent['state'] == 'planning'
        assert h.node.status_sent['request'] == 'goal'
    finally:
        release.set()
    assert h.spin_until(lambda: h.node.pending is None)
    assert h.node.status_sent['state'] == 'tracking'


def hold_a_second_goal(h, release):
    """Send a goal, then a second one, held while it is being computed (not only queued)."""
    send(h, h.goal, pose(3.0, 1.0, 0.0))
    release.clear()
    h.goal.publish(pose(-1.0, -1.0, 0.0))
    # A plan still queued when it is dropped is cancelled outright.
    assert h.spin_until(lambda: len(h.held_plans) == 1)


def cancel_while_held(h):
    """Cancel while the second goal is held; return once the stop has taken its place."""
    assert call(h, 'cancel').success
    assert h.spin_until(lambda: h.node.pending is None and len(h.node.requests) == 2)


def test_a_cancel_does_not_wait_for_the_plan_it_drops(harness, tmp_path, monkeypatch):
    # The dropped goal goes on being computed in the planner's thread (held here, as a long
    # path is): the stop is planned beside it and takes effect while it still computes.
    h, release = held_real_time_goals(harness, tmp_path, monkeypatch, held_kinds=('goal',),
                                      patience=120.0)
    try:
        hold_a_second_goal(h, release)
        assert call(h, 'cancel').success
        assert h.spin_until(lambda: statuses(h)[-1]['request'] == 'cancel'
                            and statuses(h)[-1]['state'] != 'planning')
        assert not release.is_set()  # the dropped goal's plan is still being computed
        assert h.node.pending is None
        assert [kind for _, kind, _ in h.node.requests] == ['goal', 'cancel']
    finally:
        release.set()


def test_a_goal_after_a_cancel_is_not_queued_behind_the_dropped_plan(harness, tmp_path,
                                                                     monkeypatch):
    # The dropped plan goes on in its thread (held here, as a long path is); the next goal
    # has a planner of its own. Queued behind it, it took effect late, after the previews had
    # stopped at its switch.
    original = reference_module.apply_request
    h, release = held_real_time_goals(harness, tmp_path, monkeypatch, held_kinds=('goal',),
                                      patience=120.0)
    try:
        hold_a_second_goal(h, release)
        cancel_while_held(h)
        # The next goal is planned as usual (not held), wherever it runs.
        monkeypatch.setattr('ofc_nodes.reference.apply_request', original)
        h.goal.publish(pose(2.0, -1.0, 0.0))
        assert h.spin_until(lambda: len(h.node.requests) == 3)
        assert not release.is_set()  # the dropped goal's plan is still being computed
        assert [kind for _, kind, _ in h.node.requests] == ['goal', 'cancel', 'goal']
        assert h.node.requests[-1][2][:2] == pytest.approx((2.0, -1.0))
    finally:
        release.set()


def planner_threads(before):
    """Return the planner threads alive that were not in ``before``."""
    return [thread for thread in threading.enumerate()
            if thread.name.startswith('planner') and thread not in before]


def test_at_most_one_dropped_plan_computes_beside_the_planner(harness, tmp_path, monkeypatch):
    # A path-and-cancel loop started a thread per cancel, each computing a dropped plan.
    before = set(threading.enumerate())  # other tests' threads may not have ended yet
    h, release = held_real_time_goals(harness, tmp_path, monkeypatch, held_kinds=('goal',),
                                      patience=120.0)
    try:
        hold_a_second_goal(h, release)
        cancel_while_held(h)
        h.goal.publish(pose(2.0, -1.0, 0.0))  # held too, in the new planner
        assert h.spin_until(lambda: len(h.held_plans) == 2)
        assert len(planner_threads(before)) == 2
        assert call(h, 'cancel').success  # the second drop: no third thread
        assert h.spin_until(lambda: h.node.pending is not None)
        assert len(planner_threads(before)) == 2
        assert h.node.pending[3] == 'cancel'  # waits for the planner's own dropped plan
    finally:
        release.set()
    assert h.spin_until(lambda: h.node.pending is None and len(h.node.requests) == 3)
    assert [kind for _, kind, _ in h.node.requests] == ['goal', 'cancel', 'cancel']


def test_a_recovery_found_unneeded_in_the_worker_ends_its_planning_status(
        harness, tmp_path, monkeypatch):
    h, _ = held_real_time_goals(harness, tmp_path, monkeypatch)
    monkeypatch.setattr('ofc_nodes.reference.apply_request', lambda *arguments: None)
    h.node._plan('recovery', h.node._switch_time(h.node._lead_ns()), (0.0, 0.0, 0.0))
    assert h.node.status_sent['state'] == 'planning'
    assert h.spin_until(lambda: h.node.pending is None)
    assert h.node.status_sent['state'] == 'idle'
    assert h.node.status_sent['reason'] == 'recovery not needed'


def stopped_record(harness, tmp_path):
    """Run a reference that takes a goal and stops cleanly; return what a restart needs."""
    record = tmp_path / 'record.json'
    path = tmp_path / 'goals.yaml'
    path.write_text(yaml.safe_dump(GOALS))
    overrides = {**LOCKSTEP, 'resume.file': str(record)}
    first = harness(ReferenceNode, overrides, params_file=str(path))
    assert first.node._request('goal', (3.0, 1.0, 0.0)).accepted
    text = record.read_text()
    first.close()
    # A clean exit (SIGTERM, Ctrl-C: destroy_node) keeps the record, as a kill -9 does.
    assert record.read_text() == text
    return str(path), overrides, first.node.config.robot


@pytest.mark.parametrize('where, resumed', [('on the plan', True), ('at the start', False)])
def test_a_restarted_reference_resumes_only_a_plan_the_robot_is_on(
        harness, tmp_path, where, resumed):
    params_file, overrides, before = stopped_record(harness, tmp_path)
    h = harness(ReferenceNode, overrides, params_file=params_file)
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    # Lockstep: t = 0 is the plant's, the record's too; both plans agree up to the record's
    # goal (at 0.005 s), and until the first pose it sends nothing beyond it.
    assert h.node.start_ns == 0 and h.node.pending_record is not None
    assert h.spin_until(lambda: h.received['reference_trajectory'])
    h.spin_until(lambda: False, timeout=0.2)
    assert max(newest_points(h)) <= 5_000_000
    poses = h.publisher(PoseStamped, 'pose')
    assert h.spin_until(lambda: poses.get_subscription_count() > 0)
    h.clock = h.publisher(Clock, '/clock', GOAL_QOS)
    set_time(h, 4.0)  # the plant's clock, at its pose's stamp (the pose checks see no future)
    robot = before.sample(4.0) if resumed else before.sample(0.0)
    message = pose(robot.x_d + 0.01, robot.y_d, robot.phi_d)
    message.header.stamp = ns_to_stamp(4_000_000_000)
    poses.publish(message)
    assert h.spin_until(lambda: h.node.pending_record is None)
    assert h.node.start_ns == 0
    # Decided: the poses are no longer read (lockstep, no recovery).
    assert h.node.pose_subscription is None
    timeline = h.node.config.robot
    if resumed:
        # The same plan, not its start again: the goal accepted before the stop goes on.
        for t in (0.0, 2.0, 4.0, 6.0):
            assert timeline.sample(t) == before.sample(t)
        assert timeline.status(4.0).goal == before.status(4.0).goal
    else:
        assert timeline.status(4.0).state == 'idle'
        assert json.loads(pathlib.Path(overrides['resume.file']).read_text())['requests'] == []
    assert h.spin_until(lambda: max(newest_points(h)) > 5_000_000)


@pytest.mark.parametrize('resumed', [True, False])
def test_a_record_of_an_earlier_real_time_run_changes_nothing_when_the_robot_is_at_the_start(
        harness, tmp_path, resumed):
    """Real time, first_pose, a record 100 s old: the robot on its plan, or at the start."""
    params_file, overrides, before = stopped_record(harness, tmp_path)
    record_file = pathlib.Path(overrides['resume.file'])
    record = json.loads(record_file.read_text())
    old_start_ns = (time.time_ns() - 100 * 10 ** 9) // 1000 * 1000
    record_file.write_text(json.dumps({**record, 'clock_mode': 'realtime',
                                       'start_ns': old_start_ns}))
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'first_pose',
                                'resume.file': str(record_file)},
                params_file=params_file)
    assert h.node.start_ns is None and h.node.pending_record is not None
    poses = h.publisher(PoseStamped, 'pose')
    assert h.spin_until(lambda: poses.get_subscription_count() > 0)
    now_ns = h.node.get_clock().now().nanoseconds
    # The earlier plan has long arrived on its goal (3, 1, 0); a new one starts at (0, 0, 0).
    robot = before.sample((now_ns - old_start_ns) / 1e9) if resumed else before.sample(0.0)
    message = pose(robot.x_d, robot.y_d, robot.phi_d)
    message.header.stamp = ns_to_stamp(now_ns)
    poses.publish(message)
    assert h.spin_until(lambda: h.node.pending_record is None)
    status = h.node.config.robot.status((now_ns - h.node.start_ns) / 1e9)
    if resumed:
        assert h.node.start_ns == old_start_ns
        assert status.state == 'arrived' and status.goal == pytest.approx((3.0, 1.0, 0.0))
    else:
        assert h.node.start_ns == now_ns // 1000 * 1000
        assert status.state == 'idle'


def test_reset_deletes_the_record(harness, tmp_path):
    record = tmp_path / 'record.json'
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'service',
                                'resume.file': str(record)})
    client = h.probe.create_client(Trigger, 'reference/start')
    reset = h.probe.create_client(Trigger, 'reference/reset')
    assert client.wait_for_service(timeout_sec=5.0) and reset.wait_for_service(timeout_sec=5.0)
    for service, exists in ((client, True), (reset, False)):
        future = service.call_async(Trigger.Request())
        assert h.spin_until(future.done)
        assert future.result().success, future.result().message
        assert record.exists() == exists


@pytest.mark.parametrize('overrides', [
    {'clock_mode': 'realtime', 'start_mode': 'controller'},
    {'clock_mode': 'realtime', 'start_mode': 'start_time', 'start_time': 1797287416.0},
    {**LOCKSTEP, 'start_mode': 'first_pose'}], ids=['controller', 'start_time', 'lockstep'])
def test_a_reset_with_a_fixed_time_origin_keeps_the_record(harness, tmp_path, overrides):
    # As docs/interfaces.md says: there, only deleting the file or resume.enabled false helps.
    record = tmp_path / 'record.json'
    record.write_text('{}')
    h = harness(ReferenceNode, {**overrides, 'resume.file': str(record)})
    reset = h.probe.create_client(Trigger, 'reference/reset')
    assert reset.wait_for_service(timeout_sec=5.0)
    future = reset.call_async(Trigger.Request())
    assert h.spin_until(future.done)
    assert not future.result().success
    assert 'nothing to reset' in future.result().message
    assert record.exists()


def test_recovery_in_real_time_is_planned_in_the_worker_not_in_the_pose_callback(
        harness, tmp_path, monkeypatch):
    """The pose callback only tests; the plan is computed in the planner thread, as a goal's."""
    document = {'/**/reference': {'ros__parameters': {
        'profile': {'type': 'parking'}, 'recovery': {'enabled': True}}}}
    path = tmp_path / 'recovery.yaml'
    path.write_text(yaml.safe_dump(document))
    threads = []
    original = reference_module.apply_request

    def spied(*arguments):
        threads.append(threading.current_thread())
        return original(*arguments)

    monkeypatch.setattr('ofc_nodes.reference.apply_request', spied)
    h = harness(ReferenceNode, {'clock_mode': 'realtime', 'start_mode': 'first_pose'},
                params_file=str(path))
    poses = h.publisher(PoseStamped, 'pose')
    assert h.spin_until(lambda: poses.get_subscription_count() > 0)
    x, y, yaw = h.node.config.robot.pose(0.0)
    now_ns = h.node.get_clock().now().nanoseconds
    at_rest = pose(x, y, yaw)
    at_rest.header.stamp = ns_to_stamp(now_ns)
    poses.publish(at_rest)
    assert h.spin_until(lambda: h.node.start_ns is not None)
    assert not threads  # on the held pose: nothing to plan
    for index in range(h.node.config.recovery_confirmations):
        pushed = pose(x, y + 0.3, yaw)
        pushed.header.stamp = ns_to_stamp(now_ns + (index + 1) * 1_000_000)
        poses.publish(pushed)
    assert h.spin_until(lambda: h.node.pending is not None or h.node.requests)
    assert h.spin_until(lambda: h.node.requests, timeout=60.0)
    assert threads and all(thread is not threading.main_thread() for thread in threads)
    assert {thread.name.split('_')[0] for thread in threads} == {'planner'}
    t, kind, target = h.node.requests[0]
    assert kind == 'recovery' and target[:2] == pytest.approx((x, y + 0.3))
    # It takes effect replan_lead after the push, at rest on the measured pose.
    assert t >= 1.0
    assert h.node.config.robot.sample(t).y_d == pytest.approx(y + 0.3, abs=1e-9)


def call(h, service):
    """Call a Trigger service of the reference and return its response."""
    client = h.probe.create_client(Trigger, f'reference/{service}')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done)
    return future.result()


def test_a_change_of_the_reference_at_run_time_is_refused_and_keeps_the_goals(goals_node):
    """A robot resting on its goal is never given a fresh reference at initial_pose."""
    h = goals_node
    send(h, h.goal, pose(3.0, 1.0, 0.0))
    robot = h.node.config.robot
    rest = math.ceil(robot.status(0.005).time_to_arrival) + 1.0
    set_time(h, rest)
    for name, value in [('planning.max_speed', 0.3), ('recovery.enabled', True),
                        ('robot.m_c', 35.0), ('initial_pose', [1.0, 0.0, 0.0]),
                        ('profile.type', 'parking')]:
        (result,) = h.node.set_parameters([Parameter(name, value=value)])
        assert not result.successful, name
        assert f'{name} cannot change while the reference runs' in result.reason
        assert h.node.config.robot is robot
    # A change that leaves the reference as it is keeps its timeline with the goal.
    assert h.node.set_parameters([Parameter('horizon', value=0.3)])[0].successful
    assert h.node.config.robot is robot
    assert robot.pose(rest) == pytest.approx((3.0, 1.0, 0.0), abs=1e-9)


def test_the_planning_torque_limit_must_lie_below_the_torque_limit(harness, tmp_path):
    path = tmp_path / 'goals.yaml'
    path.write_text(yaml.safe_dump(GOALS))
    h = harness(ReferenceNode, LOCKSTEP, params_file=str(path))
    (result,) = h.node.set_parameters([Parameter('torque_limit', value=100.0)])
    assert not result.successful
    assert 'planning.torque_limit 160 N m must be below torque_limit 100 N m' in result.reason
    assert h.node.set_parameters([Parameter('torque_limit', value=180.0)])[0].successful


def test_reset_drops_the_goals_and_a_plan_being_computed(harness, tmp_path, monkeypatch):
    """After ~/reset and ~/start: no old goal replays, new goals are taken, no crash."""
    h, release = held_real_time_goals(harness, tmp_path, monkeypatch)
    send(h, h.goal, pose(3.0, 1.0, 0.0))
    assert h.node.requests
    # A second goal held in the planner thread while ~/reset comes.
    release.clear()
    assert h.spin_until(lambda: h.goal.get_subscription_count() > 0)
    h.goal.publish(pose(1.0, -1.0, 0.0))
    assert h.spin_until(lambda: h.node.pending is not None)
    assert call(h, 'reset').success
    release.set()
    assert h.node.pending is None and not h.node.requests
    h.spin_until(lambda: False, timeout=0.3)  # the planner's result comes, and is dropped
    assert call(h, 'start').success
    timeline = h.node.config.robot.timeline
    assert not timeline.history and timeline.status(10.0).state == 'idle'
    status = send(h, h.goal, pose(-1.0, 0.5, 0.0))
    assert status['state'] == 'tracking', status
    assert [kind for _, kind, _ in h.node.requests] == ['goal']


def test_the_wait_for_goals_file_holds_the_robots_first_pose(harness):
    """config/goals_wait.yaml: no scheduled goal, and t = 0 on the robot, not the odom origin."""
    h = harness(ReferenceNode, params_file=str(CONFIG / 'goals_wait.yaml'))
    assert h.node.config.start_at_first_pose and h.node.start_ns is None
    poses = h.publisher(PoseStamped, 'pose')
    assert h.spin_until(lambda: poses.get_subscription_count() > 0)
    now_ns = h.node.get_clock().now().nanoseconds
    first = pose(2.0, -1.0, 0.7)
    first.header.stamp = ns_to_stamp(now_ns)
    poses.publish(first)
    assert h.spin_until(lambda: h.node.start_ns is not None)
    robot = h.node.config.robot
    for t in (0.0, 5.0, 60.0):
        assert robot.pose(t) == pytest.approx((2.0, -1.0, 0.7), abs=1e-12)
        assert robot.sample(t).v_d == 0.0
    assert robot.status(60.0).state == 'idle' and not robot.timeline.history


def test_initial_pose_mode_first_pose_needs_a_start_at_the_first_pose_in_real_time(
        harness, tmp_path):
    document = {'/**/reference': {'ros__parameters': {
        'profile': {'type': 'goals'}, 'initial_pose_mode': 'first_pose'}}}
    path = tmp_path / 'lockstep.yaml'
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ConfigurationError, match='initial_pose_mode first_pose needs '
                       'start_mode first_pose in real time'):
        harness(ReferenceNode, LOCKSTEP, params_file=str(path))


def test_a_lifecycle_cleanup_keeps_the_record_and_a_new_activation_decides_on_it(
        harness, tmp_path):
    params_file, overrides, before = stopped_record(harness, tmp_path)
    h = harness(ReferenceNode, overrides, params_file=params_file)
    assert h.node.pending_record is not None
    text = pathlib.Path(overrides['resume.file']).read_text()
    assert h.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert h.node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert pathlib.Path(overrides['resume.file']).read_text() == text
    h.node.start()  # configure and activate again: the record is read again, undecided
    assert h.node.start_ns == 0 and h.node.pending_record is not None
    assert [(t, kind, tuple(target)) for t, kind, target in h.node.pending_record['requests']] \
        == [(0.005, 'goal', (3.0, 1.0, 0.0))]


def test_the_planner_thread_starts_at_configure_not_at_the_first_goal(harness, tmp_path):
    # Under lock_memory a thread started later reads its whole stack in when it starts: at the
    # first goal, on the executor's thread.
    path = tmp_path / 'goals.yaml'
    path.write_text(yaml.safe_dump(GOALS))
    before = set(threading.enumerate())  # the threads themselves: an ended one's id is reused
    h = harness(ReferenceNode, LOCKSTEP, params_file=str(path))
    assert h.node.planner is not None  # configured, and no goal was sent
    started = [thread.name for thread in threading.enumerate() if thread not in before]
    assert any(name.startswith('planner') for name in started), started

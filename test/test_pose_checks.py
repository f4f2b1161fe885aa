"""
In-process tests of the pose checks in the controller and observer nodes (issue #13).

Most poses are handed to the node's callback as serialized bytes, as rclpy hands them over
(``raw=True`` subscriptions): the checks are then deterministic. Where a timer must run (the
controller's watchdog) the executor is spun with a bound, and the test waits for an event.
"""

import math
import time

from nav_msgs.msg import Odometry
import numpy as np
from ofc_nodes.controller import ControllerNode
from ofc_nodes.messages import ns_to_stamp
from ofc_nodes.observer import ObserverNode
from ofc_nodes.qos import REALTIME_QOS
from ofc_nodes.reference_message import to_message
from ofc_nodes.wire import decode_joints
from ofc_robot.scenario import load_scenario
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from test_nodes import pose_message

PERIOD_NS = 5_000_000  # 200 Hz
SCENARIO = load_scenario('paper-1')


def raw_pose(stamp_ns, x, y, yaw, frame='odom'):
    message = pose_message(stamp_ns, x, y, yaw)
    message.header.frame_id = frame
    return serialize_message(message)


def raw_estimate(stamp_ns, v_hat=0.3, w_hat=0.0):
    message = Odometry()
    message.header.stamp = ns_to_stamp(stamp_ns)
    message.header.frame_id = 'odom'
    message.twist.twist.linear.x, message.twist.twist.angular.z = v_hat, w_hat
    return serialize_message(message)


def clock_ns(node):
    return node.get_clock().now().nanoseconds


def realtime_controller(harness, overrides=None, start_ns=None):  # noqa: F811
    """Return a real-time controller with a reference of 10 s from ``start_ns``."""
    # Without the fade-in of a controller that joins a running reference (the reference's
    # t = 0 is seconds before the first pose here): these tests check the torques of poses.
    h = harness(ControllerNode, {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0,
                                 'resume_ramp': 0.0, **(overrides or {})})
    if start_ns is None:  # 5 s before the node's clock
        start_ns = clock_ns(h.node) - 5_000_000_000
    robot = SCENARIO.make_reference()
    times = [i * 10_000_000 for i in range(1000)]
    h.node._on_reference(serialize_message(to_message(
        start_ns, times, [robot.sample(t / 1e9) for t in times], 'odom')))
    return h


def send_reference(node, frame='odom', count=50):
    """Hand the controller ``count`` points of paper-1's reference from t = 0, in ``frame``."""
    robot = SCENARIO.make_reference()
    times = [i * 10_000_000 for i in range(count)]
    node._on_reference(serialize_message(to_message(
        0, times, [robot.sample(t / 1e9) for t in times], frame)))


def lockstep_controller(harness, overrides=None):  # noqa: F811
    """Return a lockstep controller and the list that its torques (JointState CDR) go to."""
    h = harness(ControllerNode, {'clock_mode': 'lockstep', 'emergency_stop.wait': 0.0,
                                 **(overrides or {})})
    sent = []
    h.node._publish_torque = lambda command, stamped: sent.append(stamped)
    return h, sent


def feed(node, stamp_ns, x, y, yaw, estimate=True):
    """Hand a pose, and the observer's estimate of it, to the controller."""
    node._on_pose(raw_pose(stamp_ns, x, y, yaw))
    if estimate:
        node._on_estimate(raw_estimate(stamp_ns))


def test_controller_in_real_time_ignores_repeated_poses_and_goes_to_zero(harness):  # noqa: F811
    h = realtime_controller(harness)
    h.listen(JointState, 'wheel_torque', REALTIME_QOS)
    torques = h.received['wheel_torque']
    assert h.spin_until(lambda: h.node.torque_publisher.get_subscription_count() == 1)
    stamp = clock_ns(h.node)
    feed(h.node, stamp, -2.0, 2.0, -0.5)
    assert h.spin_until(lambda: len(torques) == 1)
    assert any(torques[0].effort)
    # A frozen sensor (and an observer answering it) re-sends the same pose at 200 Hz: no
    # torque may answer it, and the watchdog must still see the pose go stale.
    for _ in range(2000):
        feed(h.node, stamp, -2.0, 2.0, -0.5)
        h.executor.spin_once(timeout_sec=PERIOD_NS / 1e9)
        if any(not any(t.effort) for t in torques):
            break
    zeros = [t for t in torques if not any(t.effort)]
    assert zeros, f'{len(torques)} torques, none zero'
    assert [t.header.stamp for t in torques].count(ns_to_stamp(stamp)) == 1
    assert h.node.diagnostics.rejected['repeated pose'] >= 1
    assert h.node.diagnostics.state[0].startswith('no fresh pose')


def test_controller_says_when_the_poses_arrive_stamped_before_the_newest(harness):  # noqa: F811
    # The pose source restarted its clock: its poses are older than the newest taken until
    # their stamps pass it. Zero torque, and a state that says why and what starts it again.
    h = realtime_controller(harness)
    stamp = clock_ns(h.node)
    feed(h.node, stamp, -2.0, 2.0, -0.5)
    back = stamp - 2_000_000_000
    for index in range(2000):
        feed(h.node, back + index * PERIOD_NS, -2.0, 2.0, -0.5)
        h.executor.spin_once(timeout_sec=PERIOD_NS / 1e9)
        if h.node.diagnostics.state[0].startswith('no fresh pose'):
            break
    text = h.node.diagnostics.state[0]
    assert text.startswith('no fresh pose') and 'go back?' in text, text
    assert h.node.diagnostics.rejected['pose older than the last one'] >= 1


def test_controller_in_lockstep_answers_a_repeat_with_the_same_torque(harness):  # noqa: F811
    h, sent = lockstep_controller(harness)
    send_reference(h.node)
    feed(h.node, 100_000_000, -2.0, 2.0, -0.5)
    assert len(sent) == 1
    h.node._on_pose(raw_pose(100_000_000, -2.0, 2.0, -0.5))
    assert sent == [sent[0]] * 2
    assert not h.node.diagnostics.rejected


def test_observer_in_real_time_answers_no_repeat_and_counts_old_poses(harness):  # noqa: F811
    h = harness(ObserverNode, {'clock_mode': 'realtime', 'init_mode': 'first_pose'})
    sent = []
    h.node._send = lambda estimate, state, report=None: sent.append(state[-2:])
    base = clock_ns(h.node) - 1_000_000_000
    h.node._on_pose(raw_pose(base, -2.0, 2.0, -0.5))
    h.node._on_pose(raw_pose(base + PERIOD_NS, -2.0, 2.0, -0.5))
    assert len(sent) == 2
    h.node._on_pose(raw_pose(base + PERIOD_NS, -2.0, 2.0, -0.5))  # a repeat
    h.node._on_pose(raw_pose(base, -2.0, 2.0, -0.5))  # an older pose
    assert len(sent) == 2
    assert h.node.diagnostics.rejected['repeated pose'] == 1
    assert h.node.diagnostics.rejected['pose older than the last one'] == 1


@pytest.mark.parametrize('node_class', [ControllerNode, ObserverNode])
def test_pose_in_another_frame_is_rejected_and_counted(harness, node_class):  # noqa: F811
    h = harness(node_class, {'clock_mode': 'realtime'})
    stamp = clock_ns(h.node)
    h.node._on_pose(raw_pose(stamp, -2.0, 2.0, -0.5, frame='map'))
    assert h.node.guard.last is None
    assert h.node.diagnostics.rejected["pose not in odom_frame 'odom'"] == 1
    h.node._on_pose(raw_pose(stamp, -2.0, 2.0, -0.5))
    assert h.node.guard.last is not None


@pytest.mark.parametrize('node_class', [ControllerNode, ObserverNode])
def test_guard_parameters_take_effect_at_run_time(harness, node_class):  # noqa: F811
    h = harness(node_class, {'clock_mode': 'realtime'})
    node = h.node
    stamp = clock_ns(node) - 1_000_000_000
    node._on_pose(raw_pose(stamp, 0.0, 0.0, 0.0))
    assert node.set_parameters([Parameter('max_pose_jump', value=0.3)])[0].successful
    node._on_pose(raw_pose(stamp + PERIOD_NS, 1.0, 0.0, 0.0))
    assert node.diagnostics.rejected['pose jump'] == 1
    # With no confirmation asked for, the guard follows the jump at once.
    assert node.set_parameters([Parameter('jump_confirmations', value=0)])[0].successful
    node._on_pose(raw_pose(stamp + 2 * PERIOD_NS, 1.0, 0.0, 0.0))
    assert node.diagnostics.rejected['pose jump'] == 1
    assert node.set_parameters([Parameter('max_future_stamp', value=0.01)])[0].successful
    ahead = clock_ns(node) + 1_000_000_000
    node._on_pose(raw_pose(ahead, 1.0, 0.0, 0.0))
    assert node.diagnostics.rejected['pose stamped in the future'] == 1
    results = node.set_parameters([Parameter('jump_confirmations', value=3),
                                   Parameter('max_yaw_rate', value=1.0)])
    assert all(result.successful for result in results)
    node._on_pose(raw_pose(stamp + 3 * PERIOD_NS, 1.0, 0.0, 0.1))  # 20 rad/s
    assert node.diagnostics.rejected['yaw rate above max_yaw_rate'] == 1


# Right position, yaw off by +120 degrees and then +240 degrees: each step, wrapped, is +120
# degrees, so an unwrapping that follows them turns a full circle.
GLITCH = (2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)


def continuous_yaw(node):
    return node.phi if isinstance(node, ControllerNode) else node.last_pose[1][2]


@pytest.mark.parametrize('node_class', [ControllerNode, ObserverNode])
def test_a_yaw_glitch_does_not_turn_the_continuous_yaw(harness, node_class):  # noqa: F811
    if node_class is ControllerNode:
        h = realtime_controller(harness)
    else:
        h = harness(node_class, {'clock_mode': 'realtime', 'init_mode': 'first_pose'})
    base = clock_ns(h.node) - 1_000_000_000
    yaw = 0.5
    offsets = [0.0] * 5 + list(GLITCH) + [0.0] * 5
    for k, offset in enumerate(offsets):
        feed(h.node, base + k * PERIOD_NS, 1.0, 0.0, yaw + offset,
             estimate=node_class is ControllerNode)
    assert continuous_yaw(h.node) == pytest.approx(yaw, abs=1e-9)
    assert h.node.diagnostics.rejected['yaw rate above max_yaw_rate'] == 2


@pytest.mark.parametrize('node_class', [ControllerNode, ObserverNode])
def test_a_future_stamped_outlier_does_not_lock_out_the_sensor(harness, node_class):  # noqa: F811
    # The real poses start 0.5 s behind the node's clock and the outlier leads them by 1.5 s
    # (inside max_future_stamp = 5 s): it stays ahead of the clock unless this test stalls
    # for 1 s, and the controller keeps the reference points that the real poses need (it
    # forgets those 2 s before its newest pose).
    overrides = {'max_future_stamp': 5.0}
    is_controller = node_class is ControllerNode
    start_ns = time.time_ns() - 5_000_000_000

    def make():
        if is_controller:
            return realtime_controller(harness, overrides, start_ns).node
        return harness(node_class, {'clock_mode': 'realtime', 'init_mode': 'first_pose',
                                    **overrides}).node

    node, clean = make(), make()
    base = clock_ns(node) - 500_000_000
    real = [(base + k * PERIOD_NS, 0.001 * k) for k in range(30)]
    for stamp, x in real[:10]:
        feed(node, stamp, x, 0.0, 0.0, estimate=is_controller)
    feed(node, real[9][0] + 1_500_000_000, 0.01, 0.0, 0.0, estimate=is_controller)
    for stamp, x in real[10:]:
        feed(node, stamp, x, 0.0, 0.0, estimate=is_controller)
    # The first real poses after the outlier are rejected until jump_confirmations of them
    # and one more agree; from then on the node computes what it would have computed
    # without the outlier and the rejected poses.
    confirmations = 3
    for stamp, x in real[:10] + real[10 + confirmations:]:
        feed(clean, stamp, x, 0.0, 0.0, estimate=is_controller)
    if is_controller:
        assert node.protocol.last_stamp == real[-1][0]
        assert node.protocol.answer == clean.protocol.answer
    else:
        assert node.last_pose == clean.last_pose
        assert node.last_pose[0] == real[-1][0]
        assert node.estimate == clean.estimate
        # The outlier came more than max_gap after the pose before it: its restart is undone
        # too, the adaptation's start_delay with it.
        assert node.origin_ns == clean.origin_ns
    rejected = node.diagnostics.rejected
    assert node.guard.limits.confirmations == confirmations
    assert rejected['pose older than the last one'] == confirmations
    assert rejected['replaced a pose stamped ahead of the poses after it'] == 1


@pytest.mark.parametrize('quaternion', [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, math.nan, 1.0)])
def test_an_estimate_with_no_rotation_is_rejected_and_the_loop_goes_on(harness,  # noqa: F811
                                                                       quaternion):
    # Not a traceback that takes the controller through error processing: counted, as a pose.
    h, sent = lockstep_controller(harness)
    send_reference(h.node)
    message = Odometry()
    message.header.stamp = ns_to_stamp(100_000_000)
    message.header.frame_id = 'odom'
    (message.pose.pose.orientation.x, message.pose.pose.orientation.y,
     message.pose.pose.orientation.z, message.pose.pose.orientation.w) = quaternion
    h.node._on_pose(raw_pose(100_000_000, -2.0, 2.0, -0.5))
    h.node._on_estimate(serialize_message(message))
    assert not sent
    assert h.node.diagnostics.rejected == {
        'estimate: orientation quaternion is not a rotation': 1}
    h.node._on_estimate(raw_estimate(100_000_000))  # the next good one is used
    assert len(sent) == 1


def test_a_reference_in_another_frame_is_rejected_and_drives_nothing(harness):  # noqa: F811
    h, sent = lockstep_controller(harness)
    send_reference(h.node, 'map')
    feed(h.node, 100_000_000, -2.0, 2.0, -0.5)
    assert not sent  # lockstep waits for a reference in odom
    assert h.node.diagnostics.rejected == {"reference: frame_id 'map', not odom_frame 'odom'": 1}
    send_reference(h.node)
    assert len(sent) == 1


def test_a_controller_joining_a_running_reference_fades_its_first_torque_in(
        harness):  # noqa: F811
    # A restarted controller: the reference's t = 0 was 5 s before its first pose, the robot
    # stood or coasted meanwhile. The first torque is a resume over resume_ramp (60 s here,
    # so that no stall of this test can end it), not whole.
    def torques(ramp, start_ns=None, **overrides):
        h = realtime_controller(harness, {'resume_ramp': ramp, **overrides}, start_ns)
        sent = []
        h.node._publish_torque = lambda command, stamped: sent.append(
            decode_joints(stamped).effort)
        for k in range(3):
            feed(h.node, stamp + k * PERIOD_NS, -2.0, 2.0, -0.5)
        return h, sent

    stamp = time.time_ns()
    h, faded = torques(60.0, stamp - 5_000_000_000)
    _, whole = torques(0.0, stamp - 5_000_000_000)
    assert len(faded) == len(whole) == 3
    assert all(value == 0.0 for value in faded[0])
    assert 0.0 < abs(faded[2][0]) < 0.01 * abs(whole[2][0])
    assert h.node.diagnostics.conditions['start'][1].startswith('start: the first pose')
    # A normal start of a few periods' lag (start_mode first_pose: the reference's t = 0 at
    # its own first pose) is no resume: the law's torque goes out whole from the first.
    _, near = torques(60.0, stamp - 3 * PERIOD_NS)
    assert all(value != 0.0 for value in near[0])
    # pose_timeout 0 turns the watchdog off, not this fade-in (then after the default 0.1 s).
    _, unwatched = torques(60.0, stamp - 5_000_000_000, pose_timeout=0.0)
    assert all(value == 0.0 for value in unwatched[0])


def test_a_re_activated_controller_fades_its_first_torque_in(harness):  # noqa: F811
    # Deactivated, it sent zero torque; the reference's time went on. Activated again, the
    # first torque is a resume, as after a stop: 0, 1/10 and 2/10 of the law's over a ramp of
    # ten periods. The law as printed (zoh, no compensation) keeps no memory of the torques
    # sent, so a controller activated once gives the law's torques to compare with.
    settings = {'resume_ramp': 0.05, 'sampling_scheme': 'zoh', 'latency_compensation': False}

    def run(h, sent, first_k):
        send_reference(h.node, count=100)
        del sent[:]
        for k in range(first_k, first_k + 3):
            feed(h.node, k * PERIOD_NS, -2.0, 2.0, -0.5)
        return [decode_joints(stamped).effort for stamped in sent]

    h, sent = lockstep_controller(harness, settings)
    assert all(run(h, sent, 10)[0])  # the first start: the law's torque, whole
    assert h.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert h.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    again = run(h, sent, 40)
    law = run(*lockstep_controller(harness, settings), 40)
    for factor, faded, whole in zip((0.0, 0.1, 0.2), again, law):
        np.testing.assert_allclose(faded, [factor * value for value in whole], rtol=1e-12,
                                   atol=1e-12)
    assert all(law[0])
    assert h.node.activations == 2


@pytest.mark.parametrize('delay', [False, True])
def test_in_lockstep_a_resend_after_the_stop_is_pressed_is_zero(harness, delay):  # noqa: F811
    # With computation_delay the torque is stamped a period after its pose: the zero that
    # answers the resend must carry the stamp the plant waits for, the torque's.
    h, sent = lockstep_controller(harness, {'computation_delay': delay})
    send_reference(h.node)
    feed(h.node, 100_000_000, -2.0, 2.0, -0.5)
    first = decode_joints(sent[0])
    assert any(first.effort)
    h.node._on_stop(True)
    h.node._on_pose(raw_pose(100_000_000, -2.0, 2.0, -0.5))
    assert len(sent) == 2
    resent = decode_joints(sent[1])
    assert resent.stamp_ns == first.stamp_ns and tuple(resent.effort) == (0.0, 0.0)
    assert (first.stamp_ns > 100_000_000) == delay


@pytest.mark.parametrize('lead_s, from_pose', [(0.0, False), (0.2, False), (3.0, True)])
def test_an_observer_started_long_after_the_tracking_starts_from_the_pose(harness,  # noqa: F811
                                                                          lead_s, from_pose):
    # A restarted observer learns the tracking's t = 0 (latched tracking_start) seconds before
    # its first pose: initial_estimate was for that start, the robot is elsewhere by now.
    h = harness(ObserverNode, {'clock_mode': 'realtime'})  # paper-1's initial_estimate
    h.node._send = lambda estimate, state, report=None: None
    stamp = clock_ns(h.node) - 100_000_000
    start = Header(frame_id='odom', stamp=ns_to_stamp(stamp - int(lead_s * 1e9)))
    h.node._on_tracking_start(start)
    h.node._on_pose(raw_pose(stamp, -2.0, 2.0, -0.5))
    assert h.node.last_pose is not None
    expected = (-2.0, 2.0, h.node.last_pose[1][2], 0.0, 0.0) if from_pose else \
        tuple(h.node.config.initial_estimate)
    assert expected[:2] != (-2.0, 2.0) or from_pose
    assert h.node.estimate == pytest.approx(expected, abs=1e-12)

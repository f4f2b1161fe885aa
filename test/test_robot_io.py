"""
The robot's inputs and outputs: the torque the observer integrates, the plant's stale commands.

In-process tests in the style of ``test_nodes.py`` (one node, a probe, a bounded executor).
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from ofc_nodes.observer import ObserverNode, POSE_WITHOUT_TORQUE
from ofc_nodes.plant_simulator import LoopTiming, PlantSimulator
from ofc_nodes.tools.loop import build_parser
from ofc_nodes.tools.processes import DISCOVERY_RANGE_VARIABLE, ros_environment
from ofc_nodes.torque_input import AppliedTorque
from ofc_robot.observer import observer_step, velocity_estimate
from ofc_robot.sampled import torque_pieces
from ofc_robot.sampled_loop import stale_command
from ofc_robot.scenario import load_scenario
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from test_loop import run_loop
from test_nodes import pose_message, torque_message, wire_yaw

SCENARIO = load_scenario('paper-1')
MS = 1_000_000
TORQUE_LIMIT = 200.0  # the default of torque_limit


def library_estimate(pieces, eta_0, eta_1):
    """Return the library observer's estimate over [0, 10 ms], one step per torque piece."""
    observer = SCENARIO.make_observer()
    eta_0 = eta_0[:2] + (wire_yaw(eta_0[2]),)
    eta_1 = eta_1[:2] + (wire_yaw(eta_1[2]),)
    estimate = SCENARIO.initial_estimate
    for begin, end, tau in pieces:
        at = [tuple(a + (t / (10 * MS)) * (b - a) for a, b in zip(eta_0, eta_1))
              if 0 < t < 10 * MS else (eta_0 if t == 0 else eta_1) for t in (begin, end)]
        estimate = observer_step(estimate, at[0], at[1], tau, (end - begin) / 1e9, observer)
    return estimate, velocity_estimate(eta_1[2], estimate, observer.model)


ETA_0 = (-2.0, 2.0, -0.5)
ETA_1 = (-1.99, 2.01, -0.49)


def start_observer(h, torque_topic):
    """Publish pose 0 and take its estimate; return the publishers, the estimates, its stamp."""
    h.listen(Odometry, 'state_estimate')
    poses = h.probe.create_publisher(PoseStamped, 'pose', 10)
    torque_publisher = h.probe.create_publisher(JointState, torque_topic, 10)
    estimates = h.received['state_estimate']
    base = h.node.get_clock().now().nanoseconds - 500 * MS
    assert h.spin_until(lambda: poses.get_subscription_count() > 0
                        and torque_publisher.get_subscription_count() > 0)
    poses.publish(pose_message(base, *ETA_0))
    assert h.spin_until(lambda: len(estimates) == 1)
    return poses, torque_publisher, estimates, base


def run_observer(h, torque_topic, torques):
    """Publish pose 0, the torques (stamp offset [ns], message), pose 1; return estimate 1."""
    poses, torque_publisher, estimates, base = start_observer(h, torque_topic)
    for offset, message in torques:
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(base + offset,
                                                                        1_000_000_000)
        torque_publisher.publish(message)
    # Real time integrates with the torques received so far: all of them must be in first.
    assert h.spin_until(lambda: h.node.diagnostics.counts[torque_topic] == len(torques))
    poses.publish(pose_message(base + 10 * MS, *ETA_1))
    assert h.spin_until(lambda: len(estimates) == 2)
    return estimates[1]


def assert_estimate(message, expected):
    estimate, (_, _, v_hat, w_hat) = expected
    assert (message.pose.pose.position.x, message.pose.pose.position.y) == pytest.approx(
        estimate[:2], rel=1e-12, abs=1e-12)
    assert message.twist.twist.linear.x == pytest.approx(v_hat, rel=1e-12, abs=1e-12)
    assert message.twist.twist.angular.z == pytest.approx(w_hat, rel=1e-12, abs=1e-12)


def diagnostic_value(h, key):
    """Spin until the node's /diagnostics carries ``key``; return its value."""
    h.listen(DiagnosticArray, '/diagnostics')
    found = {}

    def look():
        for array in h.received['/diagnostics']:
            for value in array.status[0].values:
                if value.key == key:
                    found['value'] = value.value
        return 'value' in found

    assert h.spin_until(look, timeout=5.0), f'{key} not on /diagnostics'
    return found['value']


def test_observer_clips_an_absurd_torque_and_counts_it(harness):  # noqa: F811
    """#13.3: one torque of 1e9 N m must not throw v_hat to 1e4 m/s."""
    h = harness(ObserverNode, {'clock_mode': 'realtime'})
    message = run_observer(h, 'wheel_torque', [(0, torque_message(0, (1e9, -1e9)))])
    expected = library_estimate([(0, 10 * MS, (TORQUE_LIMIT, -TORQUE_LIMIT))], ETA_0, ETA_1)
    assert_estimate(message, expected)
    # What a torque at the limit for one period can give: far below 1e4 m/s.
    assert abs(message.twist.twist.linear.x) < 1.0
    assert h.node.diagnostics.values['clipped torques'] == 1
    assert diagnostic_value(h, 'clipped torques') == '1'


def test_observer_applies_the_watchdogs_zero_from_its_stamp(harness):  # noqa: F811
    """#9.5: a zero stamped with the controller's clock inside a period applies from then."""
    h = harness(ObserverNode, {'clock_mode': 'realtime'})
    tau = (30.0, -10.0)
    message = run_observer(h, 'wheel_torque', [(0, torque_message(0, tau)),
                                               (4 * MS, torque_message(0, (0.0, 0.0)))])
    expected = library_estimate([(0, 4 * MS, tau), (4 * MS, 10 * MS, (0.0, 0.0))],
                                ETA_0, ETA_1)
    assert_estimate(message, expected)
    unchanged = library_estimate([(0, 10 * MS, tau)], ETA_0, ETA_1)
    assert message.twist.twist.linear.x != pytest.approx(unchanged[1][2], rel=1e-9)


def joint_states(effort, junk_position=True):
    """Return a joint_state_broadcaster message: positions, velocities and efforts."""
    message = JointState()
    message.name = ['left_wheel_joint', 'right_wheel_joint']  # its own order, by name
    message.position = [1.0, 2.0] if junk_position else []
    message.velocity = [0.1, 0.2]
    message.effort = [effort[1], effort[0]]
    return message


def test_observer_can_integrate_the_measured_effort_of_joint_states(harness):  # noqa: F811
    """#9.5: torque_source joint_states takes the broadcaster's effort, not wheel_torque."""
    h = harness(ObserverNode, {'clock_mode': 'realtime', 'torque_source': 'joint_states'})
    commanded = h.probe.create_publisher(JointState, 'wheel_torque', 10)
    commanded.publish(torque_message(0, (150.0, 150.0)))  # ignored: not the source
    measured_0, measured_1 = (20.0, -5.0), (25.0, -2.0)
    message = run_observer(h, 'joint_states', [(-1 * MS, joint_states(measured_0)),
                                               (3 * MS, joint_states(measured_1))])
    expected = library_estimate([(0, 3 * MS, measured_0), (3 * MS, 10 * MS, measured_1)],
                                ETA_0, ETA_1)
    assert_estimate(message, expected)


def test_observer_counts_joint_states_without_effort(harness):  # noqa: F811
    h = harness(ObserverNode, {'clock_mode': 'realtime', 'torque_source': 'joint_states'})
    publisher = h.probe.create_publisher(JointState, 'joint_states', 10)
    message = joint_states((1.0, 1.0))
    message.effort = []
    assert h.spin_until(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(message)
    assert h.spin_until(lambda: sum(h.node.diagnostics.rejected.values()) == 1)
    assert 'effort' in next(iter(h.node.diagnostics.rejected))


def test_applied_torque_pieces():
    applied = AppliedTorque()
    assert torque_pieces(applied.schedule, 0, 10) == [(0, 10, (0.0, 0.0))]
    applied.add(0, (1.0, 1.0))
    applied.add(4, (0.0, 0.0))  # the watchdog's zero
    applied.add(2, (2.0, 2.0))  # computed from an older pose, arrived after the zero
    applied.add(12, (3.0, 3.0))
    assert torque_pieces(applied.schedule, 0, 10) == [(0, 4, (1.0, 1.0)), (4, 10, (2.0, 2.0))]
    assert torque_pieces(applied.schedule, 5, 20) == [(5, 12, (2.0, 2.0)),
                                                      (12, 20, (3.0, 3.0))]
    assert applied.newest_stamp == 12
    applied.forget_before(5)
    assert [start for start, _ in applied.schedule] == [4, 12]
    assert torque_pieces(applied.schedule, 10, 12) == [(10, 12, (2.0, 2.0))]


@pytest.mark.parametrize('stamp, torque, clock, dropped', [
    (20, (1.0, 1.0), 25, None),
    (10, (1.0, 1.0), 25, 'not newer'),  # released out of order
    (15, (1.0, 1.0), 25, 'not newer'),  # a repeat
    (16, (1.0, 1.0), 30, 'older than command_timeout'),  # held back by a link
    (5, (0.0, 0.0), 100, None),  # zero is always applied
])
def test_stale_command(stamp, torque, clock, dropped):
    reason = stale_command(stamp, torque, 15, clock, 10)
    assert reason is None if dropped is None else dropped in reason


def test_discovery_range_is_localhost_unless_the_user_chooses():
    """#9: processes.py forced LOCALHOST; the user chooses by OFC_DISCOVERY_RANGE or a flag."""
    robot_shell = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    assert ros_environment(71, base_env=robot_shell)[DISCOVERY_RANGE_VARIABLE] == 'LOCALHOST'
    chosen = {DISCOVERY_RANGE_VARIABLE: 'subnet'}
    assert ros_environment(71, base_env=chosen)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert ros_environment(71, base_env=chosen, discovery='OFF')[
        'ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'OFF'
    with pytest.raises(ValueError, match=DISCOVERY_RANGE_VARIABLE):
        ros_environment(71, base_env={DISCOVERY_RANGE_VARIABLE: 'LAN'})
    args = build_parser().parse_args(['--scenario', 'paper-1', '--out', 'x',
                                      '--discovery-range', 'subnet'])
    assert args.discovery_range == 'SUBNET'
    assert build_parser().parse_args(['--scenario', 'paper-1', '--out', 'x']).discovery_range \
        is None


def stamped_torque(stamp_ns, tau):
    return torque_message(stamp_ns, tau)


def test_realtime_plant_drops_stale_torques(harness):  # noqa: F811
    """#9: after a link outage a burst of stale torques must not reach the wheels."""
    h = harness(PlantSimulator, {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0})
    torques = h.probe.create_publisher(JointState, 'wheel_torque', 50)
    assert h.spin_until(lambda: torques.get_subscription_count() > 0)
    rejected = h.node.diagnostics.rejected
    now = h.node.get_clock().now().nanoseconds
    # Released by the link 2 s late: computed from poses older than command_timeout (0.2 s).
    # One by one: the plant's queue is 5 deep (a burst overflows it, which hides the check).
    for k in range(32):
        torques.publish(stamped_torque(now - 2_000 * MS + k * 10 * MS, (100.0 + k, 100.0)))
        assert h.spin_until(lambda: h.node.diagnostics.counts['wheel_torque'] == k + 1)
    assert sum(rejected.values()) == 32
    assert h.node.torque == (0.0, 0.0)
    assert rejected['torque computed from a pose older than command_timeout: dropped'] == 32
    fresh = (30.0, -10.0)
    now = h.node.get_clock().now().nanoseconds
    torques.publish(stamped_torque(now - 10 * MS, fresh))
    assert h.spin_until(lambda: h.node.torque == fresh)
    # Released out of order, and a repeat: not newer than the newest applied.
    torques.publish(stamped_torque(now - 20 * MS, (50.0, 50.0)))
    assert h.spin_until(lambda: sum(rejected.values()) == 33)
    torques.publish(stamped_torque(now - 10 * MS, (60.0, 60.0)))
    assert h.spin_until(lambda: sum(rejected.values()) == 34)
    assert h.node.torque in (fresh, (0.0, 0.0))  # zero if the command watchdog ran
    # The zeros of the controller's watchdog carry its clock: always applied.
    torques.publish(stamped_torque(now - 1_000 * MS, fresh))
    assert h.spin_until(lambda: sum(rejected.values()) == 35)
    torques.publish(stamped_torque(now - 5_000 * MS, (0.0, 0.0)))
    assert h.spin_until(lambda: h.node.diagnostics.counts['wheel_torque'] == 37)
    assert h.spin_until(lambda: h.node.torque == (0.0, 0.0))
    assert sum(rejected.values()) == 35


def test_realtime_plant_can_take_the_unstamped_array(harness):  # noqa: F811
    h = harness(PlantSimulator, {'clock_mode': 'realtime', 'command_input': 'array',
                                 'emergency_stop.wait': 0.0})
    commands = h.probe.create_publisher(Float64MultiArray, 'effort_controller/commands', 10)
    assert h.spin_until(lambda: commands.get_subscription_count() > 0)
    commands.publish(Float64MultiArray(data=[12.0, -3.0]))  # joints: right, left
    assert h.spin_until(lambda: h.node.torque == (12.0, -3.0))


def stamp_ns(message):
    return message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec


def test_realtime_plant_reports_each_applied_torque_stamped_when_applied(harness):  # noqa: F811
    """#18: joint_states has the effort at each change, not only at the next period's tick."""
    # No command watchdog: its zero would be a change too.
    h = harness(PlantSimulator, {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0,
                                 'command_timeout': 0.0})
    torques = h.probe.create_publisher(JointState, 'wheel_torque', 10)
    h.listen(JointState, 'joint_states')
    h.listen(PoseStamped, 'pose')
    efforts, poses = h.received['joint_states'], h.received['pose']
    assert h.spin_until(lambda: torques.get_subscription_count() > 0 and len(efforts) > 3
                        and len(poses) > 3)
    # The periodic samples, at the poses' stamps: zero before any command.
    assert {stamp_ns(m) for m in efforts} >= {stamp_ns(m) for m in poses[1:3]}
    assert all(tuple(m.effort) == (0.0, 0.0) for m in efforts)
    sent_ns = h.node.get_clock().now().nanoseconds
    fresh = (30.0, -10.0)
    torques.publish(stamped_torque(sent_ns - 10 * MS, fresh))

    def changed():
        return next((stamp_ns(m) for m in efforts if tuple(m.effort) == fresh), None)

    # Until the period's sample after the change is in too.
    assert h.spin_until(lambda: changed() is not None and any(
        stamp_ns(m) > changed() for m in efforts))
    change_ns = changed()
    pose_stamps = {stamp_ns(m) for m in poses}
    # Stamped when the plant applied it: after it was sent, between two periods' samples,
    # not at a pose's stamp (the old report came at the next tick, with its stamp).
    assert change_ns >= sent_ns
    assert change_ns not in pose_stamps
    after = [m for m in efforts if stamp_ns(m) > change_ns]
    assert [tuple(m.effort) for m in after] == [fresh] * len(after)
    assert h.spin_until(lambda: stamp_ns(after[0]) in {stamp_ns(m) for m in poses})


class FakeClock:

    def __init__(self):
        self.now = 0

    def __call__(self):
        return self.now


@pytest.mark.parametrize('latency_ms, missed, late', [(3, 0, 0), (12, 0, 100), (25, 0, 100)])
def test_loop_timing_counts_a_steady_delay_as_late_not_missed(latency_ms, missed, late):
    """#9: with 5 ms each way at 100 Hz every period was reported missed, but none is."""
    clock = FakeClock()
    timing = LoopTiming(10 * MS, clock)
    events = []
    for k in range(100):
        events += [(k * 10 * MS, 'pose', k), (k * 10 * MS + latency_ms * MS, 'torque', k)]
    for time_ns, kind, k in sorted(events, key=lambda e: (e[0], e[1] == 'pose')):
        clock.now = time_ns
        if kind == 'pose':
            timing.pose_published(k)
        else:
            timing.torque_arrived(k)
    counted = timing.poses
    assert timing.missed == missed
    assert timing.late == pytest.approx(late / 100 * counted, abs=3)
    report = timing.report()
    assert f'latency p50 {latency_ms * 1000 + 5:.1f} us' in report
    assert 'unanswered 0 poses' in report


def test_loop_timing_counts_the_periods_without_a_new_torque():
    clock = FakeClock()
    timing = LoopTiming(10 * MS, clock)
    for k in range(50):
        clock.now = k * 10 * MS
        timing.pose_published(k)
        if not 20 <= k < 30:  # ten poses lost on the way
            clock.now += 4 * MS
            timing.torque_arrived(k)
    clock.now = 2_000 * MS
    assert timing.missed == 10
    assert timing.late == 0
    assert 'unanswered 10 poses' in timing.report()
    assert 'missed 10 (20.41 %) periods without a new torque' in timing.report()


def test_realtime_loop_converges_on_the_measured_effort(tmp_path, request):
    """#9.5: the observer on the plant's joint_states effort, as a ros2_control robot has it."""
    summary, _ = run_loop(tmp_path, request, 'effort', '--scenario', 'paper-1', '--clock',
                          'realtime', '--rate', '100', '--duration', '12', '--quiet', '--set',
                          'observer.torque_source=joint_states', '--set',
                          # The observer does not take wheel_torque then: do not wait for it.
                          'controller.expected_subscribers.wheel_torque=2', wall_limit=120)
    assert summary['status'] == 'complete'
    observer = summary['diagnostics']['/observer']
    # Counted against the poses in the same snapshot: the plant publishes joint_states once a
    # period, as it does poses, and a loaded machine drops periods of both (a count against
    # the wall duration failed at 1072 of 1080).
    assert int(observer['joint_states received']) >= 0.9 * int(observer['pose received']) > 0, \
        observer
    assert 'wheel_torque received' not in observer
    errors = summary['err_norm_at']
    assert errors['10'] < 0.1 * errors['1']
    assert summary['final']['err_norm'] < 0.1
    assert summary['all_finite']


def test_a_re_activated_realtime_plant_goes_on_from_its_own_time(harness):  # noqa: F811
    # Paused while inactive, it goes on from its time as from its state: an event scheduled
    # at a plant time (paper-1's impact at t_m) must not come a second time.
    h = harness(PlantSimulator, {'clock_mode': 'realtime', 'emergency_stop.wait': 0.0})
    assert h.spin_until(lambda: h.node.position_ns > 50 * MS)
    assert h.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    paused = h.node.position_ns
    assert h.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert h.node.position_ns == paused  # not 0: that would replay every event from t = 0
    # Its stamps stay on the clock: the plant's time moves on from there.
    assert h.node.start_ns + paused <= h.node.get_clock().now().nanoseconds
    assert h.spin_until(lambda: h.node.position_ns > paused)


def test_observer_gives_no_estimate_while_every_torque_is_refused(harness):  # noqa: F811
    """Joint names that do not match: no estimate on zero torque, for the controller to use."""
    h = harness(ObserverNode, {'clock_mode': 'realtime', 'torque_source': 'joint_states',
                               'max_gap': 0.05})
    # Before any torque the robot is not driven: the estimate of the first pose goes out.
    poses, torques, estimates, base = start_observer(h, 'joint_states')
    renamed = joint_states((20.0, -5.0))
    renamed.name = ['wheel_l', 'wheel_r']
    torques.publish(renamed)
    assert h.spin_until(lambda: h.node.diagnostics.counts['joint_states'] == 1)
    poses.publish(pose_message(base + 10 * MS, *ETA_1))
    assert h.spin_until(lambda: h.node.diagnostics.rejected[POSE_WITHOUT_TORQUE] == 1)
    text, level = h.node.diagnostics.state
    assert level == DiagnosticStatus.ERROR and 'refused' in text
    # A torque taken again: estimates again, from the next pose.
    torques.publish(joint_states((20.0, -5.0)))
    assert h.spin_until(lambda: h.node.diagnostics.counts['joint_states'] == 2)
    poses.publish(pose_message(base + 20 * MS, *ETA_1))
    assert h.spin_until(lambda: len(estimates) == 2)
    assert h.node.diagnostics.state == ('estimating', DiagnosticStatus.OK)

"""
Start-up and run time as a robot owner meets them (issue #20 C1, C2 and C5), multi-process.

The plant simulator, observer, controller and reference run as a user starts them, each with
``config/paper_1.yaml`` alone, in an order and with delays that a robot meets: the robot up
2.4 s after the controller, with or without a stop publisher (C1), or the robot up first and the
nodes one by one after it (C2). The plant takes ``emergency_stop.wait: 0``: it stands for a
robot whose drive applies what it is sent, so that the start of the suite is what is measured.
This test's own node records the poses, the previews, ``tracking_start``, the estimates, the
torques and ``/diagnostics``, and plays the operator's latched stop (released) when there is one.

What is compared: the tracking error norm of the recorded poses against the reference at their
stamps (t = stamp - the reference's t = 0, from its previews), at t = 1 and 2 s, with the
library's sampled run at 100 Hz. Everything is conditioned on stamps and counted messages; the
delays only set the order of the starts.
"""

from contextlib import contextmanager
from decimal import Decimal
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
import numpy as np
from ofc_nodes.diagnostics import START_TOLERANCE_NS
from ofc_nodes.qos import LATCHED_QOS, START_QOS, STOP_QOS
from ofc_nodes.reference_message import from_message
from ofc_nodes.tools.processes import ProcessGroup, ros_environment
from ofc_robot.reference import NearestBranch
from ofc_robot.resources import resolve_config
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate_sampled
import pytest
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from starved_runs import first_unstarved_run
from std_msgs.msg import Bool, Header
from trajectory_msgs.msg import MultiDOFJointTrajectory

pytestmark = pytest.mark.timeout(400)

PAPER_1 = str(resolve_config('paper_1'))
PERIOD_NS = 10_000_000  # paper_1: 100 Hz
CHECK_TIMES = (1.0, 2.0)
# The error norm within this fraction of the library's. What is left between the two is the
# zero torque from t = 0 until the reference's first preview reaches the controller (two hops:
# tracking_start to the reference, its preview back), about 1 % per 10 ms (test_outside_robot
# measures the same); 10 % leaves some 100 ms for it on a loaded machine, where c594523 was
# 35 % to 370 % above the library (issue #20 C1 measured 34 % and 51 %).
TOLERANCE = 0.10
# A run whose first torque of the law came later than this after t = 0 runs again, at most
# ATTEMPTS times (see the test).
PROMPT_MS = 50.0
ATTEMPTS = 5
# Bound on any wait for the processes [s]: generous, only reached when broken.
PATIENCE = 120.0
STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                    reliability=ReliabilityPolicy.RELIABLE)


def stamp_ns(header):
    """Return a header's stamp [ns]."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class Loop:
    """The four nodes as processes, and a node of this test that records what they say."""

    def __init__(self, group, domain_id, stop_publisher):
        self.group = group
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context, domain_id=domain_id)
        node = self.node = rclpy.create_node('startup_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(node)
        self.poses, self.estimates, self.torques, self.starts = [], [], [], []
        self.reference_starts, self.diagnostics = [], {}
        node.create_subscription(PoseStamped, 'pose', lambda m: self.poses.append(
            (stamp_ns(m.header), m.pose)), STREAM)
        node.create_subscription(Odometry, 'state_estimate', lambda m: self.estimates.append(
            stamp_ns(m.header)), STREAM)
        node.create_subscription(JointState, 'wheel_torque', self._on_torque, STREAM)
        self.first_torque_ns = None  # stamp of the first torque of the law [ns]
        node.create_subscription(Header, 'tracking_start', lambda m: self.starts.append(
            stamp_ns(m)), START_QOS)
        node.create_subscription(MultiDOFJointTrajectory, 'reference_trajectory',
                                 lambda m: self.reference_starts.append(from_message(m)[0]),
                                 LATCHED_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 QoSProfile(depth=100))
        if stop_publisher:
            # The operator's stop, released and latched, up before every node.
            self.stop = node.create_publisher(Bool, 'emergency_stop', STOP_QOS)
            self.stop.publish(Bool(data=False))

    def _on_torque(self, message):
        self.torques.append(tuple(message.effort))
        if self.first_torque_ns is None and any(message.effort):
            self.first_torque_ns = stamp_ns(message.header)

    def _on_diagnostics(self, array):
        for status in array.status:
            values = {kv.key: kv.value for kv in status.values}
            self.diagnostics.setdefault(status.name, []).append((status.message, values))

    def start(self, node, *overrides, name=None):
        """Start a node as a user does, with the scenario's file; wait until it is ready."""
        command = [sys.executable, '-m', f'ofc_nodes.{node}', '--ros-args', '--params-file',
                   PAPER_1]
        for override in overrides:
            command += ['-p', override]
        process = self.group.start(name or node, command)
        ready = 'plant simulator ready' if node == 'plant_simulator' else f'{node} ready'
        give_up = time.monotonic() + PATIENCE
        while ready not in process.log_text():
            assert process.running and time.monotonic() < give_up, process.log_text()
            self.spin(0.05)

    def spin(self, seconds):
        """Spin the recorder for about ``seconds``."""
        until = time.monotonic() + seconds
        while time.monotonic() < until:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, condition, what):
        """Spin until ``condition()``; fail with the nodes' logs after ``PATIENCE``."""
        give_up = time.monotonic() + PATIENCE
        while not condition():
            assert time.monotonic() < give_up, f'{what}:\n' + '\n'.join(
                p.log_text() for p in self.group)
            self.executor.spin_once(timeout_sec=0.01)

    def run_until(self, t):
        """Spin until a pose stamped ``t`` [s] after the reference's t = 0 is recorded."""
        self.spin_until(lambda: self.reference_starts and self.poses and self.poses[-1][0] >=
                        self.reference_starts[0] + int(t * 1e9), f'no pose at t = {t} s')

    def set_parameter(self, node, name, value):
        """Set a parameter of a node through its parameter service; return the result."""
        client = self.node.create_client(SetParameters, f'/{node}/set_parameters')
        self.spin_until(lambda: client.service_is_ready(), f'no parameter service on {node}')
        future = client.call_async(SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]))
        self.spin_until(future.done, f'no answer from {node}')
        return future.result().results[0]

    def tracking_errors(self):
        """Return ``(t, error, library's error)`` at ``CHECK_TIMES``."""
        scenario = load_scenario('paper_1')
        reference = NearestBranch(scenario.make_reference(), scenario.initial_pose[2])
        library = simulate_sampled(scenario, 100.0, duration=CHECK_TIMES[-1] + 0.5).columns
        start = self.reference_starts[0]
        stamps = np.array([s for s, _ in self.poses])
        results = []
        for t_check in CHECK_TIMES:
            index = int(np.argmin(np.abs(stamps - (start + int(t_check * 1e9)))))
            pose = self.poses[index][1]
            yaw = 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)
            t = (stamps[index] - start) / 1e9
            sample = reference.sample(t)
            cos_p, sin_p = math.cos(yaw), math.sin(yaw)
            dx, dy = pose.position.x - sample.x_d, pose.position.y - sample.y_d
            x_e, y_e = cos_p * dx + sin_p * dy, -sin_p * dx + cos_p * dy
            phi_e = math.remainder(yaw - sample.phi_d, 2.0 * math.pi)
            expected = float(np.interp(t, library['t'], library['err_norm']))
            results.append((round(t, 3), math.sqrt(x_e * x_e + y_e * y_e + phi_e * phi_e),
                            expected))
        return results

    def messages(self, node):
        """Return the status messages that ``node`` published on /diagnostics."""
        return [message for message, _ in self.diagnostics.get(f'/{node}', [])]

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def running_loop(tmp_path, domain_id, order, stop_publisher):
    """Start the nodes in ``order``, ``(node, delay before it [s], overrides...)``."""
    with ProcessGroup(log_dir=tmp_path, env=ros_environment(domain_id), wall_limit=300) as group:
        loop = Loop(group, domain_id, stop_publisher)
        try:
            for node, delay, *overrides in order:
                loop.spin(delay)
                loop.start(node, *overrides)
            yield loop
        finally:
            loop.close()


# The plant applies what it is sent from its start (see the module's docstring).
ROBOT = ('plant_simulator', 'emergency_stop.wait:=0.0')
ROBOT_LATE = [('reference', 0.0), ('observer', 0.0), ('controller', 0.0),
              (ROBOT[0], 2.4, ROBOT[1])]
ROBOT_FIRST = [(ROBOT[0], 0.0, ROBOT[1]), ('reference', 1.0), ('observer', 1.0),
               ('controller', 1.0)]


@pytest.mark.parametrize('order, stop_publisher', [
    (ROBOT_LATE, True), (ROBOT_LATE, False), (ROBOT_FIRST, True)],
    ids=['robot-late', 'robot-late-no-stop-publisher', 'robot-first'])
def test_the_suite_starts_together_and_tracks_as_the_library(tmp_path, request, order,
                                                             stop_publisher):
    # On a starved machine a node may be descheduled for 200 ms between t = 0 and the first
    # torque (the two hops, see TOLERANCE): that run is not the start compared with, so it
    # runs again, at most ATTEMPTS times; the first prompt run must meet TOLERANCE.

    def run(folder, domain_id):
        results, first_torque_ms, observer_lag_ms = start_and_compare(
            folder, domain_id, order, stop_publisher)
        return results, not (first_torque_ms <= PROMPT_MS and observer_lag_ms == 0), (
            f'(t, error, library) {results}; first torque {first_torque_ms:.0f} ms after t = 0; '
            f'the observer started {observer_lag_ms:.0f} ms after it')

    results, reports = first_unstarved_run(
        tmp_path, request, ATTEMPTS, run,
        'no run had its first torque within 50 ms of t = 0 and its observer started at t = 0 '
        '(a starved machine, or a start that leaves the robot behind its reference)')
    assert all(abs(error / expected - 1.0) < TOLERANCE for _, error, expected in results), \
        '\n'.join(reports)


def start_and_compare(tmp_path, ros_domain, order, stop_publisher):
    """
    Run the loop once and check its one start.

    Returns the tracking errors, when the law's first torque came after t = 0 [ms] and when
    the pose that the observer started again from was stamped after t = 0 [ms].
    """
    with running_loop(tmp_path, ros_domain, order, stop_publisher) as loop:
        loop.run_until(CHECK_TIMES[-1] + 0.05)
        loop.spin_until(lambda: len(loop.messages('observer')) >= 1 and
                        len(loop.messages('controller')) >= 1, 'no diagnostics')
        results = loop.tracking_errors()
        first_torque_ms = (loop.first_torque_ns - loop.reference_starts[0]) / 1e6
        print(f'(t, error, library) {results}; first torque of the law {first_torque_ms:.0f} '
              'ms after t = 0')
        # One start: the controller's tracking_start is the reference's t = 0 and the pose the
        # observer started from.
        assert len(loop.starts) == 1, loop.starts
        start = loop.starts[0]
        assert set(loop.reference_starts) == {start // 1000 * 1000}
        # The observer starts again at that pose, or, when the announcement reached it only
        # after a later pose (a starved machine: seen with two test workers on two cores), at
        # the newest, warning with both stamps beyond a period. Such a run is not prompt.
        observer_values = loop.diagnostics['/observer'][-1][1]
        observer_started = observer_values['start: estimate started at [s]']
        if observer_started == f'{start / 1e9:.6f}':
            observer_lag_ms = 0.0
            for node in ('observer', 'controller'):
                assert not [m for m in loop.messages(node) if 'start:' in m], loop.messages(node)
            return results, first_torque_ms, observer_lag_ms
        # The value has the diagnostic's resolution, 1 us, and the observer warns on exact
        # nanoseconds: the lag is the pose's own stamp's when this node saw that pose (its
        # subscription is best effort), else the value's to within 1 us.
        started = [ns for ns, _ in loop.poses if f'{ns / 1e9:.6f}' == observer_started]
        observer_lag_ms = ((started[0] - start) / 1e6 if started else
                           float((Decimal(observer_started) * 10**9 - start) / 10**6))
        assert observer_lag_ms > 0, (observer_started, start)
        if observer_lag_ms > max(PERIOD_NS, START_TOLERANCE_NS) / 1e6:
            assert [m for m in loop.messages('observer')
                    if f"start: the observer's estimate at {observer_started} s" in m
                    and f'({start / 1e9:.6f} s)' in m], loop.messages('observer')
    return results, first_torque_ms, observer_lag_ms


def test_a_reference_that_starts_before_the_controller_can_drive_is_reported(tmp_path,
                                                                             ros_domain):
    # start_mode first_pose with no stop publisher: t = 0 at the robot's first pose, before the
    # controller even starts, and it waits emergency_stop.wait (3 s) for the stop after that.
    order = [('reference', 0.0, 'start_mode:=first_pose'), (ROBOT[0], 0.0, ROBOT[1]),
             ('observer', 0.0), ('controller', 0.0)]
    with running_loop(tmp_path, ros_domain, order, False) as loop:
        loop.spin_until(lambda: any('start: the first pose the controller could drive from'
                                    in m for m in loop.messages('controller')),
                        'no warning of the late start')
        warning = next(m for m in loop.messages('controller') if 'start: the first' in m)
        values = loop.diagnostics['/controller'][-1][1]
        lag = float(values['start: first pose it could drive from [s]']) - \
            float(values['start: reference t = 0 [s]'])
    assert lag > 0.5, values
    assert f"{lag:.3f} s after the reference's t = 0" in warning, warning


def test_a_parameter_change_does_not_interrupt_the_estimates(tmp_path, request):
    # A run in which the machine starved the plant is not the one this is about: its own
    # poses then skip periods, so the estimates and torques after them do too, wherever the
    # change was. Such a run goes again (largest_period_gap below).

    def run(folder, domain_id):
        with running_loop(folder, domain_id, ROBOT_FIRST, True) as loop:
            loop.run_until(1.0)
            changed_at = loop.poses[-1][0]
            for node in ('observer', 'controller'):
                result = loop.set_parameter(node, 'max_pose_jump', 0.3)
                assert result.successful, result.reason
            loop.run_until(2.0)
            tracking = next(i for i, torque in enumerate(loop.torques) if any(torque))
            zero_torques = sum(1 for torque in loop.torques[tracking:] if not any(torque))
            # The gaps within 0.5 s of the change, its ends included: estimates that stop
            # there leave a gap as long as the rest of the window.
            window = (changed_at - 500_000_000, changed_at + 500_000_000)
            estimates = np.array(loop.estimates)
            around = estimates[(estimates > window[0]) & (estimates < window[1])]
            largest_gap = largest_period_gap(np.concatenate(([window[0]], around, [window[1]])))
            # The plant's poses over the span of the two checks: from the law's first torque
            # or the window's start, whichever is first, on.
            poses = np.array([stamp for stamp, _ in loop.poses])
            plant_gap = largest_period_gap(poses[poses >= min(loop.first_torque_ns, window[0])])
            watchdog = [m for m in loop.messages('controller') if 'no fresh' in m]
        report = (f'largest gap between estimates {largest_gap / 1e6:.1f} ms, {zero_torques} '
                  f'zero torques after tracking began, watchdog {watchdog}; largest gap between '
                  f"the plant's poses {plant_gap / 1e6:.1f} ms")
        print(report)
        return (largest_gap, zero_torques, watchdog), plant_gap > 2 * PERIOD_NS, report

    (largest_gap, zero_torques, watchdog), reports = first_unstarved_run(
        tmp_path, request, ATTEMPTS, run,
        "in every run the plant's own poses skipped periods (a starved machine)")
    assert largest_gap <= 2 * PERIOD_NS, (f'estimates {largest_gap / 1e6:.1f} ms apart',
                                          reports)
    assert zero_torques == 0 and not watchdog, (zero_torques, watchdog, reports)


def largest_period_gap(stamps):
    """Return the largest time between two consecutive stamps [ns], at least two of them."""
    return int(np.diff(stamps).max())


def test_a_restarted_reference_goes_on_from_the_same_start(tmp_path, ros_domain):
    with running_loop(tmp_path, ros_domain, ROBOT_FIRST, True) as loop:
        loop.run_until(1.0)
        start = loop.reference_starts[0]
        loop.group['reference'].stop()
        count = len(loop.reference_starts)
        loop.start('reference', name='reference_restarted')
        loop.spin_until(lambda: len(loop.reference_starts) > count + 2,
                        'no preview after the restart')
        restarted = set(loop.reference_starts[count:])
    # The controller's latched tracking_start again: not a new t = 0, not a replay from t = 0.
    assert restarted == {start}

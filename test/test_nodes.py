"""In-process tests of each node: publish into one node, check what it publishes."""

import math
import re
import sys

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
import numpy as np
from ofc_nodes.controller import controller_specs, ControllerNode
from ofc_nodes.messages import (ns_to_stamp, quaternion_to_yaw, stamp_to_ns, yaw_to_quaternion)
from ofc_nodes.observer import ObserverNode
from ofc_nodes.parameters import ConfigurationError, DEFAULT_JOINTS, shared_specs
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.qos import LATCHED_QOS, STREAM_QOS
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.reference_message import from_message, to_message
from ofc_nodes.tools.discovery import wait_for_peers
from ofc_nodes.tools.processes import allocate_domain_id, ManagedProcess, ros_environment
from ofc_nodes.tools.recorder import Recorder
from ofc_robot.controller import control_law, ControllerGains
from ofc_robot.observer import observer_step, velocity_estimate
from ofc_robot.resources import resolve_config
from ofc_robot.sampled import held_torque, observer_state_from_estimate
from ofc_robot.scenario import load_scenario, scenario_from_parameters
from ofc_robot.simulation import advance_plant
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

SCENARIO = load_scenario('paper-1')


def pose_message(stamp_ns, x, y, yaw):
    message = PoseStamped()
    message.header.stamp = ns_to_stamp(stamp_ns)
    message.header.frame_id = 'odom'
    message.pose.position.x, message.pose.position.y = x, y
    q = message.pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(yaw)
    return message


def torque_message(stamp_ns, tau):
    message = JointState()
    message.header.stamp = ns_to_stamp(stamp_ns)
    message.name = ['right_wheel_joint', 'left_wheel_joint']
    message.effort = list(tau)
    return message


def wire_yaw(yaw):
    """Return the yaw as it comes back from a quaternion."""
    q = PoseStamped().pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(yaw)
    return quaternion_to_yaw(q)


def test_observer_node_runs_the_library_observer(harness):
    h = harness(ObserverNode, {'clock_mode': 'lockstep'})
    h.listen(Odometry, 'state_estimate')
    poses = h.publisher(PoseStamped, 'pose')
    torques = h.publisher(JointState, 'wheel_torque')
    estimates = h.received['state_estimate']
    eta_0 = (-2.0, 2.0, -0.5)
    eta_1 = (-1.99, 2.01, -0.49)
    tau = (3.0, -1.0)
    poses.publish(pose_message(0, *eta_0))
    assert h.spin_until(lambda: len(estimates) == 1)
    # In lockstep the next pose waits for the torque computed from the previous one: once the
    # node has taken the pose, the torque goes out, and the next estimate must be the one
    # made with it (one publisher's messages arrive in order, so an estimate made without
    # the torque would come first).
    poses.publish(pose_message(10_000_000, *eta_1))
    assert h.spin_until(lambda: h.node.diagnostics.counts['pose'] == 2)
    torques.publish(torque_message(0, tau))
    assert h.spin_until(lambda: len(estimates) >= 2)
    observer = SCENARIO.make_observer()
    eta_0w = eta_0[:2] + (wire_yaw(eta_0[2]),)
    eta_1w = eta_1[:2] + (wire_yaw(eta_1[2]),)
    expected = observer_step(SCENARIO.initial_estimate, eta_0w, eta_1w, tau, 0.01, observer)
    _, _, v_hat, w_hat = velocity_estimate(eta_1w[2], expected, observer.model)
    message = estimates[1]
    assert message.header.stamp.nanosec == 10_000_000
    assert message.twist.twist.linear.x == v_hat
    assert message.twist.twist.angular.z == w_hat
    assert (message.pose.pose.position.x, message.pose.pose.position.y) == expected[:2]
    # A repeated pose gets the same estimate again; an older one gets nothing: after the
    # older pose comes the next step, and its estimate must follow the repeat's directly.
    poses.publish(pose_message(10_000_000, *eta_1))
    assert h.spin_until(lambda: len(estimates) >= 3)
    assert estimates[2].twist.twist.linear.x == v_hat
    poses.publish(pose_message(0, *eta_0))
    torques.publish(torque_message(10_000_000, tau))
    poses.publish(pose_message(20_000_000, -1.98, 2.02, -0.48))
    assert h.spin_until(lambda: estimates[-1].header.stamp.nanosec == 20_000_000)
    assert [e.header.stamp.nanosec for e in estimates] == [0, 10_000_000, 10_000_000,
                                                           20_000_000]


@pytest.mark.parametrize('scheme', ['zoh', 'midpoint'])
def test_controller_node_runs_the_library_law(harness, scheme):
    h = harness(ControllerNode, {'clock_mode': 'lockstep', 'emergency_stop.wait': 0.0,
                                 'sampling_scheme': scheme})
    h.listen(JointState, 'wheel_torque')
    reference = h.publisher(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    poses = h.publisher(PoseStamped, 'pose')
    estimates = h.publisher(Odometry, 'state_estimate')
    robot = SCENARIO.make_reference()
    times = [i * 5_000_000 for i in range(100)]
    reference.publish(to_message(0, times, [robot.sample(t / 1e9) for t in times], 'odom'))
    stamp = 200_000_000
    eta = (-1.5, 1.7, -0.3)
    poses.publish(pose_message(stamp, *eta))
    estimate = Odometry()
    estimate.header.stamp = ns_to_stamp(stamp)
    estimate.twist.twist.linear.x, estimate.twist.twist.angular.z = 0.4, -0.1
    estimates.publish(estimate)
    torques = h.received['wheel_torque']
    assert h.spin_until(lambda: len(torques) == 1)
    model = SCENARIO.make_model()
    measured = eta[:2] + (wire_yaw(eta[2]),)

    def reference_at(t):
        sample = robot.sample(t)
        return sample._replace(phi_d=wire_yaw(sample.phi_d))
    if scheme == 'zoh':
        expected = control_law(0.2, measured, 0.4, -0.1, reference_at(0.2),
                               SCENARIO.controller_gains, model)
    else:
        # The observer state of the estimate: its velocities at the measured yaw.
        x_hat = observer_state_from_estimate((0.0, 0.0, 0.0), 0.4, -0.1, measured[2], model)
        expected = held_torque(stamp, 10_000_000, [(stamp, measured)], x_hat, [],
                               reference_at, SCENARIO.controller_gains,
                               SCENARIO.make_observer()).output
    # X_hat comes back from (v_hat, w_hat): round-off only.
    np.testing.assert_allclose(torques[0].effort, (expected.tau_1, expected.tau_2),
                               rtol=1e-12)
    assert torques[0].header.stamp.nanosec == stamp


def test_reference_node_publishes_the_profile(harness):
    h = harness(ReferenceNode, {'clock_mode': 'lockstep', 'horizon': 0.2, 'use_sim_time': 'true'})
    h.listen(MultiDOFJointTrajectory, 'reference_trajectory', LATCHED_QOS)
    received = h.received['reference_trajectory']
    assert h.spin_until(lambda: len(received) >= 1)
    start_ns, times, samples, estimated = from_message(received[0])
    assert start_ns == 0 and estimated == []
    # Every half period: the midpoint scheme reads the reference in the middle of each.
    assert times[0] == 0 and np.all(np.diff(times) == 5_000_000)
    assert times[-1] >= 200_000_000
    robot = SCENARIO.make_reference()
    for time_ns, sample in zip(times, samples):
        expected = robot.sample(time_ns / 1e9)
        np.testing.assert_allclose(sample, expected._replace(phi_d=wire_yaw(expected.phi_d)),
                                   rtol=1e-15, atol=1e-15)


def test_reference_without_derivatives_is_estimated_and_said(harness):
    h = harness(ControllerNode, {'clock_mode': 'lockstep', 'emergency_stop.wait': 0.0})
    robot = SCENARIO.make_reference()
    times = [i * 10_000_000 for i in range(5)]
    message = to_message(0, times, [robot.sample(t / 1e9) for t in times], 'odom')
    for point in message.points:
        point.accelerations = []
    _, _, samples, estimated = from_message(message)
    assert estimated == ['v_d_dot', 'w_d_dot', 'v_d_ddot']
    assert samples[2].v_d_dot == pytest.approx(robot.sample(0.02).v_d_dot, rel=1e-3)
    h.node._on_reference(serialize_message(message))
    assert h.node.warned_estimated


def test_plant_steps_only_on_the_torque_of_the_current_step(harness):
    h = harness(PlantSimulator, {'clock_mode': 'lockstep', 'expected_subscribers.pose': 1,
                                 'emergency_stop.wait': 0.0})
    h.listen(PoseStamped, 'pose')
    torques = h.publisher(JointState, 'wheel_torque')
    poses = h.received['pose']
    assert h.spin_until(lambda: len(poses) >= 1)
    assert poses[0].pose.position.x == -2.0
    assert h.node.diagnostics.state[0] == 'running (lockstep)'

    def first_pose_after(stamp_ns):
        """Return the first pose stamped later (a slow step may resend the current one)."""
        later = [p for p in poses if stamp_to_ns(p.header.stamp) > stamp_ns]
        return later[0] if later else None

    model = SCENARIO.make_model()
    tau = (20.0, 5.0)
    torques.publish(torque_message(0, tau))
    assert h.spin_until(lambda: first_pose_after(0) is not None)
    expected = advance_plant(SCENARIO.initial_pose + SCENARIO.initial_wheel_speeds, tau, 0,
                             10_000_000, model, SCENARIO.events, SCENARIO.max_substep)
    pose = first_pose_after(0)
    assert stamp_to_ns(pose.header.stamp) == 10_000_000
    assert (pose.pose.position.x, pose.pose.position.y) == expected[:2]
    assert quaternion_to_yaw(pose.pose.orientation) == pytest.approx(expected[2], abs=1e-15)
    # A repeat of the step-0 torque makes no step: the next step is the one of the step-1
    # torque that follows it (an extra step would have used the repeat's torque instead).
    torques.publish(torque_message(0, tau))
    tau_1 = (-4.0, 7.0)
    torques.publish(torque_message(10_000_000, tau_1))
    assert h.spin_until(lambda: first_pose_after(10_000_000) is not None)
    expected = advance_plant(expected, tau_1, 10_000_000, 20_000_000, model, SCENARIO.events,
                             SCENARIO.max_substep)
    pose = first_pose_after(10_000_000)
    assert stamp_to_ns(pose.header.stamp) == 20_000_000
    assert (pose.pose.position.x, pose.pose.position.y) == expected[:2]


def test_run_time_changes_are_validated_and_a_rejected_one_changes_nothing(harness):
    h = harness(ControllerNode, {'clock_mode': 'lockstep', 'emergency_stop.wait': 0.0})
    before = h.node.config
    results = h.node.set_parameters([Parameter('gains.lambda1', value=0.95)])
    assert not results[0].successful
    assert 'k* =' in results[0].reason
    assert h.node.config is before
    assert h.node.get_parameter('gains.lambda1').value == 0.5
    results = h.node.set_parameters([Parameter('gains.c1', value=3.0)])
    assert results[0].successful
    assert h.node.config.gains.c1 == 3.0


def test_the_declared_gain_range_is_what_controller_gains_accepts(ros_domain):
    """The descriptor's closed range lets through exactly the gains that Theorem 1 allows."""
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node('range_probe', context=context)
    try:
        specs = {spec.name: spec for spec in controller_specs()}
        for name in ControllerGains.names():
            spec = specs[f'gains.{name}']
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
            for value in (0.0, -0.0, -1e-300, math.ulp(0.0), 1e-12, 2.0, 1e300,
                          sys.float_info.max):
                try:
                    ControllerGains(**{name: value})
                    library = True
                except ValueError:
                    library = False
                ros = node.set_parameters([Parameter(spec.name, value=value)])[0].successful
                assert ros == library, (name, value)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_recorder_does_not_import_the_controller_node():
    code = ('import sys\nimport ofc_nodes.tools.recorder\n'
            'print(sorted(m for m in sys.modules if m.startswith("ofc_nodes.")))\n')
    result = ManagedProcess('import-recorder', [sys.executable, '-c', code],
                            env=ros_environment(0), wall_limit=120.0).start()
    assert result.wait(120.0) == 0, result.log_text()
    modules = result.log_text()
    assert 'ofc_nodes.reference_buffer' in modules and 'ofc_nodes.tools.recorder' in modules
    assert 'ofc_nodes.controller' not in modules


@pytest.mark.parametrize('module', ['controller', 'observer', 'plant_simulator', 'reference'])
def test_no_node_module_loads_scipy_interpolate(module):
    # 0.6 s of a node's start (ofc_robot.planning's splines, which only a plan needs).
    code = (f'import sys\nimport ofc_nodes.{module}\n'
            'print("scipy.interpolate" in sys.modules, "ofc_robot.planning" in sys.modules)\n')
    result = ManagedProcess(f'import-{module}', [sys.executable, '-c', code],
                            env=ros_environment(0), wall_limit=120.0).start()
    assert result.wait(120.0) == 0, result.log_text()
    assert result.log_text().split()[-2:] == ['False', 'True'], result.log_text()


CONFIGURED_REFERENCE = """
import sys
import rclpy
from ofc_nodes.reference import ReferenceNode
rclpy.init(args=['--ros-args', '--params-file', sys.argv[1]])
node = ReferenceNode()
print('configured', node.config.kind, 'scipy.interpolate' in sys.modules)
node.destroy_node()
rclpy.try_shutdown()
"""


@pytest.mark.parametrize('scenario, loaded', [
    ('goals_wait', True), ('goals', True), ('paper_2', False)])
def test_a_reference_that_takes_goals_loads_the_splines_when_configured(
        scenario, loaded, request):
    # Not at its first goal, which would wait 0.6 s for them, and its previews with it.
    path = str(resolve_config(scenario))
    result = ManagedProcess(f'configure-{scenario}', [
        sys.executable, '-c', CONFIGURED_REFERENCE, path],
        env=ros_environment(allocate_domain_id(request.node.nodeid)), wall_limit=120.0).start()
    assert result.wait(120.0) == 0, result.log_text()
    line = next(line for line in result.log_text().splitlines()
                if line.startswith('configured '))
    assert line.split()[-1] == str(loaded), result.log_text()


def test_unknown_parameter_stops_the_node_and_names_the_file(harness, tmp_path):
    path = tmp_path / 'typo.yaml'
    path.write_text('controller:\n  ros__parameters:\n    gains:\n      c9: 1.0\n')
    with pytest.raises(ConfigurationError, match=r'gains\.c9.*typo\.yaml'):
        harness(ControllerNode, params_file=str(path))


def test_wrong_type_stops_the_node_and_names_the_parameter(harness, tmp_path):
    path = tmp_path / 'int.yaml'
    path.write_text("/**:\n  ros__parameters:\n    rate_hz: '200'\n")
    with pytest.raises(ConfigurationError, match=r'rate_hz.*int\.yaml'):
        harness(ObserverNode, params_file=str(path))


@pytest.mark.parametrize('yaw', [0.0, 1.0, math.pi, -math.pi, -math.pi + 1e-9,
                                 math.pi - 1e-9, 3.0, -2.5, 7.0, -20.0])
def test_quaternion_round_trip(yaw):
    # The same angle (pi and -pi are one), in [-pi, pi].
    back = wire_yaw(yaw)
    assert -math.pi <= back <= math.pi
    assert math.remainder(back - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize('text, expected', [
    ('controller:\n  ros__parameters:\n    gains: {c1: [1.0,\n', 'bad.yaml'),
    ('/**/controller:\n  ros__parameters:\n    gains:\n      c1: -2.0\n', 'gains.c1'),
    ('/**/controller:\n  ros__parameters:\n    gains:\n      lambda1: 0.95\n', 'k\\* ='),
    ('/**/controller:\n  ros__parameters:\n    gians:\n      c1: 2.0\n', 'gians.c1'),
])
def test_a_bad_configuration_stops_the_node_at_start_up_with_a_reason(
        tmp_path, ros_domain, text, expected):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    process = ManagedProcess('controller', [sys.executable, '-m', 'ofc_nodes.controller',
                                            '--ros-args', '--params-file', str(path)],
                             env=ros_environment(ros_domain), log_dir=tmp_path, wall_limit=60)
    process.start()
    code = process.wait(50)
    process.stop(timeout=5.0)
    assert code == 2, process.log_text()
    assert re.search(expected, process.log_text('stderr')), process.log_text()


@pytest.mark.parametrize('node, specs', [
    ('plant_simulator', 'plant_specs'), ('observer', 'observer_specs'),
    ('controller', 'controller_specs'), ('reference', 'reference_specs')])
def test_ofc_sim_accepts_every_node_parameter(node, specs):
    """One scenario file serves both: ofc-sim must not reject a parameter that a node takes."""
    import importlib

    module = importlib.import_module(f'ofc_nodes.{node}')
    names = {spec.name.split('.', 1)[0] for spec in getattr(module, specs)()}
    shared = {spec.name.split('.', 1)[0] for spec in shared_specs()}
    document = {f'/**/{node}': {'ros__parameters': {}}}
    for name in sorted(names - shared):
        document[f'/**/{node}']['ros__parameters'] = {name: None}
        try:
            scenario_from_parameters(document, 'all.yaml')
        except ValueError as error:
            assert 'unknown parameter' not in str(error), (node, name, str(error))


def test_the_recorder_is_polled_and_takes_every_waiting_message(ros_domain, tmp_path):
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    recorder = Recorder('', tmp_path / 'bag', tuple(DEFAULT_JOINTS), context=context)
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)  # only the probe: nothing spins the recorder
    try:
        publisher = probe.create_publisher(PoseStamped, 'pose', STREAM_QOS)
        wait_for_peers(probe, [publisher], timeout=10.0)
        stamps = [10_000_000 * k for k in range(300)]
        for stamp in stamps:
            publisher.publish(pose_message(stamp, 0.001 * stamp / 1e7, 0.0, 0.1))
        for _ in range(500):
            recorder.poll(0.01)
            if len(recorder.poses) == len(stamps):
                break
        assert sorted(recorder.poses) == stamps
        assert recorder.counts['/pose'] == len(stamps)
        assert recorder.poses[stamps[-1]] == pytest.approx((0.299, 0.0, 0.1))
    finally:
        recorder.close()
        executor.shutdown()
        probe.destroy_node()
        recorder.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('node_class', [ControllerNode, ObserverNode])
@pytest.mark.parametrize('clock_mode', ['realtime', 'lockstep'])
def test_the_polling_timer_stops_once_the_gate_opens_in_real_time(harness, node_class,
                                                                  clock_mode):
    """Real time: every message processes what is ready; lockstep polls for its clock."""
    h = harness(node_class, {'clock_mode': clock_mode})
    h.spin_until(lambda: False, 0.3)
    assert h.node.gate.ready()
    polling = [t for t in h.node.timers if t.timer_period_ns == 10_000_000]
    assert len(polling) == 1
    assert polling[0].is_canceled() == (clock_mode == 'realtime')

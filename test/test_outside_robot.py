"""
Acceptance test of issue #9: an outside robot drives the observer, controller and reference.

The robot is written here, not taken from ``plant_simulator``: its own RK4 of model (1) (the
model's equations from ``ofc_robot.model``, as a user has their own), in its own process,
speaking only the documented topics. It publishes ``geometry_msgs/PoseStamped`` in ``odom`` at
100 Hz, stamped on its own clock (wall time), with the yaw wrapped into the quaternion, BEST_EFFORT
as many drivers do (or RELIABLE); it takes ``effort_controller/commands``
(``std_msgs/Float64MultiArray`` in the order of ``joints``) as ros2_control's
JointGroupEffortController does: a RELIABLE, VOLATILE, KEEP_LAST subscription, each command
applied from the moment it arrives. The three nodes are started as a user starts them, with
``config/paper_1.yaml`` and no other parameter.

What is checked: the tracking error norm at reference times t = 1, 2, 5 and 10 s lies within
5 % of the library's sampled run at 100 Hz. The error is computed from the robot's own record
of its state at each pose stamp and the reference at that stamp (t = stamp - the reference's
t = 0, which the reference publishes), so a loaded machine changes what is compared only
through what it does to the loop itself.

Why 5 % holds, and what would break it. The loop differs from the library's sampled run in
three ways: each torque applies a pose-to-torque latency after its pose instead of at it; the
first pose may get zero torque (it reaches the controller at the same time as the reference,
which starts on it, so its preview may come second); and the poses are sampled on a jittery
timer. Run in the library (:func:`library_with_latency`), paper-1 at 100 Hz moves these error
norms by 0.7-1.1 % per 10 ms of latency, and by 0.6-1.2 % for one period of zero torque at the
start; jitter is taken care of by comparing at the stamps. So 5 % leaves room for about 40 ms
of latency. The test measures the latency (from the last pose published to the command's
arrival, on the robot's clock) and, when it fails, reports it with the deviation that the
library predicts for it: a failure that the latency does not explain is a defect, not load.

What 5 % cannot absorb is a watchdog dropout. On a starved machine (load 10-14 on 2 cores)
a robot process of normal priority was descheduled for 100-400 ms, about once per run: with no
pose for ``pose_timeout`` (0.1 s) the controller commands zero torque and fades the torque back
in over ``resume_ramp`` (0.5 s), as it must on a real robot, and the error norm after it
departed from the library's by 25 % to 130 % (at t = 5 s) while the latency (p50 2-4 ms)
explained less than 0.5 %. A real robot's hardware loop does not run at normal priority
(ros2_control's runs SCHED_FIFO), so the robot here runs SCHED_FIFO too where the system
permits it (``chrt``); the three nodes keep normal priority. That removed the stalls at the same
load. A run that had a dropout anyway is not the loop the library describes, so it is not
compared: the test counts the zero commands that the robot received after tracking began, runs
again (at most ``ATTEMPTS`` runs) while there were any, and fails, with every run's report, if no
run was free of them. A run without dropouts must meet 5 %.
"""

import argparse
import math
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

if __name__ != '__main__':
    from ofc_nodes.tools.processes import ProcessGroup, ros_environment
    from ofc_robot.reference import NearestBranch
    from ofc_robot.resources import resolve_config
    from ofc_robot.scenario import load_scenario
    from ofc_robot.simulation import simulate_sampled
    from starved_runs import first_unstarved_run

RATE_HZ = 100.0
CHECK_TIMES = (1.0, 2.0, 5.0, 10.0)
RUN_AFTER_FIRST_POSE = 10.6  # [s] of the robot's clock
TOLERANCE = 0.05
# Runs tried until one has no watchdog dropout (see the module's docstring).
ATTEMPTS = 3


def realtime_priority():
    """Return the command prefix that runs the robot SCHED_FIFO, or [] where not permitted."""
    command = ['chrt', '--fifo', '20']
    try:
        allowed = subprocess.run(command + ['true'], capture_output=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return []
    return command if allowed.returncode == 0 else []


REALTIME_PRIORITY = realtime_priority() if __name__ != '__main__' else []
NODES = ('reference', 'controller', 'observer')


# -- the outside robot ----------------------------------------------------------------------
def robot_parameters_from_yaml(path):
    """Return the robot section of a scenario's shared parameters, read as a user would."""
    import yaml

    document = yaml.safe_load(pathlib.Path(path).read_text())
    return document['/**']['ros__parameters']['robot'], \
        document['/**/plant_simulator']['ros__parameters']['initial_pose']


def rk4(model, state, torque, dt, max_substep=1e-3):
    """Advance model (1) by ``dt`` under a held torque, with classical RK4 substeps."""
    from ofc_robot.model import plant_derivative

    def rate(s):
        return np.array(plant_derivative(model, s[2], s[3], s[4], *torque))

    count = max(1, math.ceil(dt / max_substep))
    h = dt / count
    s = np.asarray(state, dtype=float)
    for _ in range(count):
        k1 = rate(s)
        k2 = rate(s + 0.5 * h * k1)
        k3 = rate(s + 0.5 * h * k2)
        k4 = rate(s + h * k3)
        s = s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


def run_robot(argv):
    """Run the robot's process: publish poses, take effort commands, log its states."""
    from geometry_msgs.msg import PoseStamped
    from ofc_robot.model import RobotModel, RobotParameters
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    parser = argparse.ArgumentParser()
    parser.add_argument('--reliability', choices=('best_effort', 'reliable'), required=True)
    parser.add_argument('--params-file', required=True)
    parser.add_argument('--out', required=True)
    args = parser.parse_args(argv)
    robot, initial_pose = robot_parameters_from_yaml(args.params_file)
    model = RobotModel(RobotParameters(**robot))
    joints = ['right_wheel_joint', 'left_wheel_joint']  # the nodes' default joint order
    rclpy.init()
    node = rclpy.create_node('outside_robot')
    pose_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                          reliability=ReliabilityPolicy[args.reliability.upper()],
                          durability=DurabilityPolicy.VOLATILE)
    # rclcpp::SystemDefaultsQoS of JointGroupEffortController's ~/commands.
    command_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
    publisher = node.create_publisher(PoseStamped, 'pose', pose_qos)
    state = np.array(list(initial_pose) + [0.0, 0.0])
    torque = [0.0, 0.0]
    clock = {'ns': None}
    log = {'stamp': [], 'state': [], 'command_ns': [], 'last_pose_ns': [], 'torque': []}

    def advance_to(now_ns):
        nonlocal state
        if clock['ns'] is not None and now_ns > clock['ns']:
            state = rk4(model, state, torque, (now_ns - clock['ns']) / 1e9)
        clock['ns'] = now_ns

    def on_command(message):
        now_ns = time.time_ns()
        if len(message.data) != len(joints) or not all(map(math.isfinite, message.data)):
            return
        advance_to(now_ns)
        by_joint = dict(zip(joints, message.data))
        torque[:] = [by_joint['right_wheel_joint'], by_joint['left_wheel_joint']]
        log['command_ns'].append(now_ns)
        log['last_pose_ns'].append(log['stamp'][-1] if log['stamp'] else 0)
        log['torque'].append(list(torque))

    subscription = node.create_subscription(Float64MultiArray, 'effort_controller/commands',
                                            on_command, command_qos)

    def publish_pose():
        now_ns = time.time_ns()
        advance_to(now_ns)
        message = PoseStamped()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        message.header.frame_id = 'odom'
        message.pose.position.x, message.pose.position.y = float(state[0]), float(state[1])
        yaw = math.remainder(state[2], 2.0 * math.pi)  # wrapped, as a driver reports it
        message.pose.orientation.z = math.sin(0.5 * yaw)
        message.pose.orientation.w = math.cos(0.5 * yaw)
        publisher.publish(message)
        log['stamp'].append(now_ns)
        log['state'].append(state.tolist())

    # The robot starts when the three nodes are up, as the library's run starts them
    # together: poses before that would let the observer converge before t = 0, which is a
    # different (better) run than the one compared with. The observer and the controller
    # take the pose; the reference takes it only for a recovery or a first_pose start (it
    # starts on the controller's tracking_start here), so it is known up by its previews.
    give_up = time.monotonic() + 120.0
    while time.monotonic() < give_up and not (
            publisher.get_subscription_count() >= 2 and subscription.get_publisher_count() >= 1
            and node.count_publishers('reference_trajectory') >= 1):
        rclpy.spin_once(node, timeout_sec=0.05)
    if time.monotonic() >= give_up:
        print('the observer, controller and reference did not all come up in 120 s',
              file=sys.stderr)
        return 1
    matched_at = time.monotonic()
    while time.monotonic() < matched_at + 1.0:  # the readers' side of discovery
        rclpy.spin_once(node, timeout_sec=0.05)
    node.create_timer(1.0 / RATE_HZ, publish_pose)
    first = None
    while True:
        rclpy.spin_once(node, timeout_sec=0.01)
        if log['stamp'] and first is None:
            first = log['stamp'][0]
        if first is not None and time.time_ns() - first > RUN_AFTER_FIRST_POSE * 1e9:
            break
    np.savez(args.out, stamp=np.array(log['stamp'], dtype=np.int64),
             state=np.array(log['state']), command_ns=np.array(log['command_ns'], dtype=np.int64),
             last_pose_ns=np.array(log['last_pose_ns'], dtype=np.int64),
             torque=np.array(log['torque']))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# -- the test -------------------------------------------------------------------------------
def library_with_latency(scenario, latency_ns, duration):
    """
    Return the error norms of the library's sampled loop with each torque applied late.

    As :func:`ofc_robot.simulation.simulate_sampled`, except that the torque computed from the
    pose at ``t_k`` applies from ``t_k + latency_ns`` (the previous one until then).

    Returns
    -------
    tuple of numpy.ndarray
        Times [s] and error norms at the samples.

    """
    from ofc_robot.controller import control_law
    from ofc_robot.observer import observer_step, velocity_estimate
    from ofc_robot.simulation import advance_plant, period_ns

    step_ns = period_ns(RATE_HZ)
    model, observer = scenario.make_model(), scenario.make_observer()
    plant = scenario.initial_pose + scenario.initial_wheel_speeds
    reference = NearestBranch(scenario.make_reference(), plant[2])
    x_hat, applied, eta_previous, tau_previous = scenario.initial_estimate, (0.0, 0.0), None, None
    times, errors, pending = [], [], []  # pending: (when [ns], torque) not yet applied
    for k in range(int(round(duration * RATE_HZ)) + 1):
        t_ns = k * step_ns
        eta = plant[:3]
        if k:
            x_hat = observer_step(x_hat, eta_previous, eta, tau_previous, step_ns / 1e9,
                                  observer, scenario.observer_method)
        _, _, v_hat, w_hat = velocity_estimate(eta[2], x_hat, model)
        sample = reference.sample(t_ns / 1e9)
        output = control_law(t_ns / 1e9, eta, v_hat, w_hat, sample, scenario.controller_gains,
                             model)
        times.append(t_ns / 1e9)
        errors.append(error_norm(plant, sample))
        tau_previous, eta_previous = (output.tau_1, output.tau_2), eta
        pending.append((t_ns + latency_ns, tau_previous))
        position = t_ns
        while pending and pending[0][0] < t_ns + step_ns:
            due_ns, tau = pending.pop(0)
            if due_ns > position:
                plant = advance_plant(plant, applied, position, due_ns, model, (), 1e-3)
                position = due_ns
            applied = tau
        plant = advance_plant(plant, applied, position, t_ns + step_ns, model, (), 1e-3)
    return np.array(times), np.array(errors)


def error_norm(state, sample):
    """Return sqrt(x_e^2 + y_e^2 + phi_e^2) of the true state against a reference sample."""
    x, y, phi = state[:3]
    cos_p, sin_p = math.cos(phi), math.sin(phi)
    x_e = cos_p * (x - sample.x_d) + sin_p * (y - sample.y_d)
    y_e = -sin_p * (x - sample.x_d) + cos_p * (y - sample.y_d)
    return math.sqrt(x_e * x_e + y_e * y_e + (phi - sample.phi_d) ** 2)


def reference_start_ns(domain_id, timeout=30.0):
    """Return the reference's t = 0 from its latched previews."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    context = rclpy.Context()
    rclpy.init(args=[], context=context, domain_id=domain_id)
    node = rclpy.create_node('start_listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stamps = []
    node.create_subscription(
        MultiDOFJointTrajectory, 'reference_trajectory',
        lambda m: stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec),
        QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                   reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    try:
        give_up = time.monotonic() + timeout
        while not stamps and time.monotonic() < give_up:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert stamps, 'the reference published no preview'
    assert len(set(stamps)) == 1, f'the reference started more than once: {set(stamps)}'
    return stamps[0]


def drive_once(folder, domain_id, reliability, composed=False):
    """
    Run the robot and the three nodes once; return what is compared and a report.

    ``folder`` exists already (first_unstarved_run makes it). ``composed``: the three nodes in
    one process, as ``ofc-robot`` starts them.

    Returns
    -------
    tuple
        ``(results, dropouts, report)``: ``(t, error, library, relative difference)`` per
        check time, the number of zero commands after tracking began, and a text.

    """
    params_file = str(resolve_config('paper_1'))
    log_file = folder / 'robot.npz'
    with ProcessGroup(log_dir=folder, env=ros_environment(domain_id), wall_limit=240) as group:
        # No emergency stop here: the controller need not wait for one (emergency_stop.wait).
        if composed:
            # The controller's own section: -p would reach, and stop, the other two nodes.
            no_stop = folder / 'no_stop.yaml'
            no_stop.write_text('/**/controller:\n  ros__parameters:\n'
                               '    emergency_stop:\n      wait: 0.0\n')
            group.start('robot_nodes', [sys.executable, '-m', 'ofc_nodes.robot', '--ros-args',
                                        '--params-file', params_file, '--params-file',
                                        str(no_stop)])
        for node in () if composed else NODES:
            group.start(node, [sys.executable, '-m', f'ofc_nodes.{node}', '--ros-args',
                               '--params-file', params_file]
                        + (['-p', 'emergency_stop.wait:=0.0'] if node == 'controller' else []))
        robot = group.start('robot', REALTIME_PRIORITY + [
            sys.executable, __file__, '--reliability', reliability, '--params-file',
            params_file, '--out', str(log_file)])
        code = robot.wait(200)
        assert code == 0, '\n'.join(p.log_text() for p in group)
        start_ns = reference_start_ns(domain_id)
    record = np.load(log_file)
    stamps, states = record['stamp'], record['state']
    # t = 0 is the stamp of the first pose that the reference got, to the microsecond below.
    assert start_ns in set(stamps[:20] // 1000 * 1000), (stamps[:20], start_ns)
    scenario = load_scenario('paper_1')
    reference = NearestBranch(scenario.make_reference(), scenario.initial_pose[2])
    library = simulate_sampled(scenario, RATE_HZ, duration=CHECK_TIMES[-1] + 0.5).columns
    latency_ms = (record['command_ns'] - record['last_pose_ns'])[record['last_pose_ns'] > 0] / 1e6
    results = []
    for t_check in CHECK_TIMES:
        index = int(np.argmin(np.abs(stamps - (start_ns + int(t_check * 1e9)))))
        t = (stamps[index] - start_ns) / 1e9
        measured = error_norm(states[index], reference.sample(t))
        expected = float(np.interp(t, library['t'], library['err_norm']))
        results.append((round(t, 4), round(measured, 5), round(expected, 5),
                        round(measured / expected - 1.0, 4)))
    torques = record['torque']
    tracking = np.flatnonzero(np.any(torques != 0.0, axis=1))
    dropouts = int(np.sum(np.all(torques[tracking[0]:] == 0.0, axis=1))) if tracking.size else 0
    report = (f'{reliability} (robot priority {" ".join(REALTIME_PRIORITY) or "normal"}): '
              f'(t, error, library, relative difference) {results}; latency '
              f'from the last pose to the command p50 {np.median(latency_ms):.1f} ms, p99 '
              f'{np.percentile(latency_ms, 99):.1f} ms over {latency_ms.size} commands; '
              f'largest gap between poses {np.diff(stamps).max() / 1e6:.0f} ms, between '
              f'commands {np.diff(record["command_ns"]).max() / 1e6:.0f} ms; {dropouts} zero '
              'commands after tracking began (watchdog dropouts)')
    if not all(abs(r[3]) < TOLERANCE for r in results):
        times, late = library_with_latency(scenario, int(np.median(latency_ms) * 1e6),
                                           CHECK_TIMES[-1] + 0.1)
        predicted = [round(float(np.interp(r[0], times, late)) / r[2] - 1.0, 4)
                     for r in results]
        report += f'; the library with that p50 latency predicts {predicted}'
    print(report)
    return results, dropouts, report


@pytest.mark.parametrize('reliability, composed', [('best_effort', False), ('reliable', False),
                                                   ('best_effort', True)],
                         ids=['best_effort', 'reliable', 'composed'])
def test_an_outside_robot_is_driven_as_the_library_predicts(tmp_path, request, reliability,
                                                            composed):
    """Each way to start the nodes: one process each, or ofc-robot's one process."""

    def run(folder, domain_id):
        results, dropouts, report = drive_once(folder, domain_id, reliability, composed)
        return results, bool(dropouts), report

    results, reports = first_unstarved_run(
        tmp_path, request, ATTEMPTS, run,
        'every run had watchdog dropouts (the machine starved the loop), none compares with '
        'the library')
    assert all(abs(r[3]) < TOLERANCE for r in results), '\n'.join(reports)


if __name__ == '__main__':
    sys.exit(run_robot(sys.argv[1:]))

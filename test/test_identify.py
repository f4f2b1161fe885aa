"""
Tests of ``ofc-identify`` (issue #18, part 1): the model constants from pose and torque.

The data come from the library's sampled loop on the identification reference
(``config/identify.yaml``), with a plant that differs from the law's model, so that the fit
has to find a robot it was not given; poses get 1 mm, 1 mrad of Gaussian noise (fixed seed).
"""

import json
import math

import numpy as np
from numpy.testing import assert_allclose
from ofc_nodes.controller import ControllerNode
from ofc_nodes.observer import ObserverNode
from ofc_robot.identify import (applied_commands, held_torques, IdentificationError,
                                IdentificationOptions, identify, MODEL_CONSTANTS,
                                model_constants, physical_parameters, read_bag,
                                read_trajectory_csv, Recording, recording_from_samples,
                                split_at_gaps)
from ofc_robot.identify_cli import main
from ofc_robot.model import RobotModel, RobotParameters
from ofc_robot.scenario import load_scenario
from ofc_robot.simulation import simulate_sampled
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

PLANT = RobotParameters(m_c=36.0, m_w=1.2, a=0.25, I_c=12.0, I_w=0.006, d11=12.0, d22=8.5)
RATE_HZ = 50.0
NOISE = 1e-3
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def noisy(columns, seed=1, noise=NOISE):
    """Return ``(poses, torques)`` sample arrays of a run, the poses with Gaussian noise."""
    rng = np.random.default_rng(seed)
    t = columns['t']
    pose = np.column_stack([columns['x'], columns['y'], columns['phi']])
    pose = pose + rng.normal(0.0, noise, pose.shape)
    return np.column_stack([t, pose]), np.column_stack([t, columns['tau_1'], columns['tau_2']])


@pytest.fixture(scope='module')
def simulated():
    """Run 24 s of the identification reference at 50 Hz, the plant ``PLANT``, the law nominal."""
    return simulate_sampled(load_scenario('identify'), rate_hz=RATE_HZ, duration=24.0,
                            plant_robot=PLANT)


@pytest.fixture(scope='module')
def run(simulated):
    """Return the columns of ``simulated``."""
    return simulated.columns


@pytest.fixture(scope='module')
def fitted(run):
    """Identify ``run`` with noise, from the paper's robot."""
    poses, torques = noisy(run)
    return identify([recording_from_samples(poses, torques, {'file': 'run'})])


def stamp(seconds):
    """Return a rosbags ``builtin_interfaces/Time``."""
    time = TYPESTORE.types['builtin_interfaces/msg/Time']
    whole = int(math.floor(seconds))
    return time(sec=whole, nanosec=int(round((seconds - whole) * 1e9)))


def header(seconds, frame):
    """Return a rosbags ``std_msgs/Header``."""
    return TYPESTORE.types['std_msgs/msg/Header'](stamp=stamp(seconds), frame_id=frame)


def pose_message(t, x, y, phi, frame='odom', odometry=False):
    """Return a PoseStamped (or an Odometry) at a planar pose, as a robot would publish it."""
    types = TYPESTORE.types
    pose = types['geometry_msgs/msg/Pose'](
        position=types['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
        orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(phi / 2),
                                                          w=math.cos(phi / 2)))
    if not odometry:
        return types['geometry_msgs/msg/PoseStamped'](header=header(t, frame), pose=pose)
    vector = types['geometry_msgs/msg/Vector3']
    twist = types['geometry_msgs/msg/Twist'](linear=vector(x=0.0, y=0.0, z=0.0),
                                             angular=vector(x=0.0, y=0.0, z=0.0))
    return types['nav_msgs/msg/Odometry'](
        header=header(t, frame), child_frame_id='base_link',
        pose=types['geometry_msgs/msg/PoseWithCovariance'](pose=pose,
                                                           covariance=np.zeros(36)),
        twist=types['geometry_msgs/msg/TwistWithCovariance'](twist=twist,
                                                             covariance=np.zeros(36)))


def joint_message(t, names, efforts):
    """Return a JointState with efforts only, as ros2_control's broadcaster has them."""
    return TYPESTORE.types['sensor_msgs/msg/JointState'](
        header=header(t, ''), name=list(names), position=np.zeros(0), velocity=np.zeros(0),
        effort=np.array(efforts, dtype=float))


def write_bag(path, topics, storage=StoragePlugin.MCAP, log_times=None):
    """
    Write ``{topic: (type name, [message, ...])}`` to a bag.

    Each message is logged at its header stamp, or at ``log_times[topic][i]`` [s] if given.
    """
    log_times = log_times or {}
    with Writer(path, version=9, storage_plugin=storage) as writer:
        for topic, (type_name, messages) in topics.items():
            connection = writer.add_connection(topic, type_name, typestore=TYPESTORE)
            for i, message in enumerate(messages):
                if topic in log_times:
                    time_ns = int(round(log_times[topic][i] * 1e9))
                else:
                    time_ns = message.header.stamp.sec * 10 ** 9 + message.header.stamp.nanosec
                writer.write(connection, time_ns,
                             TYPESTORE.serialize_cdr(message, type_name))
    return path


def ofc_bag(path, poses, torques, frames=('odom',)):
    """Write a bag as ofc-loop records it: ``/pose`` and ``/wheel_torque``."""
    pose_messages = [pose_message(*row, frame=frames[i % len(frames)])
                     for i, row in enumerate(poses)]
    torque_messages = [joint_message(t, ('right_wheel_joint', 'left_wheel_joint'), (a, b))
                       for t, a, b in torques]
    return write_bag(path, {'/pose': ('geometry_msgs/msg/PoseStamped', pose_messages),
                            '/wheel_torque': ('sensor_msgs/msg/JointState', torque_messages)})


def relative_errors(theta, plant):
    """Errors of the model constants, ``m11, m12, c`` relative to ``m11``, d's to themselves."""
    true = model_constants(plant)
    scale = np.array([true[0]] * 3 + [true[3], true[4]])
    return (np.asarray(theta) - true) / scale


def test_the_fit_finds_a_plant_it_was_not_given_within_its_standard_errors(fitted):
    true = model_constants(PLANT)
    errors = fitted.theta - true
    # Three standard errors (each a local one), and a 1.5 % bound: 24 s at 50 Hz.
    assert np.all(np.abs(errors) < 3.0 * fitted.standard_errors), \
        (errors, fitted.standard_errors)
    assert np.all(np.abs(relative_errors(fitted.theta, PLANT)) < 0.015)
    # The paper's robot, where the fit started, is far outside them.
    start = model_constants(RobotParameters())
    assert np.any(np.abs(start - true) > 10.0 * fitted.standard_errors)
    # The noise estimate and the weighted residual variance say the model explains the data.
    assert_allclose(fitted.noise, (NOISE, NOISE), rtol=0.1)
    assert 0.9 < fitted.residual_variance < 1.1
    assert fitted.residual_rms['x'] < 1.5 * NOISE


def test_only_three_inertial_combinations_and_the_dampings_are_identifiable():
    """Two robots with the same m11 + m12, m11 - m12 and c (and d's) move alike."""
    moved = RobotParameters(m_c=28.0, m_w=2.0, a=30.0 * 0.3 / 28.0, I_w=0.005,
                            I_c=15.625 + 30.0 * 0.09 - 28.0 * (9.0 / 28.0) ** 2
                            - 2.0 * 1.0 * 0.75 ** 2)
    assert_allclose(model_constants(moved), model_constants(RobotParameters()), rtol=1e-12)
    # The physical set written to identified.yaml reproduces any identified constants exactly.
    theta = model_constants(PLANT)
    written = physical_parameters(theta, RobotParameters())
    assert_allclose(model_constants(written), theta, rtol=1e-12)
    assert (written.m_w, written.I_w, written.I_m) == (1.0, 0.005, 0.0025)
    # Constants that no positive mass reproduces are refused.
    with pytest.raises(IdentificationError, match='physical'):
        physical_parameters(theta * np.array([0.01, 0.01, 1, 1, 1]), RobotParameters())


def test_derived_combinations_carry_their_standard_errors(fitted):
    derived = fitted.derived()
    model = RobotModel(PLANT)
    value, error, _ = derived['r^2 m / 2 + I_w']
    assert abs(value - (PLANT.r ** 2 * model.m / 2 + PLANT.I_w)) < 3.0 * error
    value, error, _ = derived['d11 - d22']
    assert abs(value - (PLANT.d11 - PLANT.d22)) < 3.0 * error
    assert error > 0.0


def test_the_command_line_writes_a_parameter_file_that_the_nodes_and_ofc_sim_take(
        tmp_path, run, harness):
    poses, torques = noisy(run)
    bag = ofc_bag(tmp_path / 'bag', poses, torques)
    out = tmp_path / 'out'
    assert main([str(bag), '--out', str(out), '--params', 'paper_1']) == 0
    scenario = load_scenario(out / 'identified.yaml')
    summary = json.loads((out / 'identification.json').read_text())
    identified = [summary['estimates'][name]['value'] for name in MODEL_CONSTANTS]
    assert_allclose(model_constants(scenario.robot), identified, rtol=1e-9)
    assert np.all(np.abs(relative_errors(identified, PLANT)) < 0.015)
    # The rest of the given file is kept: paper-1's reference, now with the identified robot.
    assert scenario.name == load_scenario('paper_1').name
    assert summary['data'][0]['torque_topic'] == '/wheel_torque'
    # A command logged at its stamps (as ofc-loop in lockstep): timed by them, and said so.
    assert summary['torque_time'] == ['stamp']
    assert summary['data'][0]['torque_time_reason'].startswith('auto: a command logged at')
    assert summary['data'][0]['commands_dropped'] == 0
    assert summary['data'][0]['pose_samples'] == len(poses)
    assert all(summary['estimates'][n]['standard_error'] > 0.0 for n in MODEL_CONSTANTS)
    assert (out / 'identification.png').stat().st_size > 10_000
    # The observer and the controller start on it as it is, with the identified robot.
    for node_class in (ObserverNode, ControllerNode):
        node = harness(node_class, params_file=str(out / 'identified.yaml')).node
        robot = RobotParameters(**{name: node.get_parameter(f'robot.{name}').value
                                   for name in ('r', 'b', 'a', 'm_c', 'm_w', 'I_c', 'I_w',
                                                'I_m', 'd11', 'd22')})
        assert_allclose(model_constants(robot), identified, rtol=1e-9)


def test_a_bag_of_another_robot_odometry_and_measured_effort(tmp_path, run):
    """Odometry at 25 Hz in a namespace; joint_states at 50 Hz, other joint names, a caster."""
    poses, torques = noisy(run)
    poses = poses[::2]
    names = ('caster', 'wheel_l', 'wheel_r')
    bag = write_bag(tmp_path / 'bag', {
        '/robot1/odom': ('nav_msgs/msg/Odometry',
                         [pose_message(*row, odometry=True) for row in poses]),
        '/robot1/joint_states': ('sensor_msgs/msg/JointState',
                                 [joint_message(t, names, (0.3, b, a)) for t, a, b in torques]),
    }, storage=StoragePlugin.SQLITE3)
    recording = read_bag(bag, pose_topic='odom', namespace='robot1',
                         joints=('wheel_r', 'wheel_l'))
    assert recording.source['torque_topic'] == '/robot1/joint_states'
    # Half the poses of the other tests: the worst direction is known to 1.4 %, above the
    # default refusal limit of 1 %.
    result = identify([recording], options=IdentificationOptions(max_relative_error=0.03))
    # Two torques per pose interval, averaged: a bias of second order in the interval.
    assert np.all(np.abs(relative_errors(result.theta, PLANT)) < 0.03)


def test_a_trajectory_csv_of_ofc_sim(tmp_path, simulated):
    path = tmp_path / 'trajectory.csv'
    simulated.write_csv(path)
    result = identify([read_trajectory_csv(path)])
    # Noise free: the model is exact up to the integrator.
    assert np.all(np.abs(relative_errors(result.theta, PLANT)) < 1e-3)


def test_held_torques_are_the_mean_over_each_pose_interval():
    recording = Recording(np.array([0.0, 0.1, 0.2]), np.zeros((3, 3)),
                          np.array([-0.05, 0.05, 0.1, 0.15]),
                          np.array([[1.0, 0.0], [3.0, 0.0], [5.0, 1.0], [7.0, 2.0]]), {})
    assert_allclose(held_torques(recording), [[2.0, 0.0], [6.0, 1.5]])
    # Two torques at one stamp (a change and a sample within a float's resolution): the
    # later one acts, the earlier held for no time.
    kept = recording_from_samples([(0.0, 0, 0, 0), (0.1, 0, 0, 0)],
                                  [(0.0, 1.0, 0.0), (0.05, 2.0, 0.0), (0.05, 3.0, 0.0)], {})
    assert_allclose(kept.torque_t, [0.0, 0.05])
    assert_allclose(kept.torque, [[1.0, 0.0], [3.0, 0.0]])


def test_a_bag_of_commands_keeps_those_the_robot_applied():
    """The plant's rule: a repeated or older non-zero stamp is dropped, a zero always acts."""
    received = [(10, 11, 1.0, 0.0), (20, 21, 2.0, 0.0), (20, 22, 3.0, 0.0),  # a repeat
                (15, 23, 4.0, 0.0),  # released out of order
                (20, 24, 0.0, 0.0),  # a zero (watchdog, e-stop): applied, not the newest
                (20, 25, 5.0, 0.0), (30, 26, 6.0, 0.0)]
    applied, dropped = applied_commands(received)
    assert applied == [received[i] for i in (0, 1, 4, 6)]
    assert dropped == 3


def straight_line(duration=12.0, speed=2.0):
    """Return samples of a robot at a constant wheel speed (no acceleration, no turn)."""
    t = np.arange(0.0, duration, 1.0 / RATE_HZ)
    x = PLANT.r * speed * t
    poses = np.column_stack([t, x, np.zeros_like(t), np.zeros_like(t)])
    torques = np.column_stack([t, np.full_like(t, PLANT.d11 * speed),
                               np.full_like(t, PLANT.d22 * speed)])
    return poses, torques


def test_refused_not_exciting_enough_says_which_constants():
    poses, torques = straight_line()
    poses[:, 1:] += np.random.default_rng(2).normal(0.0, NOISE, poses[:, 1:].shape)
    with pytest.raises(IdentificationError) as refused:
        identify([recording_from_samples(poses, torques, {'file': 'line'})])
    assert refused.value.reason == 'excitation'
    text = str(refused.value)
    assert 'not exciting enough' in text and 'unobservable' in text
    unobservable = text.split('unobservable')[0]
    assert 'm11' in unobservable and 'c' in unobservable and 'd11' not in unobservable


def test_refused_too_short(run):
    poses, torques = noisy(run)
    with pytest.raises(IdentificationError, match='too short') as refused:
        identify([recording_from_samples(poses[:250], torques, {'file': 'short'})])
    assert refused.value.reason == 'too_short'


def test_refused_noise_too_large(run):
    poses, torques = noisy(run, noise=0.02)
    with pytest.raises(IdentificationError, match='position noise') as refused:
        identify([recording_from_samples(poses, torques, {'file': 'noisy'})])
    assert refused.value.reason == 'noise'


def test_refused_torque_missing(tmp_path, run):
    poses, torques = noisy(run)
    only_poses = write_bag(tmp_path / 'poses', {
        '/pose': ('geometry_msgs/msg/PoseStamped', [pose_message(*row) for row in poses])})
    with pytest.raises(IdentificationError, match='torque') as refused:
        read_bag(only_poses)
    assert refused.value.reason == 'torque_missing'
    assert main([str(only_poses), '--out', str(tmp_path / 'out')]) == 2
    assert not (tmp_path / 'out').exists()
    # A JointState without the wheels' efforts (a position-only joint_states).
    no_effort = write_bag(tmp_path / 'no_effort', {
        '/pose': ('geometry_msgs/msg/PoseStamped', [pose_message(*row) for row in poses]),
        '/joint_states': ('sensor_msgs/msg/JointState',
                          [joint_message(t, ('right_wheel_joint', 'left_wheel_joint'), ())
                           for t, _, _ in torques])})
    with pytest.raises(IdentificationError, match='lacks the effort') as refused:
        read_bag(no_effort)
    assert refused.value.reason == 'torque_missing'
    # A trajectory.csv without the torque columns.
    path = tmp_path / 'trajectory.csv'
    np.savetxt(path, np.column_stack([run[n] for n in ('t', 'x', 'y', 'phi')]), delimiter=',',
               header='t,x,y,phi', comments='')
    with pytest.raises(IdentificationError, match='no tau_1') as refused:
        read_trajectory_csv(path)
    assert refused.value.reason == 'torque_missing'


def test_refused_frames_inconsistent(tmp_path, run):
    poses, torques = noisy(run)
    bag = ofc_bag(tmp_path / 'bag', poses[:100], torques[:100], frames=('odom', 'map'))
    with pytest.raises(IdentificationError, match=r"several frames \['map', 'odom'\]") as refused:
        read_bag(bag)
    assert refused.value.reason == 'frames'


def test_refused_stamps_inconsistent(run):
    poses, torques = noisy(run)
    # One stamp with two different poses.
    twice = poses.copy()
    twice[101, 0] = twice[100, 0]
    with pytest.raises(IdentificationError, match='stamp') as refused:
        recording_from_samples(twice, torques, {'file': 'twice'})
    assert refused.value.reason == 'stamps'
    # Torques on another time base (the wall clock) than the poses (simulated time).
    wall = torques + np.array([1.7e9, 0.0, 0.0])
    with pytest.raises(IdentificationError, match='not one time base') as refused:
        recording_from_samples(poses, wall, {'file': 'wall'})
    assert refused.value.reason == 'stamps'


def test_a_gap_in_the_poses_cuts_the_record_instead_of_voiding_it(run):
    poses, torques = noisy(run)
    # A second of poses lost, and a lone pose between two gaps.
    gap = np.delete(poses, np.r_[300:350, 351:360], axis=0)
    pieces = split_at_gaps(recording_from_samples(gap, torques, {'file': 'gap'}))
    assert [len(piece.t) for piece in pieces] == [300, len(gap) - 301]
    assert_allclose(pieces[0].source['gaps'], [[5.98, 7.0], [7.0, 7.2]])
    assert pieces[1].t[0] == pytest.approx(7.2)
    # Each piece keeps every torque: the one acting when its first pose was taken is known.
    assert all(len(piece.torque_t) == len(torques) for piece in pieces)


def changes_inside_periods(run, seed=4):
    """
    Return a record whose torque changes between the pose samples, as in a real-time loop.

    The run's torques act each from a random 20 to 80 % of a period after its pose's tick (a
    command that arrives inside the period), on ``PLANT`` open loop from the run's start; the
    poses are sampled at the ticks with noise.

    Returns
    -------
    tuple
        ``(poses, changes, ticks)``: the noisy ``(t, x, y, phi)``, the torques at the times
        they started to act, and the torques sampled at the ticks, as a drive's periodic
        report has them (the one acting at each tick, from it to the next).

    """
    from ofc_robot.simulation import advance_plant

    rng = np.random.default_rng(seed)
    t = np.asarray(run['t'])
    h = float(t[1] - t[0])
    tau = np.column_stack([run['tau_1'], run['tau_2']])
    change_t = t + rng.uniform(0.2, 0.8, t.size) * h
    model = RobotModel(PLANT)
    state = (run['x'][0], run['y'][0], run['phi'][0], run['omega_1'][0], run['omega_2'][0])
    acting = np.zeros(2)
    true_poses = []
    for k in range(t.size):
        true_poses.append(state[0:3])
        if k + 1 == t.size:
            break
        # Tick k to the change, under the torque acting; then to tick k + 1 under tau_k.
        middle = int(round(change_t[k] * 1e9))
        state = advance_plant(state, acting, int(round(t[k] * 1e9)), middle, model, (), 1e-3)
        acting = tau[k]
        state = advance_plant(state, acting, middle, int(round(t[k + 1] * 1e9)), model, (),
                              1e-3)
    poses = np.array(true_poses) + np.random.default_rng(seed + 1).normal(
        0.0, NOISE, (t.size, 3))
    changes = np.column_stack([change_t, tau])
    ticks = np.column_stack([t, np.vstack([np.zeros((1, 2)), tau[:-1]])])
    return np.column_stack([t, poses]), changes, ticks


@pytest.fixture(scope='module')
def changing(run):
    """Return :func:`changes_inside_periods` of ``run``."""
    return changes_inside_periods(run)


def test_torque_changes_between_samples_fit_only_at_the_times_they_act(changing):
    """#18: a real-time record: the change times fit, the periodic samples' times do not."""
    poses, changes, ticks = changing
    at_changes = identify([recording_from_samples(poses, changes, {'file': 'changes'})])
    assert np.all(np.abs(relative_errors(at_changes.theta, PLANT)) < 0.015), \
        relative_errors(at_changes.theta, PLANT)
    assert np.all(np.abs(at_changes.theta - model_constants(PLANT))
                  < 3.0 * at_changes.standard_errors)
    # The same torques reported at the ticks, each from its tick to the next, when it acted
    # from inside the period before: the inertias come out 14 and 30 % low, m11 36 standard
    # errors off, while the residuals look almost like noise. (At the default refusal limit
    # of 1 % the weakest direction, at 1.05 %, is refused: the limit is raised here to see
    # the estimate.)
    at_ticks = identify([recording_from_samples(poses, ticks, {'file': 'ticks'})],
                        options=IdentificationOptions(max_relative_error=0.05))
    true = model_constants(PLANT)
    sums = [np.array([v[0] + v[1], v[0] - v[1]]) for v in (at_ticks.theta, true)]
    inertia_errors = (sums[0] - sums[1]) / sums[1]
    assert np.all(inertia_errors < -0.05), inertia_errors
    assert at_ticks.theta[0] - true[0] < -10.0 * at_ticks.standard_errors[0]
    assert at_ticks.residual_variance < 1.2


def test_a_command_in_a_bag_is_timed_by_its_receive_time_when_that_is_its_clock(
        tmp_path, changing):
    """#18: wheel_torque carries its pose's stamp; the bag's log time is when it arrived."""
    poses, changes, ticks = changing
    latency = 0.02
    # A real-time bag on the robot's host: the poses logged a latency after their stamps,
    # each command stamped with its pose and logged when it arrived.
    topics = {'/pose': ('geometry_msgs/msg/PoseStamped', [pose_message(*p) for p in poses]),
              '/wheel_torque': ('sensor_msgs/msg/JointState', [
                  joint_message(t, ('right_wheel_joint', 'left_wheel_joint'), (a, b))
                  for t, (_, a, b) in zip(ticks[:, 0], changes)])}
    bag = write_bag(tmp_path / 'bag', topics, log_times={
        '/pose': poses[:, 0] + latency, '/wheel_torque': changes[:, 0]})
    received = read_bag(bag)
    assert received.source['torque_time'] == 'receive'
    assert 'auto: a command' in received.source['torque_time_reason']
    assert_allclose(received.torque_t, changes[:, 0], atol=1e-9)
    assert_allclose(received.torque, changes[:, 1:], rtol=0, atol=0)
    lag = received.source['torque_log_lag_s']
    assert 0.2 * 0.02 - 1e-9 <= lag['min'] <= lag['median'] <= lag['max'] <= 0.8 * 0.02 + 1e-9
    # By the stamp if asked: the pose's times.
    stamped = read_bag(bag, torque_time='stamp')
    assert (stamped.source['torque_time'], stamped.source['torque_time_reason']) == \
        ('stamp', 'chosen')
    assert_allclose(stamped.torque_t, ticks[:, 0], atol=1e-9)
    # Log times on another clock than the stamps (a bag written later, or on another host):
    # the stamps, and the reason.
    other = write_bag(tmp_path / 'other', topics, log_times={
        '/pose': poses[:, 0] + 1.7e9, '/wheel_torque': changes[:, 0] + 1.7e9})
    elsewhere = read_bag(other)
    assert elsewhere.source['torque_time'] == 'stamp'
    assert 'not on the stamps' in elsewhere.source['torque_time_reason']
    # A robot's joint_states effort is stamped when it acted: its stamp, whatever the log.
    effort = write_bag(tmp_path / 'effort', {
        '/pose': topics['/pose'],
        '/joint_states': ('sensor_msgs/msg/JointState', topics['/wheel_torque'][1])},
        log_times={'/pose': poses[:, 0] + latency, '/joint_states': changes[:, 0]})
    measured = read_bag(effort)
    assert (measured.source['torque_topic'], measured.source['torque_time']) == \
        ('/joint_states', 'stamp')
    assert_allclose(measured.torque_t, ticks[:, 0], atol=1e-9)
    # A torque stamped with a pose's stamp has that pose's time, to the bit (the periodic
    # samples are told apart from the changes by it), here and at today's epoch.
    assert np.isin(measured.t, measured.torque_t).all()
    epoch = 1.766e9
    today = write_bag(tmp_path / 'today', {
        '/pose': ('geometry_msgs/msg/PoseStamped', [pose_message(t + epoch, *p)
                                                    for t, *p in poses]),
        '/joint_states': ('sensor_msgs/msg/JointState', [
            joint_message(t + epoch, ('right_wheel_joint', 'left_wheel_joint'), (a, b))
            for t, (_, a, b) in zip(ticks[:, 0], changes)])})
    at_epoch = read_bag(today)
    assert np.isin(at_epoch.t, at_epoch.torque_t).all()
    with pytest.raises(ValueError, match='torque_time'):
        read_bag(bag, torque_time='arrival')
    assert received.source['commands_dropped'] == 0
    with pytest.raises(ValueError, match='command_joints'):
        read_bag(bag, command_joints=('left_wheel_joint', 'right_wheel_joint'))
    # A second command with the stamp of the sixth, logged after it: the robot dropped it,
    # so the record keeps the sixth's value.
    names = ('right_wheel_joint', 'left_wheel_joint')
    repeat = joint_message(ticks[5, 0], names, (99.0, -99.0))
    log_repeat = 0.5 * (changes[5, 0] + changes[6, 0])
    repeated = write_bag(tmp_path / 'repeated', {
        '/pose': topics['/pose'], '/wheel_torque': ('sensor_msgs/msg/JointState', [
            *topics['/wheel_torque'][1][:6], repeat, *topics['/wheel_torque'][1][6:]])},
        log_times={'/pose': poses[:, 0] + latency, '/wheel_torque': np.insert(
            changes[:, 0], 6, log_repeat)})
    kept = read_bag(repeated)
    assert kept.source['commands_dropped'] == 1
    assert_allclose(kept.torque_t, changes[:, 0], atol=1e-9)
    assert_allclose(kept.torque, changes[:, 1:], rtol=0, atol=0)


def test_unstamped_effort_commands_are_timed_by_their_receive_time(tmp_path, changing):
    """#18: ros2_control's effort_controller/commands: no stamp, the joints in its order."""
    poses, changes, _ = changing
    array = TYPESTORE.types['std_msgs/msg/Float64MultiArray']
    layout = TYPESTORE.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    commands = [array(layout=layout, data=np.array([b, a])) for _, a, b in changes]
    write_bag(tmp_path / 'bag', {
        '/pose': ('geometry_msgs/msg/PoseStamped', [pose_message(*p) for p in poses]),
        '/effort_controller/commands': ('std_msgs/msg/Float64MultiArray', commands)},
        log_times={'/pose': poses[:, 0] + 0.02, '/effort_controller/commands': changes[:, 0]})
    # The values come left, right: the controller's joints in that order.
    left_first = ('left_wheel_joint', 'right_wheel_joint')
    recording = read_bag(tmp_path / 'bag', command_joints=left_first)
    assert recording.source['torque_topic'] == '/effort_controller/commands'
    assert recording.source['torque_time'] == 'receive'
    assert recording.source['command_joints'] == list(left_first)
    assert_allclose(recording.torque_t, changes[:, 0], atol=1e-9)
    assert_allclose(recording.torque, changes[:, 1:], rtol=0, atol=0)
    with pytest.raises(ValueError, match='no stamp'):
        read_bag(tmp_path / 'bag', torque_time='stamp')
    with pytest.raises(ValueError, match='command_joints'):
        read_bag(tmp_path / 'bag', command_joints=('left_wheel_joint', 'caster'))
